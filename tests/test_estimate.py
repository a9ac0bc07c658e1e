"""``mhe-qp estimate``: round trips on simulated logs, every bad input, default quality.

Logs come from :mod:`mhe_qp.logio.logsim` (switching SVPWM, one-sample delay, 0.01 A noise,
speed PI); every file lives under ``tmp_path``. The quality thresholds are issue 5 item 6's.
"""

from __future__ import annotations

import importlib.util
import io
import json
import math
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from _helpers import run_cli

from mhe_qp.logio.fastcsv import load_fastcsv
from mhe_qp.logio.logs import LogDataError, LogStream, format_fixed, write_estimate_rows
from mhe_qp.logio.logsim import simulate_drive_log, write_log_csv
from mhe_qp.model.motor import MotorParams

MOTOR = MotorParams()
HEADER = "t,u_alpha,u_beta,i_alpha,i_beta\n"


def leftovers(folder) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(".") or "est" in p.name)


@pytest.fixture(scope="module")
def log_1000(tmp_path_factory):
    path = tmp_path_factory.mktemp("logs") / "drive_1000.csv"
    log = simulate_drive_log(MOTOR, 1000.0, 0.3, seed=1)
    write_log_csv(path, log)
    return path, log


@pytest.fixture(scope="module")
def c_cache(tmp_path_factory):
    if importlib.util.find_spec("mhe_qp.codegen.binding") is None:
        pytest.skip("the C backend (mhe_qp.codegen) is not in this tree")
    folder = tmp_path_factory.mktemp("c_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MHE_QP_CACHE", str(folder))
        yield folder


# ---------------------------------------------------------------------- round trips
def read_estimate(path) -> np.ndarray:
    """Its rows; t, θ̂, ω̂, status, then σ_θ, σ_ω for an estimator with the trust signal."""
    with open(path) as f:
        head = f.readline()
    assert head in ("t,theta_hat,omega_hat,status\n", TRUST_HEADER), head
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


TRUST_HEADER = "t,theta_hat,omega_hat,status,sigma_theta,sigma_omega\n"


#: (backend, formulation): the default MHE (the speed-state MHE), the φ-form, the EKF
ESTIMATORS = [("python", None), ("c", None), ("python", "condensed"), ("c", "condensed"),
              ("ekf", None)]  # fmt: skip
#: Rows with status > 0 after a (re)start at N = 2: the φ-form's window fills in N rows, the
#: speed-state MHE's (sample 0 initialises the state, the window starts at sample 1) in N + 1.
REFILL_ROWS = {None: 3, "condensed": 2}


def _estimator_args(backend: str, formulation: str | None) -> list[str]:
    if backend == "ekf":
        return ["--estimator", "ekf"]
    return ["--backend", backend, *(["--formulation", formulation] if formulation else [])]


def _spoil(path: Path, dest: Path, cells: dict[tuple[int, int], str]) -> Path:
    """``path`` written to ``dest`` with the cell (data row, column) of each key set to its value.

    Data row k is line k + 2 of the file (after the header); columns count from 0 (t).
    """
    lines = path.read_text().splitlines(keepends=True)
    for (row, col), value in cells.items():
        parts = lines[row + 1].split(",")
        parts[col] = value
        lines[row + 1] = ",".join(parts)
    dest.write_text("".join(lines))
    return dest


@pytest.mark.parametrize(("backend", "formulation"), ESTIMATORS)
def test_round_trip_with_truth(backend, formulation, log_1000, tmp_path, capsys, request):
    path, log = log_1000
    args = _estimator_args(backend, formulation)
    if backend == "c":
        request.getfixturevalue("c_cache")
    out, js = tmp_path / "est.csv", tmp_path / "metrics.json"
    code, stdout, err = run_cli(
        ["estimate", "-i", str(path), "-o", str(out), "--json", str(js), *args], capsys
    )
    assert code == 0, err
    est = read_estimate(out)
    # the speed-state MHE, the EKF and the Python φ-form MHE: the trust signal (σ, status)
    trust = formulation is None or backend == "python"
    assert est.shape == (log.t.size, 6 if trust else 4)
    np.testing.assert_allclose(est[:, 0], log.t, atol=1e-9)
    assert np.all(est[:, 1] > -math.pi - 1e-7) and np.all(est[:, 1] <= math.pi + 1e-7)
    if trust:  # converging (> 0) or low speed (−3) at the start, tracking after convergence
        assert np.all((est[:, 3] >= 0) | (est[:, 3] == -3))
        filling = REFILL_ROWS[formulation] if formulation else 0  # the φ-form: no σ before
        assert np.all(est[log.t >= 0.1, 3] == 0) and np.all(est[filling:, 4:] > 0)
    else:
        assert set(np.unique(est[:, 3])) <= set(range(REFILL_ROWS[formulation] + 1))
    m = json.loads(js.read_text())
    th = m["truth"]["theta_err_deg"]
    assert m["rows"] == log.t.size and m["truth"]["samples"] > 1500
    assert th["rms"] < 0.5 and th["max"] < 3.0 and abs(th["mean"]) < 0.3
    assert m["truth"]["speed_err_rpm"]["rms"] < 10.0
    assert "theta error" in stdout and "samples/s" in stdout
    # the metrics agree with the file written
    sel = (log.t >= 0.1) & (est[:, 3] != -1) & (est[:, 3] != -2)
    e = np.degrees(np.angle(np.exp(1j * (est[sel, 1] - log.theta_e[sel]))))
    assert math.isclose(np.sqrt(np.mean(e**2)), th["rms"], rel_tol=1e-3, abs_tol=1e-4)


def test_c_backend_matches_python(log_1000, tmp_path, capsys, c_cache):
    path, _ = log_1000
    outs = {}
    for backend in ("python", "c"):
        out = tmp_path / f"est_{backend}.csv"
        code, _, err = run_cli(
            ["estimate", "-i", str(path), "-o", str(out), "--backend", backend], capsys
        )
        assert code == 0, err
        outs[backend] = read_estimate(out)
    np.testing.assert_array_equal(outs["python"][:, 3], outs["c"][:, 3])
    dth = np.angle(np.exp(1j * (outs["python"][:, 1] - outs["c"][:, 1])))
    assert np.abs(dth).max() < 1e-5


def test_columns_in_any_order_extra_columns_semicolons(tmp_path, capsys):
    log = simulate_drive_log(MOTOR, 1000.0, 0.15, seed=2)
    path = tmp_path / "scope.csv"
    with open(path, "w") as f:
        f.write('"note";i_beta;t;u_beta;i_alpha;u_alpha\r\n')
        for k in range(log.t.size):
            cells = [log.i[k, 1], log.t[k], log.u[k, 1], log.i[k, 0], log.u[k, 0]]
            f.write(f"x{k};" + ";".join(repr(float(c)) for c in cells) + "\r\n")
            if k == 700:
                f.write("\r\n")  # a blank line is skipped
    out = tmp_path / "est.csv"
    code, stdout, err = run_cli(["estimate", "-i", str(path), "-o", str(out)], capsys)
    assert code == 0, err
    est = read_estimate(out)
    assert est.shape[0] == log.t.size
    e = np.degrees(np.angle(np.exp(1j * (est[500:, 1] - log.theta_e[500:]))))
    assert np.sqrt(np.mean(e**2)) < 0.5
    assert "theta error" not in stdout  # no truth columns


def test_hold_keeps_last_estimate(log_1000, tmp_path, capsys):
    path, log = log_1000
    # NaN current at row 1000, infinite voltage at row 2000
    bad = _spoil(path, tmp_path / "bad.csv", {(1000, 3): "nan", (2000, 2): "-inf"})
    out = tmp_path / "est.csv"
    code, _, err = run_cli(
        ["estimate", "-i", str(bad), "-o", str(out), "--on-bad-sample", "hold"], capsys
    )
    assert code == 0, err
    est = read_estimate(out)
    assert est.shape[0] == log.t.size
    held = np.flatnonzero(est[:, 3] == -1)
    assert held.tolist() == [1000, 2000, 2001]  # u_2000 is needed by the step at 2001
    for k in held:
        assert est[k, 1] == est[k - 1, 1] and est[k, 2] == est[k - 1, 2]
    assert np.all(est[2010:, 3] == 0)


class _Recorder:
    """Fake estimator: θ̂ = 0.01·(steps since reset), ω̂ = 100; status 1 on the first step."""

    def __init__(self) -> None:
        self.resets: list[tuple[float, float]] = []
        self.steps: list[tuple[float, float, float, float]] = []

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        self.resets.append((theta0, omega0))
        self.n = 0

    def step(self, i_ab, u_ab_prev):
        self.steps.append((*i_ab, *u_ab_prev))
        if not all(map(math.isfinite, (*i_ab, *u_ab_prev))):
            return 0.0, 0.0, -1
        self.n += 1
        return 0.01 * self.n, 100.0, 1 if self.n == 1 else 0


def test_hold_restarts_the_estimator_after_skipped_steps(tmp_path):
    """After refused steps the estimator restarts at θ̂ + ω̂·T_s·(skipped + 1), ω̂."""
    from mhe_qp.estimators.offline import estimate_log

    ts = 1e-4
    rows = good_rows(18, ts)
    rows[5][3] = "nan"  # the step at row 5 is refused
    rows[9][2] = "inf"  # row 9 held (its step is taken); the step at row 10 (u_9) is refused
    rows[13][4] = "nan"  # rows 13 and 14 refused: two steps skipped
    rows[14][3] = "nan"
    log = tmp_path / "log.csv"
    log.write_text(csv_text(rows))
    est, out = _Recorder(), tmp_path / "est.csv"
    with LogStream(log, ts=ts, on_bad_sample="hold") as stream:
        summary = estimate_log(stream, est, out, pole_pairs=4)
    got = read_estimate(out)
    assert got[:, 3].tolist() == [1, 0, 0, 0, 0, -1, 1, 0, 0, -1, -1, 1, 0, -1, -1, 1, 0, 0]
    assert summary.held == 5
    # the estimator's θ̂ before each gap: 0.05 (row 4), 0.04 (row 9: its step was taken,
    # although the row is written as held), 0.02 (row 12); ω̂ = 100 rad/s
    expected = [(0.0, 0.0), (0.05 + 100 * ts * 2, 100.0), (0.04 + 100 * ts * 2, 100.0),
                (0.02 + 100 * ts * 3, 100.0)]  # fmt: skip
    assert len(est.resets) == len(expected)
    for (a, b), (c, d) in zip(est.resets, expected, strict=True):
        assert math.isclose(a, c, abs_tol=1e-12) and b == d
    # refused rows never reach the estimator; the held rows repeat the last row written
    assert all(map(math.isfinite, np.ravel(est.steps)))
    for k in np.flatnonzero(got[:, 3] < 0):
        assert got[k, 1] == got[k - 1, 1]


@pytest.mark.parametrize(("backend", "formulation"), ESTIMATORS)
def test_hold_rows_after_the_refill_at_clean_level(
    backend, formulation, log_1000, tmp_path, capsys, request
):
    """A NaN current at row 2000: after the refill the θ error is back at the clean level."""
    path, log = log_1000
    args = _estimator_args(backend, formulation)
    if backend == "c":
        request.getfixturevalue("c_cache")
    bad = _spoil(path, tmp_path / "bad.csv", {(2000, 3): "nan"})
    errors = {}
    for name, src in (("clean", path), ("held", bad)):
        out = tmp_path / f"est_{name}.csv"
        code, _, err = run_cli(
            ["estimate", "-i", str(src), "-o", str(out), "--on-bad-sample", "hold", *args],
            capsys,
        )
        assert code == 0, err
        est = read_estimate(out)
        errors[name] = (np.degrees(np.angle(np.exp(1j * (est[:, 1] - log.theta_e)))), est[:, 3])
    e_clean, _ = errors["clean"]
    e_held, st = errors["held"]
    assert st[2000] == -1 and np.all(st[2001:2003] > 0) == (backend != "ekf")
    first = 2001 + int(np.argmax(st[2001:] == 0))  # the first valid row after the refill
    refill = 0 if backend == "ekf" else REFILL_ROWS[formulation]
    assert first <= 2001 + max(refill, 2) and np.all(st[first:] == 0)
    sel = slice(first, first + 300)  # 30 ms
    rms = lambda e: float(np.sqrt(np.mean(e[sel] ** 2)))  # noqa: E731
    if backend == "ekf":  # its covariance restarts from P0 too: a short transient (×2.2)
        assert rms(e_held) <= 3 * rms(e_clean), (rms(e_held), rms(e_clean))
    else:
        assert rms(e_held) <= 2 * rms(e_clean), (rms(e_held), rms(e_clean))
        assert np.abs(e_held[sel]).max() <= 2 * np.abs(e_clean[sel]).max()


# ---------------------------------------------------------------------- bad input
def good_rows(n: int = 6, ts: float = 1e-4) -> list[list[str]]:
    return [[f"{k * ts:.6f}", "1.0", "2.0", "0.1", "0.2"] for k in range(n)]


def csv_text(rows: list[list[str]], header: str = HEADER) -> str:
    return header + "".join(",".join(r) + "\n" for r in rows)


def with_cell(row: int, col: int, value: str) -> str:
    rows = good_rows()
    rows[row][col] = value
    return csv_text(rows)


# name: (file text or None for missing, extra args, expected fragments)
BAD_INPUT = {
    "missing file": (None, [], ["cannot open log", "No such file"]),
    "empty file": ("", [], ["line 1", "empty file"]),
    "header only": (HEADER, [], ["line 2", "no data rows"]),
    "column missing": (
        "t,u_alpha,u_beta,i_alpha\n0,1,2,3\n",
        [],
        ["line 1", "'i_beta'", "missing"],
    ),
    "column twice": (
        "t,u_alpha,u_beta,i_alpha,i_beta,t\n0,1,2,3,4,5\n",
        [],
        ["line 1, column 6 (t)", "twice"],
    ),
    "non-numeric cell": (with_cell(2, 3, "abc"), [], ["line 4, column 4 (i_alpha)", "'abc'"]),
    "empty cell": (with_cell(3, 1, ""), [], ["line 5, column 2 (u_alpha)", "empty cell"]),
    "short row": (
        csv_text(good_rows()).replace("0.000300,1.0,2.0,0.1,0.2", "0.000300,1.0,2.0"),
        [],
        ["line 5, column 4 (i_alpha)", "missing cell"],
    ),
    "nan current": (with_cell(1, 4, "NaN"), [], ["line 3, column 5 (i_beta)", "non-finite"]),
    "inf voltage": (with_cell(4, 2, "inf"), [], ["line 6, column 3 (u_beta)", "non-finite"]),
    "nan time": (
        with_cell(2, 0, "nan"),
        ["--on-bad-sample", "hold"],
        ["line 4, column 1 (t)", "finite"],
    ),
    "t not increasing": (
        with_cell(3, 0, "0.000100"),
        [],
        ["line 5, column 1 (t)", "does not increase", "line 4"],
    ),
    "t repeated": (with_cell(3, 0, "0.000200"), [], ["line 5, column 1 (t)", "does not increase"]),
    "jitter": (with_cell(4, 0, "0.000402"), [], ["line 6, column 1 (t)", "differs from T_s"]),
    "jitter against --ts": (
        csv_text(good_rows()),
        ["--ts", "1.05e-4"],
        ["line 3, column 1 (t)", "differs from T_s", "given"],
    ),
    "one row, no --ts": (csv_text(good_rows(1)), [], ["line 2", "--ts"]),
}


@pytest.mark.parametrize("backend", ["python", "c"])
@pytest.mark.parametrize("case", BAD_INPUT)
def test_bad_input(case, backend, tmp_path, capsys, request):
    if backend == "c":  # the compiled CSV fast path declines: the messages are the same
        request.getfixturevalue("c_cache")
    text, extra, fragments = BAD_INPUT[case]
    extra = [*extra, "--backend", backend]
    log = tmp_path / "log.csv"
    if text is not None:
        log.write_text(text)
    out = tmp_path / "est.csv"
    js = tmp_path / "est.json"
    code, _stdout, err = run_cli(
        ["estimate", "-i", str(log), "-o", str(out), "--json", str(js), *extra], capsys
    )
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("mhe-qp: error: ") and str(log) in lines[0]
    for frag in fragments:
        assert frag in lines[0], (frag, lines[0])
    assert "Traceback" not in err and "np.float64" not in err
    assert not out.exists() and not js.exists()
    assert leftovers(tmp_path) == []


MOTOR_FILES = {
    "unknown key": ("R = 1.9\nL = 3e-3\npsi_f = 0.1\npole_pairs = 4\nRs = 2\n", "'Rs'"),
    "non-positive": ("R = 1.9\nL = -3e-3\npsi_f = 0.1\npole_pairs = 4\n", "'L'"),
    "missing key": ("R = 1.9\nL = 3e-3\npole_pairs = 4\n", "'psi_f'"),
    "not TOML": ("R = = 1.9\n", "invalid TOML"),
}


@pytest.mark.parametrize("case", MOTOR_FILES)
def test_bad_motor_toml(case, log_1000, tmp_path, capsys):
    text, fragment = MOTOR_FILES[case]
    motor = tmp_path / "motor.toml"
    motor.write_text(text)
    out = tmp_path / "est.csv"
    code, _, err = run_cli(
        ["estimate", "-i", str(log_1000[0]), "-o", str(out), "--motor", str(motor)], capsys
    )
    assert code == 2
    line = err.strip()
    assert "\n" not in line and str(motor) in line and fragment in line
    assert not out.exists() and leftovers(tmp_path) == []


def test_bad_sample_in_a_later_block_leaves_nothing(log_1000, tmp_path, capsys):
    """The error comes after rows were written: the temporary file must go too."""
    path, _log = log_1000
    bad = _spoil(path, tmp_path / "late.csv", {(2500, 1): "1.2.3"})
    out = tmp_path / "est.csv"
    code, _, err = run_cli(
        ["estimate", "-i", str(bad), "-o", str(out), "--block-bytes", "4096"], capsys
    )
    assert code == 2
    assert "line 2502, column 2 (u_alpha)" in err and "'1.2.3'" in err
    assert not out.exists() and leftovers(tmp_path) == []


def test_bad_options(log_1000, tmp_path, capsys):
    out = tmp_path / "est.csv"
    cases = [
        (["--formulation", "condensed", "--eta", "eta_x=1"], "unknown weight 'eta_x'"),
        (["--formulation", "condensed", "--eta", "-1"], "positive"),
        (["--eta", "1"], "--eta does not apply to formulation 'nonlinear'"),
        (["--eta", "eta_phi=1"], "--formulation condensed"),
        (["--angle-output", "type3"], "pll.angle_output does not apply to formulation"),
        (["--estimator", "kalman"], "--estimator"),
        (["--estimator", "ekf", "--horizon", "3"], "--horizon does not apply to --estimator ekf"),
        (
            ["--estimator", "ekf", "--horizon", "3", "--eta", "1", "--solver", "osqp"],
            "--solver, --horizon and --eta do not apply to --estimator ekf",
        ),
        (["--solver", "nope"], "unknown solver 'nope'"),
        (["--horizon", "-1"], "horizon"),
        (["--formulation", "condensed", "--horizon", "0"], "needs N >= 1"),
        (["--skip", "-1"], "--skip"),
        (["--on-bad-sample", "skip"], "--on-bad-sample"),
        (["--json", str(tmp_path / "no" / "m.json")], "does not exist"),
        (["-o", str(log_1000[0])], "overwrite the input"),
    ]
    for extra, fragment in cases:
        code, _, err = run_cli(["estimate", "-i", str(log_1000[0]), "-o", str(out), *extra], capsys)
        assert code == 2, extra
        assert fragment in err and "\n" not in err.strip(), (extra, err)
    assert not out.exists()


@pytest.mark.parametrize("target", ["json missing folder", "json is a folder", "csv is a folder"])
def test_outputs_checked_before_the_log_is_read(target, log_1000, tmp_path, capsys):
    """A bad output is reported before the log (whose line 2502 is bad) is processed."""
    log = _spoil(log_1000[0], tmp_path / "late.csv", {(2500, 1): "1.2.3"})
    (tmp_path / "folder").mkdir()
    out, js = tmp_path / "est.csv", tmp_path / "est.json"
    if target == "json missing folder":
        js, fragment = tmp_path / "no" / "m.json", "does not exist"
    elif target == "json is a folder":
        js, fragment = tmp_path / "folder", "is a folder"
    else:
        out, fragment = tmp_path / "folder", "is a folder"
    argv = ["estimate", "-i", str(log), "-o", str(out), "--json", str(js), "--block-bytes", "4096"]
    code, _, err = run_cli(argv, capsys)
    assert code == 2 and fragment in err and "line 2502" not in err, err
    assert leftovers(tmp_path) == [] or leftovers(tmp_path) == ["folder"]


def test_estimate_log_checks_the_json_output_first(tmp_path):
    from mhe_qp.errors import InvalidParameterError
    from mhe_qp.estimators.offline import estimate_log

    log = tmp_path / "log.csv"
    log.write_text(csv_text(good_rows(20)))
    est = _Recorder()
    for bad in (tmp_path / "no" / "m.json", tmp_path, tmp_path / "est.csv"):
        with LogStream(log) as stream, pytest.raises(InvalidParameterError):
            estimate_log(stream, est, tmp_path / "est.csv", pole_pairs=4, json_path=bad)
    assert est.steps == [] and leftovers(tmp_path) == []


def test_console_script_prints_one_line_no_traceback(tmp_path):
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    out = tmp_path / "est.csv"
    proc = subprocess.run(
        [sys.executable, "-c", "from mhe_qp.cli import main; main()", "estimate", "-i",
         str(tmp_path / "nope.csv"), "-o", str(out)],
        capture_output=True, text=True, env=env, check=False, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "nope.csv" in proc.stderr
    assert "Traceback" not in proc.stderr and not out.exists()


# ---------------------------------------------------------------------- library pieces
def test_stream_line_numbers_across_blocks(tmp_path):
    rows = good_rows(3000)
    rows[2345][4] = "zz"
    path = tmp_path / "long.csv"
    text = csv_text(rows)
    # a blank line early on shifts every later line number by one
    text = text.replace("\n", "\n\n", 2).replace("\n\n", "\n", 1)
    path.write_text(text)
    with pytest.raises(LogDataError) as exc, LogStream(path, block_bytes=2048) as s:
        for _ in s:
            pass
    assert exc.value.line == 2345 + 3 and exc.value.column == 5 and exc.value.name == "i_beta"


def test_stream_chunks_cover_the_file(tmp_path):
    rows = good_rows(5000)
    path = tmp_path / "long.csv"
    path.write_text(csv_text(rows))
    with LogStream(path, block_bytes=4096) as s:
        chunks = list(s)
        assert s.bytes_done == s.size
    assert len(chunks) > 10 and max(len(c) for c in chunks) < 200
    t = np.concatenate([c.t for c in chunks])
    np.testing.assert_allclose(t, np.arange(5000) * 1e-4, atol=1e-9)
    assert math.isclose(s.ts, 1e-4, rel_tol=1e-9)


@pytest.mark.parametrize("decimals", [0, 4, 7, 9])
def test_format_fixed_round_trips(decimals):
    rng = np.random.default_rng(decimals)
    x = np.concatenate(
        [rng.normal(0, 1, 200), rng.normal(0, 1e4, 200), [0.0, -0.0, 1e-12, -1e-12, 12.5, -3.0]]
    )
    mat = format_fixed(x, decimals)
    text = [bytes(r[r != 0]).decode() for r in mat]
    back = np.array([float(s) for s in text])
    np.testing.assert_allclose(back, x, atol=0.5001 * 10.0**-decimals, rtol=1e-15)
    assert all(not s.startswith("-") or float(s) != 0.0 for s in text)  # no "-0"


def test_writer_non_finite_fallback():
    buf = io.BytesIO()
    write_estimate_rows(
        buf, np.array([0.0, 1e-4]), np.array([np.nan, 1.0]), np.array([1.0, 2.0]), np.array([0, 0])
    )
    assert buf.getvalue().decode().splitlines()[0].startswith("0.0,nan,")


@pytest.fixture(scope="module")
def fast(c_cache):
    lib = load_fastcsv()
    if lib is None:
        pytest.skip("no C compiler for the compiled CSV path")
    return lib


def test_fastcsv_writes_the_same_bytes(fast):
    rng = np.random.default_rng(7)
    n = 5000
    t = np.arange(n) * 1e-4 + 12.0
    th = rng.uniform(-math.pi, math.pi, n)
    om = rng.normal(0, 500, n)
    om[:3] = [0.0, -0.0, -1e-9]
    st = rng.integers(-2, 3, n)
    ref, got = io.BytesIO(), io.BytesIO()
    write_estimate_rows(ref, t, th, om, st)
    write_estimate_rows(got, t, th, om, st, fast)
    assert got.getvalue() == ref.getvalue()


def test_fastcsv_parses_like_numpy(fast):
    cells = ["1e-3", "-0", "1.5E+02", " 2.5 ", "nan", "-inf", "0.1234567890123456789",
             "123456789012345678901234", "7.", ".25", "+3", "4.9e-324", "1e308"]  # fmt: skip
    rows = [",".join([str(k), *cells[k % len(cells) :][:4], "x"]) for k in range(40)]
    block = ("\n".join(r for r in rows if r.count(",") == 5) + "\n").encode()
    n = block.count(b"\n")
    ref = np.loadtxt(io.BytesIO(block), delimiter=",", usecols=(0, 1, 2, 3, 4), ndmin=2)
    got = fast.parse(block, n, ",", 6, (0, 1, 2, 3, 4))
    assert got is not None
    np.testing.assert_array_equal(got, ref)  # bit for bit, NaN where NaN
    for bad in (b'1,"2",3\n', b"1,2,3\n\n", b"1,2\n", b"1,abc,3\n", b"1,0x10,3\n", b"1,,3\n"):
        assert fast.parse(bad, bad.count(b"\n"), ",", 3, (0, 1, 2)) is None, bad


# ---------------------------------------------------------------------- default quality
def estimate_rms(tmp_path, capsys, log, *, skip, until=None, motor=None, formulation=None) -> dict:
    path = tmp_path / "log.csv"
    write_log_csv(path, log)
    out = tmp_path / "est.csv"
    extra = []
    if motor is not None:
        toml = tmp_path / "motor.toml"
        toml.write_text(
            f"R = {motor.R!r}\nL = {motor.L!r}\npsi_f = {motor.psi_f!r}\n"
            f"pole_pairs = {motor.pole_pairs}\n"
        )
        extra = ["--motor", str(toml)]
    if formulation is not None:
        extra += ["--formulation", formulation]
    code, _, err = run_cli(
        ["estimate", "-i", str(path), "-o", str(out), "--horizon", "2", "--skip", str(skip),
         *extra],
        capsys,
    )  # fmt: skip
    assert code == 0, err
    est = read_estimate(out)
    sel = log.t >= skip
    if until is not None:
        sel &= log.t <= until
    e = np.degrees(np.angle(np.exp(1j * (est[sel, 1] - log.theta_e[sel]))))
    return {"rms": float(np.sqrt(np.mean(e**2))), "omega": est[sel, 2], "true": log.omega_e[sel]}


#: The quality targets hold for the φ-form of mhe_qp/docs/estimate.md's table and for the default.
FORMULATIONS = pytest.mark.parametrize(
    "formulation", ["condensed", None], ids=["condensed", "default"]
)


@FORMULATIONS
@pytest.mark.parametrize(
    ("rpm", "limit", "duration"), [(1000, 0.5, 0.4), (170, 0.5, 0.6), (70, 1.0, 0.8)]
)
def test_default_quality_steady(rpm, limit, duration, formulation, tmp_path, capsys):
    log = simulate_drive_log(MOTOR, rpm, duration, seed=3)
    r = estimate_rms(tmp_path, capsys, log, skip=0.2, formulation=formulation)
    assert r["rms"] <= limit


@FORMULATIONS
@pytest.mark.parametrize(("fR", "fL", "fP"), [(1.2, 1.2, 1.2), (0.8, 0.8, 0.8), (1.2, 0.8, 1.2)])
def test_default_quality_parameter_errors(fR, fL, fP, formulation, tmp_path, capsys):
    log = simulate_drive_log(MOTOR, 1000, 0.4, seed=4)
    model = replace(MOTOR, R=MOTOR.R * fR, L=MOTOR.L * fL, psi_f=MOTOR.psi_f * fP)
    r = estimate_rms(tmp_path, capsys, log, skip=0.2, motor=model, formulation=formulation)
    assert r["rms"] <= 1.0


@FORMULATIONS
def test_default_quality_reversal(formulation, tmp_path, capsys):
    """±300 rpm through zero in 0.2 s (3000 rpm/s) under a constant load."""
    log = simulate_drive_log(MOTOR, [(0, 300), (0.3, 300), (0.5, -300)], 0.6, seed=0)
    r = estimate_rms(tmp_path, capsys, log, skip=0.25, until=0.55, formulation=formulation)
    fast = np.abs(r["true"]) > 2 * math.pi * 150 * MOTOR.pole_pairs / 60  # |n| > 150 rpm
    assert np.all(np.sign(r["omega"][fast]) == np.sign(r["true"][fast]))
    assert r["rms"] <= 5.0
