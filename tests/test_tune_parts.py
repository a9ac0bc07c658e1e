"""The generalising tuning: parts, robust score, refusal on validation, --jobs independence."""

import json
import math

import pytest
from _helpers import run_cli

from mhe_qp.estimators.config import EstimatorConfig
from mhe_qp.logio.logsim import simulate_drive_log, write_log_csv
from mhe_qp.logio.readers import read_log
from mhe_qp.model.motor import MotorParams
from mhe_qp.studies.tune import Param
from mhe_qp.studies.tune_parts import (
    RobustObjective,
    make_parts,
    prior_penalty,
    score_parts,
    tune_parts,
)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("tune_parts")
    m = MotorParams()
    # a steady log for tuning; a speed step to validate: weights that trust a constant
    # speed (the EKF's ω noise drawn down) lag the step, far worse than the defaults there
    steady = simulate_drive_log(m, 500, 0.4, seed=2, theta0=1)
    step = simulate_drive_log(m, [(0, 300), (0.15, 300), (0.25, 1200)], 0.4, seed=3, theta0=1)
    return write_log_csv(d / "steady.csv", steady), write_log_csv(d / "step.csv", step)


def test_parts_alternate_and_need_both_roles(logs):
    log = read_log(logs[0], require_truth=True)
    parts = make_parts([log], segments=2)
    assert [p.role for p in parts] == ["tuning", "validation"]
    assert parts[0].log.t[-1] < parts[1].log.t[0] and parts[0].name == "steady.csv [1/2]"
    with pytest.raises(Exception, match="needs a validation part"):
        make_parts([log], segments=1)
    with pytest.raises(Exception, match="shorter than the skip"):
        make_parts([log], segments=8)
    other = read_log(logs[1], require_truth=True)
    fixed = make_parts([log], [other])
    assert [(p.name, p.role) for p in fixed] == [
        ("steady.csv", "tuning"),
        ("step.csv", "validation"),
    ]


def test_score_is_the_worst_log_ratio_plus_the_lost_share_and_the_prior_is_quadratic():
    obj = RobustObjective(prior=0.5, percentile=100, worse_weight=0)
    ms = [
        {"theta_rms_deg": 2.0, "theta_max_deg": 1.0, "lost_angle": False},
        {"theta_rms_deg": 0.5, "theta_max_deg": 1.0, "lost_angle": True},
    ]
    assert score_parts(ms, [1.0, 1.0], obj) == pytest.approx(math.log(2.0) + 0.5)
    space = [Param("a", 0.1, 10.0, start=1.0), Param("b", choices=("x", "y"), start="x")]
    assert prior_penalty({"a": math.e, "b": "y"}, space, 0.5) == pytest.approx(0.5)


def test_results_do_not_depend_on_jobs(logs):
    log = read_log(logs[0], require_truth=True)
    parts = make_parts([log], segments=2)
    start = EstimatorConfig(kind="ekf")
    one = tune_parts(start, parts, trials=5, seed=4, jobs=1)
    two = tune_parts(start, parts, trials=5, seed=4, jobs=2)
    assert one.trials == two.trials and one.params == two.params
    assert one.trials[0]["value"] == pytest.approx(0.0)  # trial 0 is the start


def test_cli_refuses_a_result_worse_on_the_validation_log(logs, tmp_path, capsys):
    out, study = tmp_path / "tuned.toml", tmp_path / "study.json"
    argv = ["tune", "-i", logs[0], "--validate", logs[1], "-o", out, "--estimator", "ekf"]
    argv += ["--trials", "12", "--prior", "0", "--revert-tol", "none", "--study-out", study]
    # the one-part worst case over the whole ranges (up to 1000x)
    argv += ["--stress", "none", "--percentile", "100", "--span", "1000"]
    code, stdout, err = run_cli(argv, capsys)
    assert code == 2 and err.count("\n") == 1, err
    assert "worse than the start on the validation parts" in err and not out.exists()
    assert "tuning: steady.csv" in stdout and "validation: step.csv" in stdout
    doc = json.loads(study.read_text())
    assert doc["kind"] == "mhe-qp tune" and doc["worse_on_validation"] and not doc["written"]
    assert doc["scores"]["validation"]["tuned"] > doc["scores"]["validation"]["start"]
    assert doc["scores"]["tuning"]["tuned"] < doc["scores"]["tuning"]["start"]
    # report plots the study file
    html = tmp_path / "report.html"
    code, _, err = run_cli(["report", study, "--out", html], capsys)
    assert code == 0, err
    page = html.read_text()
    assert "Tuning studies" in page and "not written" in page and "data:image/png" in page
    # --write-anyway writes it, says so, and exits 3
    code, _, err = run_cli([*argv, "--write-anyway"], capsys)
    assert code == 3 and "written because of --write-anyway" in err and out.exists()
    assert EstimatorConfig.from_toml(out).kind == "ekf"
