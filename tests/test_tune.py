"""mhe-qp tune: seeded Optuna tuning of MHE / EKF weights on a log with truth."""

import math

import numpy as np
import pytest
from _helpers import run_cli

from mhe_qp.estimators.config import EstimatorConfig, apply_overrides
from mhe_qp.logio.logsim import simulate_drive_log, write_log_csv
from mhe_qp.logio.readers import read_log
from mhe_qp.model.motor import MotorParams
from mhe_qp.studies.tune import FAILED_VALUE, Objective, evaluate, run_metrics, search_space, tune


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("tune")
    a = write_log_csv(d / "a.csv", simulate_drive_log(MotorParams(), 300, 0.2, seed=2, theta0=1))
    b = write_log_csv(d / "b.csv", simulate_drive_log(MotorParams(), 600, 0.2, seed=3))
    return a, b


def test_objective_is_rms_plus_penalty_over_the_bound():
    o = Objective(theta_max_bound_deg=5.0, penalty_per_deg=2.0)
    assert o.value({"theta_rms_deg": 1.0, "theta_max_deg": 4.0}) == 1.0
    assert o.value({"theta_rms_deg": 1.0, "theta_max_deg": 8.0}) == 7.0
    assert o.value({"theta_rms_deg": math.nan, "theta_max_deg": 1.0}) == FAILED_VALUE


def test_run_metrics_flags_a_lost_angle():
    n, ts = 2000, 1e-4
    th = np.zeros(n)
    truth = np.zeros(n)
    w = np.zeros(n)
    assert not run_metrics(th, w, truth, w, ts, 4)["lost_angle"]
    th[1500:1600] = 3.0  # 172° for 10 ms: not yet lost (more than 10 ms is)
    assert not run_metrics(th, w, truth, w, ts, 4)["lost_angle"]
    th[1500:1602] = 3.0
    m = run_metrics(th, w, truth, w, ts, 4)
    assert m["lost_angle"] and m["theta_max_deg"] == pytest.approx(math.degrees(3.0))


def test_search_spaces():
    condensed = apply_overrides(EstimatorConfig(), {"mhe.formulation": "condensed"})
    mhe = {p.name: p for p in search_space(condensed)}
    assert set(mhe) == {
        "mhe.weights.eta_i",
        "mhe.weights.eta_phi",
        "pll.speed_bandwidth_hz",
        "pll.angle_output",
    }
    assert mhe["mhe.weights.eta_phi"].low == pytest.approx(1e-6)
    ekf = {p.name for p in search_space(EstimatorConfig(kind="ekf"))}
    assert ekf == {f"ekf.q_diag[{j}]" for j in range(4)} | {"ekf.r_var"}
    # the default MHE is the speed-state MHE with ψ_f and T_L: its covariances, log ranges
    default = {p.name: p for p in search_space(EstimatorConfig())}
    nl = EstimatorConfig().nonlinear
    assert set(default) == {f"nonlinear.q_diag[{j}]" for j in range(4)} | {
        "nonlinear.r_var",
        "nonlinear.q_psi",
        "nonlinear.q_load",
    }
    q = default["nonlinear.q_load"]
    assert (q.low, q.start, q.high) == pytest.approx((nl.q_load / 1e3, nl.q_load, nl.q_load * 1e3))
    assert default["nonlinear.q_psi"].low == pytest.approx(nl.q_psi / 1e3)


def test_ekf_tuning_is_seeded_and_never_worse_than_the_start(logs):
    log = read_log(logs[0], require_truth=True)
    start = EstimatorConfig(kind="ekf")
    r1 = tune(start, log, trials=6, seed=3)
    r2 = tune(start, log, trials=6, seed=3)
    assert r1.params == r2.params and r1.value == r2.value
    start_value = Objective().value(evaluate(start, log))
    assert r1.value <= start_value  # trial 0 is the start
    assert r1.history[0] == pytest.approx(start_value)


def test_storage_resumes(logs, tmp_path):
    log = read_log(logs[1], require_truth=True)
    url = f"sqlite:///{tmp_path / 'tune.db'}"
    start = EstimatorConfig(kind="ekf")
    first = tune(start, log, trials=3, storage=url, seed=1)
    again = tune(start, log, trials=5, storage=url, seed=1)
    assert (first.new_trials, again.new_trials, again.trials) == (3, 2, 5)
    assert again.study_name == first.study_name
    assert tune(start, log, trials=5, storage=url, seed=1).new_trials == 0


def test_cli_tunes_the_mhe_and_writes_an_estimator_file(logs, tmp_path, capsys):
    out = tmp_path / "tuned.toml"
    args = ["tune", "-i", str(logs[0]), "-o", str(out), "--trials", "3"]
    code, stdout, err = run_cli(
        [*args, "--validate", str(logs[1]), "--formulation", "condensed", "--objective", "single"],
        capsys,
    )
    assert code == 0, err
    for word in ("θ rms", "θ max", "speed rms", "tuning: a.csv", "validation: b.csv", "tuned"):
        assert word in stdout
    cfg = EstimatorConfig.from_toml(out)
    assert cfg.kind == "mhe" and set(cfg.mhe.weights) == {"eta_i", "eta_phi"}
    # the file is what estimate --config reads
    est_out = tmp_path / "est.csv"
    code, stdout, err = run_cli(
        ["estimate", "-i", str(logs[1]), "-o", str(est_out), "--config", str(out)], capsys
    )
    assert code == 0, err
    assert est_out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--trials", "0"], "--trials must be a positive integer"),
        (["--timeout", "-1"], "--timeout must be positive"),
        (["--estimator", "kalman"], "--estimator must be mhe or ekf"),
        (["--storage", "nosuchdb://x"], "--storage nosuchdb://x"),
        (["--columns", "t"], "NAME=FILE_COLUMN"),
    ],
)
def test_cli_errors_are_one_line(logs, tmp_path, capsys, args, message):
    out = tmp_path / "t.toml"
    code, _, err = run_cli(["tune", "-i", str(logs[1]), "-o", str(out), *args], capsys)
    assert code == 2 and err.count("\n") == 1 and message in err, err
    assert not out.exists()


def test_cli_checks_the_output_before_tuning(logs, tmp_path, capsys):
    out = tmp_path / "missing" / "t.toml"
    code, _, err = run_cli(["tune", "-i", str(logs[1]), "-o", str(out)], capsys)
    assert code == 2 and "t.toml" in err and err.count("\n") == 1


def test_cli_log_without_truth(tmp_path, capsys):
    src = write_log_csv(
        tmp_path / "x.csv", simulate_drive_log(MotorParams(), 500, 0.05), truth=False
    )
    code, _, err = run_cli(["tune", "-i", str(src), "-o", str(tmp_path / "t.toml")], capsys)
    assert code == 2 and "theta_e" in err


def test_speed_state_mhe_tunes_its_covariances():
    """The speed-state MHE has no weights and no PLL: its q_diag and r_var are tuned."""
    from mhe_qp.estimators.config import EstimatorConfig
    from mhe_qp.studies.tune import config_of, search_space

    start = EstimatorConfig.from_dict({"mhe": {"formulation": "nonlinear"}})
    names = [p.name for p in search_space(start)]
    q_diag = [f"nonlinear.q_diag[{j}]" for j in range(4)]
    assert names == [*q_diag, "nonlinear.r_var", "nonlinear.q_psi", "nonlinear.q_load"]
    plain = apply_overrides(start, {"nonlinear.flux_state": False, "nonlinear.load_state": False})
    assert [p.name for p in search_space(plain)] == [*q_diag, "nonlinear.r_var"]
    tuned = config_of(start, {"nonlinear.q_diag[3]": 7.0, "nonlinear.r_var": 0.02})
    assert tuned.nonlinear.q_diag == (*start.nonlinear.q_diag[:3], 7.0)
    assert tuned.nonlinear.r_var == 0.02 and tuned.ekf == start.ekf and tuned.pll == start.pll


def test_cli_tunes_the_default_speed_state_mhe(logs, tmp_path, capsys):
    """Without --formulation: the default estimator, the speed-state MHE, its covariances."""
    out = tmp_path / "tuned.toml"
    code, stdout, err = run_cli(
        ["tune", "-i", str(logs[0]), "-o", str(out), "--trials", "3", "--no-progress"], capsys
    )
    assert code == 0, err
    assert "nonlinear.q_load" in stdout and "mhe.weights" not in stdout
    cfg = EstimatorConfig.from_toml(out)
    assert cfg.mhe.formulation == "nonlinear" and cfg.mhe.weights == {}
    assert cfg.nonlinear.load_state and cfg.nonlinear.flux_state
    est_out = tmp_path / "est.csv"
    code, stdout, err = run_cli(
        ["estimate", "-i", str(logs[1]), "-o", str(est_out), "--config", str(out)], capsys
    )
    assert code == 0, err
    assert "mhe nonlinear N=2" in stdout
