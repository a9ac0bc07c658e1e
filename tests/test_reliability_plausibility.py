"""Issue 27 item 3: no implausible log passes in silence (the silent-and-wrong class).

Each case is a log that ``estimate`` used to run with exit code 0 and a wrong answer (or
``log check`` to pass): the plausibility gate (mhe_qp.logio.plausible) now refuses it with
exit code 2 and names the check, before any estimation; ``--no-check`` runs it and records
the error in the JSON. The clean logs at the end guard against false alarms.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from _helpers import run_cli

from mhe_qp.logio.logsim import simulate_drive_log
from mhe_qp.model.motor import MotorParams

MOTOR_TOML = "R = 1.9\nL = 0.003\npsi_f = 0.1\npole_pairs = 4\n"
COLS = ["t", "u_alpha", "u_beta", "i_alpha", "i_beta", "theta_e", "omega_e"]


@pytest.fixture(scope="module")
def data() -> np.ndarray:
    log = simulate_drive_log(MotorParams(), 1000.0, 0.12, seed=1)
    return np.column_stack(
        [log.t, log.u[:, 0], log.u[:, 1], log.i[:, 0], log.i[:, 1], log.theta_e, log.omega_e]
    )


def write(path, arr, cols=COLS):
    np.savetxt(path, arr, fmt="%.10g", delimiter=",", header=",".join(cols), comments="")
    return path


@pytest.fixture
def motor(tmp_path):
    p = tmp_path / "motor.toml"
    p.write_text(MOTOR_TOML)
    return p


def estimate(tmp_path, capsys, log, motor, *extra):
    argv = ["estimate", "--motor", str(motor), "-i", str(log), "-o", str(tmp_path / "e.csv")]
    return run_cli([*argv, "--no-progress", *extra], capsys)


def refused(code, err, check):
    assert code == 2, err
    lines = err.strip().splitlines()
    assert lines[-1].startswith("mhe-qp: error: ") and f"{check}:" in lines[-1], err
    assert "Traceback" not in err
    return lines[-1]


def scaled(arr, cols, factor):
    out = arr.copy()
    out[:, cols] *= factor
    return out


def test_voltage_in_kv_is_refused(tmp_path, capsys, data, motor):
    log = write(tmp_path / "kv.csv", scaled(data, [1, 2], 1e-3))
    line = refused(*estimate(tmp_path, capsys, log, motor)[::2], "voltage-unit")
    assert "kV" in line


def test_all_zero_voltage_and_current_is_refused(tmp_path, capsys, data, motor):
    log = write(tmp_path / "zero.csv", scaled(data, [1, 2, 3, 4], 0.0))
    refused(*estimate(tmp_path, capsys, log, motor)[::2], "excitation")


def test_voltage_five_rows_late_is_refused(tmp_path, capsys, data, motor):
    late = data.copy()
    late[5:, 1:3] = data[:-5, 1:3]
    log = write(tmp_path / "late.csv", late)
    line = refused(*estimate(tmp_path, capsys, log, motor)[::2], "voltage-lag")
    assert "5 samples" in line and "5 rows up" in line


def test_voltage_five_rows_late_without_truth_is_refused(tmp_path, capsys, motor):
    # without truth only the voltage's changes show a lag: a speed step (a steady log
    # cannot, the lag acting as an angle offset)
    log = simulate_drive_log(MotorParams(), [(0, 500), (0.05, 500), (0.0501, 1000)], 0.12)
    late = np.column_stack([log.t, log.u, log.i])
    late[5:, 1:3] = late[:-5, 1:3].copy()
    log = write(tmp_path / "late.csv", late, COLS[:5])
    line = refused(*estimate(tmp_path, capsys, log, motor)[::2], "voltage-lag")
    assert "5 samples" in line


@pytest.mark.parametrize(
    "backend", [["--estimator", "ekf"], ["--formulation", "condensed"], ["--backend", "c"]]
)
def test_time_in_ms_is_refused_by_every_backend(tmp_path, capsys, data, motor, backend):
    log = write(tmp_path / "ms.csv", scaled(data, [0], 1e3))
    line = refused(*estimate(tmp_path, capsys, log, motor, *backend)[::2], "time-unit")
    assert "ms" in line
    assert not (tmp_path / "e.csv").exists()


def test_extra_cell_is_refused(tmp_path, capsys, data, motor):
    log = write(tmp_path / "extra.csv", data)
    lines = log.read_text().splitlines()
    lines[300] += ",7"
    log.write_text("\n".join(lines) + "\n")
    code, _, err = estimate(tmp_path, capsys, log, motor)
    assert code == 2 and "line 301: extra cell" in err, err


def test_parquet_mapping_two_names_onto_one_column_is_refused(tmp_path, capsys, data, motor):
    import pyarrow as pa
    import pyarrow.parquet as pq

    log = tmp_path / "log.parquet"
    pq.write_table(pa.table({c: data[:, j] for j, c in enumerate(COLS)}), log)
    code, _, err = estimate(tmp_path, capsys, log, motor, "--columns", "u_alpha=u_beta")
    assert code == 2 and "u_alpha and u_beta would both read column 3" in err, err


def test_no_check_runs_and_records_the_error(tmp_path, capsys, data, motor):
    log = write(tmp_path / "kv.csv", scaled(data, [1, 2], 1e-3))
    js = tmp_path / "e.json"
    code, _, err = estimate(tmp_path, capsys, log, motor, "--no-check", "--json", str(js))
    assert code == 0, err
    assert "warning: ignored by --no-check: voltage-unit" in err
    checks = json.loads(js.read_text())["checks"]
    assert checks["checked"] is False and checks["errors"][0].startswith("voltage-unit:")


def test_no_check_does_not_pass_a_period_no_model_holds(tmp_path, capsys, data, motor):
    log = write(tmp_path / "ms.csv", scaled(data, [0], 1e3))
    line = refused(*estimate(tmp_path, capsys, log, motor, "--no-check")[::2], "time-unit")
    assert "--no-check does not pass" in line


def test_log_check_refuses_what_estimate_refuses(tmp_path, capsys, data, motor):
    log = write(tmp_path / "kv.csv", scaled(data, [1, 2], 1e-3))
    code, out, err = run_cli(["log", "check", str(log), "--motor", str(motor)], capsys)
    assert code == 2 and "error: voltage-unit" in err and "estimate refuses" in out, err


# ------------------------------------------------------------------ guards: no false alarm
def test_guard_clean_logs_pass(tmp_path, capsys, data, motor):
    for name, arr, cols in (("truth", data, COLS), ("no-truth", data[:, :5], COLS[:5])):
        log = write(tmp_path / f"{name}.csv", arr, cols)
        code, _, err = estimate(tmp_path, capsys, log, motor, "--estimator", "ekf")
        assert code == 0 and "error" not in err, (name, err)


def test_guard_another_motor_and_sample_rate_pass(tmp_path, capsys):
    m = MotorParams(R=0.2, L=4e-4, psi_f=0.02, pole_pairs=7, rated_rpm=4000.0)
    log = simulate_drive_log(m, 3000.0, 0.06, ts=50e-6, seed=2, vdc=48.0)
    arr = np.column_stack([log.t, log.u, log.i, log.theta_e, log.omega_e])
    p = write(tmp_path / "fast.csv", arr)
    motor = tmp_path / "m.toml"
    motor.write_text("R = 0.2\nL = 4e-4\npsi_f = 0.02\npole_pairs = 7\nrated_rpm = 4000.0\n")
    code, _, err = estimate(tmp_path, capsys, p, motor, "--estimator", "ekf", "--vdc", "48")
    assert code == 0 and "error" not in err, err


def test_tune_refuses_a_log_in_ms(tmp_path, capsys, data, motor):
    log = write(tmp_path / "ms.csv", scaled(data, [0], 1e3))
    argv = ["tune", "-i", str(log), "--motor", str(motor), "-o", str(tmp_path / "t.toml")]
    refused(*run_cli([*argv, "--trials", "1"], capsys)[::2], "time-unit")
    assert not (tmp_path / "t.toml").exists()
