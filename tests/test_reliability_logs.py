"""Issue 12 items 3, 6, 7, 12: absurd samples, huge fields and lines, escapes, bad motors.

Every case is one line on stderr naming the file (and line, column or key) and exit code 2,
or, under ``--on-bad-sample hold``, the same output as a NaN in the same cell.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from _helpers import one_line_error, run_cli

from mhe_qp.errors import MotorFileError
from mhe_qp.logio.logs import LogDataError, LogStream
from mhe_qp.logio.logsim import simulate_drive_log, write_log_csv
from mhe_qp.model import bounds
from mhe_qp.model.motor import MotorParams

HEADER = "t,u_alpha,u_beta,i_alpha,i_beta\n"


@pytest.fixture(scope="module")
def log_lines(tmp_path_factory):
    path = tmp_path_factory.mktemp("logs") / "drive.csv"
    write_log_csv(path, simulate_drive_log(MotorParams(), 1000.0, 0.1, seed=1))
    return path.read_text().splitlines(keepends=True)


def with_cell(lines: list[str], line_no: int, col: int, value: str) -> str:
    """The log with the cell at (1-based line, 0-based column) replaced."""
    out = list(lines)
    cells = out[line_no - 1].rstrip("\n").split(",")
    cells[col] = value
    out[line_no - 1] = ",".join(cells) + "\n"
    return "".join(out)


@pytest.mark.parametrize(("col", "value"), [(3, "1e200"), (1, "1e308"), (4, "-2e5")])
def test_absurd_sample_refused_with_line_and_column(col, value, log_lines, tmp_path, capsys):
    log = tmp_path / "log.csv"
    log.write_text(with_cell(log_lines, 400, col, value))
    out = tmp_path / "est.csv"
    code, _, err = run_cli(
        ["estimate", "-i", str(log), "-o", str(out), "--backend", "python"], capsys
    )
    line = one_line_error(code, err)
    assert f"line 400, column {col + 1}" in line and "implausible" in line, line
    assert not out.exists()


def test_absurd_sample_held_exactly_like_nan(log_lines, tmp_path, capsys):
    results = {}
    for value in ("nan", "1e200"):
        log = tmp_path / f"log_{value}.csv"
        text = with_cell(log_lines, 300, 3, value)  # i_alpha of row 299
        log.write_text(with_cell(text.splitlines(keepends=True), 600, 1, value))  # u_alpha
        out = tmp_path / f"est_{value}.csv"
        argv = ["estimate", "-i", str(log), "-o", str(out), "--on-bad-sample", "hold"]
        code, _, err = run_cli([*argv, "--backend", "python"], capsys)
        assert code == 0, err
        results[value] = out.read_bytes()
    assert results["nan"] == results["1e200"]
    est = np.loadtxt(tmp_path / "est_1e200.csv", delimiter=",", skiprows=1)
    assert est[298, 3] == -1 and est[598, 3] == -1  # data row k is line k + 2


def test_stream_limits_from_the_motor_or_given(tmp_path):
    log = tmp_path / "log.csv"
    log.write_text(HEADER + "".join(f"{k * 1e-4:.4f},50,0,1,1\n" for k in range(10)))
    with LogStream(log, motor=MotorParams()) as s:
        assert (s.i_max, s.u_max) == bounds.plausible_limits(1.9, 0.1, 4, 2000.0)
    with LogStream(log) as s:
        assert (s.i_max, s.u_max) == (bounds.MAX_CURRENT_A, bounds.MAX_VOLTAGE_V)
    with pytest.raises(LogDataError, match=r"line 2, column 2 \(u_alpha\).*u_max = 10 V"):
        LogStream(log, u_max=10.0)
    with LogStream(log, u_max=10.0, on_bad_sample="hold") as s:
        chunk = next(iter(s))
        assert chunk.bad.all() and np.isnan(chunk.u[:, 0]).all() and (chunk.i == 1).all()


def test_long_line_without_newline_is_refused_with_its_line(tmp_path, monkeypatch):
    monkeypatch.setattr(bounds, "MAX_LINE_BYTES", 4096)
    log = tmp_path / "long.csv"
    rows = "".join(f"{k * 1e-4:.4f},1,2,0.1,0.2\n" for k in range(50))
    log.write_bytes((HEADER + rows).encode() + b"9" * (3 << 20))  # 3 MB, no newline
    tracemalloc.start()
    try:
        with (
            pytest.raises(LogDataError, match=r"long\.csv: line 52: line longer than 4096"),
            LogStream(log, block_bytes=1 << 16) as s,
        ):
            for _ in s:
                pass
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20  # read in bounded pieces: not the 3 MB line
    mid = tmp_path / "mid.csv"
    mid.write_bytes((HEADER + rows + "1," * 5000 + "\n" + rows).encode())
    with pytest.raises(LogDataError, match=r"line 52: line longer"), LogStream(mid) as s:
        for _ in s:
            pass


def test_long_header_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(bounds, "MAX_LINE_BYTES", 4096)
    log = tmp_path / "header.csv"
    log.write_bytes(b"t," + b"x" * (3 << 20) + b"\n0,1,2,3,4\n")
    code, _, err = run_cli(["estimate", "-i", str(log), "-o", str(tmp_path / "e.csv")], capsys)
    assert "line 1: line longer than 4096 bytes" in one_line_error(code, err)


@pytest.mark.parametrize("where", ["header", "row"])
def test_field_over_the_csv_limit_is_one_line(where, tmp_path, capsys):
    big = '"' + "x" * (200 << 10) + '"'
    rows = [f"{k * 1e-4:.4f},1,2,0.1,0.2" for k in range(20)]
    if where == "header":
        text = HEADER.rstrip("\n") + "," + big + "\n" + "\n".join(r + ",0" for r in rows)
        line_no = 1
    else:
        rows[9] = rows[9].replace(",1,", f",{big},", 1)
        text = HEADER + "\n".join(rows) + "\n"
        line_no = 11
    log = tmp_path / "field.csv"
    log.write_text(text + "\n")
    code, _, err = run_cli(["estimate", "-i", str(log), "-o", str(tmp_path / "e.csv")], capsys)
    assert f"line {line_no}" in one_line_error(code, err)


def test_escape_sequences_in_the_header_are_escaped(tmp_path, capsys):
    log = tmp_path / "esc.csv"
    log.write_text("t,\x1b[2J\x1b[31mu_alpha,u_beta,i_alpha,i_beta\n0,1,2,3,4\n")
    code, _, err = run_cli(["estimate", "-i", str(log), "-o", str(tmp_path / "e.csv")], capsys)
    line = one_line_error(code, err)
    assert "\x1b" not in err and "\\x1b[2J" in line


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("R = 1e-300\nL = 1e300\npsi_f = 0.1\npole_pairs = 4\n", "'R'"),
        ("R = 1.9\nL = 1e300\npsi_f = 0.1\npole_pairs = 4\n", "'L'"),
        ("R = 1.9\nL = 3e-3\npsi_f = 0.1\npole_pairs = 4e20\n", "'pole_pairs'"),
        ("R = 1.9\nL = 3e-3\npsi_f = 0.1\npole_pairs = 4\nJ = 1e9\n", "'J'"),
        ("R = 1.9\nL = 3e-3\npsi_f = 0.1\npole_pairs = 4\nrated_rpm = 1e12\n", "'rated_rpm'"),
    ],
)
def test_absurd_motor_is_one_line(text, key, log_lines, tmp_path, capsys):
    motor = tmp_path / "motor.toml"
    motor.write_text(text)
    log = tmp_path / "log.csv"
    log.write_text("".join(log_lines))
    for extra in (["--backend", "python"], ["--estimator", "ekf"]):
        argv = ["estimate", "-i", str(log), "-o", str(tmp_path / "e.csv"), "--motor", str(motor)]
        code, _, err = run_cli([*argv, *extra], capsys)
        line = one_line_error(code, err)
        assert str(motor) in line and f"motor parameter {key}" in line, line


def test_motor_params_api_kept():
    import dataclasses

    m = MotorParams(pole_pairs=4.0)
    assert m.pole_pairs == 4 and isinstance(m.pole_pairs, int) and hash(m) == hash(MotorParams())
    assert [f.name for f in dataclasses.fields(m)][:4] == ["R", "L", "psi_f", "pole_pairs"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.R = 2.0  # type: ignore[misc]
    for kw in ({"pole_pairs": 201}, {"pole_pairs": 0}, {"R": 1e7}, {"psi_f": 1e-10}):
        with pytest.raises(MotorFileError, match=f"motor parameter '{next(iter(kw))}'"):
            MotorParams(**kw)
