"""Identification without an encoder: motor commissioning plan and running logs without θ."""

import shutil

import numpy as np
import pytest
from _helpers import run_cli

from mhe_qp.drive.spinup import simulate_motor_plan
from mhe_qp.drive.standstill import StandstillInverter
from mhe_qp.logio.logsim import simulate_drive_log, write_log_csv
from mhe_qp.model.motor import MotorParams
from mhe_qp.studies.motor_changes import change_lines
from mhe_qp.studies.motor_commissioning import read_motor_plan
from mhe_qp.studies.running_id import fit_running

#: The true motor: every identified parameter off the nominal (the default motor).
TRUE = MotorParams(R=2.1, L=3.3e-3, psi_f=0.095, pole_pairs=3, J=2e-4, rated_rpm=2500.0)
NOMINAL_TOML = "R = 1.9\nL = 3e-3\npsi_f = 0.1\npole_pairs = 3\nJ = 2e-4\nrated_rpm = 2500\n"
HAVE_CC = shutil.which("cc") is not None
#: Stated tolerances (mhe_qp/docs/tuning.md).
TOL = {"R": 0.03, "L": 0.03, "psi_f": 0.03}


def _write_log(path, log, names=("t", "i_a", "i_b", "i_c", "d_a", "d_b", "d_c", "v_dc")):
    cols = np.column_stack([log[k] for k in names])
    np.savetxt(path, cols, delimiter=",", header=",".join(names), comments="", fmt="%.10g")


def _motor_value(text: str, key: str) -> float:
    line = next(x for x in text.splitlines() if x.startswith(f"{key} ="))
    return float(line.split("=")[1].split("#")[0])


def test_motor_plan_fit_recovers_r_l_psi_within_tolerance(tmp_path, capsys):
    nominal = tmp_path / "nominal.toml"
    nominal.write_text(NOMINAL_TOML)
    plan = tmp_path / "plan.csv"
    argv = ["identify", "motor", "plan", "-o", plan, "--motor", nominal, "--current", "4"]
    code, _, err = run_cli([*argv, "--ramp", "0.3", "--hold", "0.3"], capsys)
    assert code == 0, err
    dc, rows = read_motor_plan(plan)
    assert {r.mode for r in rows} == {"vstep", "if"}
    log = tmp_path / "run.csv"
    _write_log(log, simulate_motor_plan(dc, rows, TRUE, StandstillInverter(), seed=2))
    out = tmp_path / "motor.toml"
    argv = ["identify", "motor", "fit", log, "--plan", plan, "--motor", nominal, "-o", out]
    code, stdout, err = run_cli([*argv, "--abc"], capsys)
    assert code == 0, err
    text = out.read_text()
    for key, tol in TOL.items():
        assert _motor_value(text, key) == pytest.approx(getattr(TRUE, key), rel=tol), key
    got = MotorParams.from_toml(out)
    assert (got.pole_pairs, got.J, got.rated_rpm) == (3, 2e-4, 2500.0)  # kept from --motor
    lines = stdout.splitlines()
    assert len(lines) == 6 and lines[0].startswith("R: 1.9 → ") and "dc steps" in lines[0]
    assert lines[3] == f"pole_pairs: 3 kept from {nominal} (not identified)"


def test_motor_plan_that_the_log_does_not_follow_is_one_line(tmp_path, capsys):
    plan = tmp_path / "plan.csv"
    assert run_cli(["identify", "motor", "plan", "-o", plan, "--current", "4"], capsys)[0] == 0
    text = plan.read_text().replace(",vstep,", ",vstepp,", 1)
    plan.write_text(text)
    log = tmp_path / "run.csv"
    log.write_text("t,i_a,i_b,i_c,d_a,d_b,d_c,v_dc\n0,0,0,0,0.5,0.5,0.5,48\n")
    out = tmp_path / "m.toml"
    argv = ["identify", "motor", "fit", log, "--plan", plan, "-o", out, "--abc"]
    code, _, err = run_cli(argv, capsys)
    assert code == 2 and err.count("\n") == 1 and "vstepp" in err and not out.exists()


def _speed_hat(log):
    """The default estimator's ω̂ with the nominal motor (no θ used; C where there is cc)."""
    from mhe_qp.estimators.config import EstimatorConfig
    from mhe_qp.estimators.factory import build_estimator
    from mhe_qp.logio.readers import LogData
    from mhe_qp.studies.tune import run_estimator

    n = log.t.shape[0]
    ld = LogData(log.t, log.u, log.i, None, None, log.ts, None)
    cfg = EstimatorConfig.from_dict({"backend": "c"}) if HAVE_CC else EstimatorConfig()
    est = build_estimator(cfg, ts=log.ts)
    assert n > 0
    return run_estimator(est, ld)[1]


@pytest.fixture(scope="module")
def running_logs():
    true = MotorParams(R=2.1, L=3e-3, psi_f=0.095)
    steps = [(0, 300), (0.08, 300), (0.16, 1000), (0.28, 1000), (0.36, 600)]
    varied = simulate_drive_log(true, steps, 0.45, seed=3, load_nm=0.5)
    steady = simulate_drive_log(true, 800, 0.3, seed=4, load_nm=0.5)
    return true, varied, steady


def test_running_log_without_theta_gives_psi_f_within_tolerance(running_logs):
    true, varied, _ = running_logs
    nom = MotorParams()
    fit = fit_running(
        varied.i, varied.u, _speed_hat(varied), varied.ts, R0=nom.R, L=nom.L, psi0=nom.psi_f,
        rated_omega_e=2000 / 60 * 2 * np.pi * 4,
    )  # fmt: skip
    assert fit.psi_f.identifiable
    assert fit.psi_f.value == pytest.approx(true.psi_f, rel=TOL["psi_f"])
    assert 0 < fit.psi_f.ci95 < 0.05 * fit.psi_f.value


def test_constant_current_reports_r_as_not_identifiable(running_logs, tmp_path, capsys):
    _, _, steady = running_logs
    src = write_log_csv(tmp_path / "steady.csv", steady, truth=False)
    out = tmp_path / "m.toml"
    code, stdout, err = run_cli(
        ["identify", "running", src, "-o", out, "--set", "kind=ekf"], capsys
    )
    assert code == 0, err
    r_line = next(x for x in stdout.splitlines() if x.startswith("R:"))
    assert "not identifiable" in r_line and "→" not in r_line  # no number for R
    assert MotorParams.from_toml(out).R == MotorParams().R  # kept, not fitted
    psi_line = next(x for x in stdout.splitlines() if x.startswith("psi_f:"))
    assert "→" in psi_line and "R fixed" in psi_line


def test_a_log_at_standstill_informs_nothing_and_writes_nothing(tmp_path, capsys):
    still = simulate_drive_log(MotorParams(), 0.0, 0.3, seed=5, load_nm=0.0)
    src = write_log_csv(tmp_path / "still.csv", still, truth=False)
    out = tmp_path / "m.toml"
    code, _, err = run_cli(["identify", "running", src, "-o", out, "--set", "kind=ekf"], capsys)
    assert code == 2 and err.count("\n") == 1 and "windows" in err and not out.exists()


def test_change_lines_say_what_changed_and_what_was_kept():
    base = MotorParams()
    new = MotorParams(R=2.0)
    lines = change_lines(base, new, {"R": "dc steps", "psi_f": "not identifiable"}, source="m.toml")
    assert lines[0] == "R: 1.9 → 2 Ω (+5.3%), identified; dc steps"
    assert lines[2] == "psi_f: 0.1 Wb kept from m.toml; not identifiable"
    assert lines[3] == "pole_pairs: 4 kept from m.toml (not identified)"
