"""tune --identify: least-squares R, L, psi_f from sensored logs (two known motors, 1 %)."""

import pytest
from _helpers import run_cli

from mhe_qp.estimators.config import EstimatorConfig
from mhe_qp.logio.logsim import simulate_drive_log, write_log_csv
from mhe_qp.model.motor import MotorParams
from mhe_qp.studies.identify import IdentifyError, identify_motor

# speed steps and a reversal: R·i and the back-EMF are separable only with speed changes
PROFILE = [(0, 300), (0.05, 300), (0.1, 1000), (0.15, 1000), (0.2, -500), (0.25, -500), (0.3, 800)]

CASES = {
    "paper motor": MotorParams(),
    "bigger motor": MotorParams(R=0.6, L=8e-3, psi_f=0.25, pole_pairs=3, J=5e-4),
}


@pytest.mark.parametrize("case", CASES)
def test_identify_to_one_percent(case):
    m = CASES[case]
    log = simulate_drive_log(m, PROFILE, 0.3, seed=2, load_nm=0.5)
    r = identify_motor(log.i, log.u, log.theta_e, log.omega_e, log.ts)
    assert pytest.approx(m.R, rel=0.01) == r.R
    assert pytest.approx(m.L, rel=0.01) == r.L
    assert r.psi_f == pytest.approx(m.psi_f, rel=0.01)
    assert 0 < r.se_R < 0.01 * m.R and 0 < r.se_L < 0.01 * m.L and 0 < r.se_psi_f < 0.01 * m.psi_f


def test_identify_one_sample_windows_exact_without_noise_or_pwm():
    # average voltages and no noise: the discrete equation holds up to the trapezoid rule
    m = MotorParams()
    log = simulate_drive_log(m, PROFILE, 0.3, seed=2, pwm=False, noise_std=0.0)
    r = identify_motor(log.i, log.u, log.theta_e, log.omega_e, log.ts, window=1)
    assert pytest.approx(m.R, rel=2e-3) == r.R
    assert pytest.approx(m.L, rel=5e-3) == r.L
    assert r.psi_f == pytest.approx(m.psi_f, rel=1e-4)


def test_identify_too_short_is_an_error():
    log = simulate_drive_log(MotorParams(), 500, 0.01, seed=1)
    with pytest.raises(IdentifyError, match="too short"):
        identify_motor(log.i, log.u, log.theta_e, log.omega_e, log.ts)


def test_cli_identify_writes_a_motor_table(tmp_path, capsys):
    m = CASES["bigger motor"]
    src = write_log_csv(tmp_path / "bench.csv", simulate_drive_log(m, PROFILE, 0.3, seed=2))
    out = tmp_path / "motor.toml"
    code, stdout, err = run_cli(
        ["tune", "--identify", "-i", str(src), "-o", str(out), "--set", "motor.pole_pairs=3"],
        capsys,
    )
    assert code == 0, err
    assert "psi_f" in stdout and "std error" in stdout
    got = MotorParams.from_toml(out, required=("R", "L", "psi_f", "pole_pairs"))
    assert pytest.approx(m.R, rel=0.01) == got.R and got.pole_pairs == 3
    assert EstimatorConfig.from_toml(out).motor == got  # also an estimator file


def test_cli_identify_without_truth_is_one_line(tmp_path, capsys):
    src = write_log_csv(
        tmp_path / "x.csv", simulate_drive_log(MotorParams(), 500, 0.05), truth=False
    )
    out = tmp_path / "motor.toml"
    code, _, err = run_cli(["tune", "--identify", "-i", str(src), "-o", str(out)], capsys)
    assert code == 2 and err.count("\n") == 1 and "theta_e" in err
    assert not out.exists()
