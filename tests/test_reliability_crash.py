"""Issue 27 item 2: no input crashes or aborts the process (the crash/abort class).

Each case used to end in a traceback or in ``std::terminate`` (exit code 134); each now is
one error line and exit code 2.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from _helpers import one_line_error as _one_line_error
from _helpers import run_cli

from mhe_qp.logio.logsim import simulate_drive_log
from mhe_qp.model.motor import MotorParams


def one_line_error(code: int, err: str) -> str:
    return _one_line_error(code, err, warnings=True)


COLS = ["t", "u_alpha", "u_beta", "i_alpha", "i_beta", "theta_e", "omega_e"]


@pytest.fixture(scope="module")
def data() -> np.ndarray:
    log = simulate_drive_log(MotorParams(), 1000.0, 0.05, seed=1)
    return np.column_stack([log.t, log.u, log.i, log.theta_e, log.omega_e])


def write(path, arr):
    np.savetxt(path, arr, fmt="%.10g", delimiter=",", header=",".join(COLS), comments="")
    return path


def test_arrow_parses_a_buffer_it_owns(monkeypatch):
    """The cause of the aborts: a Python-owned buffer released by Arrow's threads at exit.

    ``parse_block`` handed Arrow ``pa.py_buffer(block)``; Arrow's CSV reader threads drop
    their last reference to the input after ``read_csv`` returns, and the release of a
    Python-owned buffer takes the GIL — during interpreter exit (an error found right after
    the parse) the thread is unwound through a noexcept destructor: ``terminate called
    without an active exception``. The input must be an Arrow allocation (no parent).
    """
    import pyarrow.csv as pacsv

    from mhe_qp.logio import logs

    seen = []
    real = pacsv.read_csv

    def spy(source, *a, **kw):
        seen.append(source)
        return real(source, *a, **kw)

    monkeypatch.setattr(pacsv, "read_csv", spy)
    out = logs.parse_block(b"1,2\n3,4\n", 2, ",", 2, (0, 1))
    assert out.tolist() == [[1.0, 2.0], [3.0, 4.0]]
    assert len(seen) == 1 and seen[0].parent is None


@pytest.mark.parametrize("kind", ["duplicated", "swapped"])
def test_bad_timestamp_in_a_fresh_process_is_rc_2(tmp_path, data, kind):
    arr = data.copy()
    if kind == "duplicated":
        arr = np.insert(arr, 200, arr[200], axis=0)
    else:
        arr[[200, 201]] = arr[[201, 200]]
    log = write(tmp_path / "t.csv", arr)
    argv = [sys.executable, "-m", "mhe_qp", "estimate", "-i", str(log), "-o", str(tmp_path / "o")]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    assert "terminate" not in p.stderr and "Traceback" not in p.stderr
    assert "does not increase" in p.stderr


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_two_names_onto_one_column_is_one_line(tmp_path, capsys, data, fmt):
    if fmt == "csv":
        log = write(tmp_path / "l.csv", data)
    else:
        import pyarrow as pa
        import pyarrow.parquet as pq

        log = tmp_path / "l.parquet"
        pq.write_table(pa.table({c: data[:, j] for j, c in enumerate(COLS)}), log)
    argv = ["estimate", "-i", str(log), "-o", str(tmp_path / "o.csv"), "--columns"]
    code, _, err = run_cli([*argv, "i_alpha=i_beta"], capsys)
    line = one_line_error(code, err)
    assert "i_alpha and i_beta would both read column 5" in line


@pytest.mark.parametrize(("unit", "factor"), [("ms", 1e3), ("µs", 1e6), ("tick", 1e4)])
@pytest.mark.parametrize("no_check", [False, True])
def test_time_not_in_seconds_is_one_line(tmp_path, capsys, data, unit, factor, no_check):
    arr = data.copy()
    arr[:, 0] *= factor
    log = write(tmp_path / "t.csv", arr)
    argv = ["estimate", "-i", str(log), "-o", str(tmp_path / "o.csv")]
    code, _, err = run_cli([*argv, *(["--no-check"] if no_check else [])], capsys)
    line = one_line_error(code, err)
    assert "time-unit" in line and unit in line


def test_numerical_breakdown_under_no_check_is_one_line(tmp_path, capsys, data):
    """T_s = 5 ms (t × 50) passes the bounds; with --no-check the speed-state MHE's matrices
    go singular: one line naming T_s and the way to check the log, no output written."""
    arr = data.copy()
    arr[:, 0] *= 50.0
    log = write(tmp_path / "t.csv", arr)
    out = tmp_path / "o.csv"
    argv = ["estimate", "-i", str(log), "-o", str(out), "--no-check", "--backend", "python"]
    code, _, err = run_cli(argv, capsys)
    line = one_line_error(code, err)
    assert "numerics broke down" in line and "T_s = 0.005 s" in line
    assert not out.exists()
