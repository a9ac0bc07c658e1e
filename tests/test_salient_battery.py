"""The battery's salient set: salient logs, each estimator on the model it can use."""

from __future__ import annotations

from mhe_qp.scenarios.battery_cases import cases, make_log, theta_bound
from mhe_qp.scenarios.battery_estimators import for_case, run_config
from mhe_qp.scenarios.benchmarks.salient_cases import salient_estimators

from mhe_qp.estimators.config import EstimatorConfig


def test_salient_set_compares_active_flux_with_surface_estimators() -> None:
    case = cases(quick=True, salient=True)[0]  # L_q/L_d = 2, 1000 rpm, 0.5 → 3 N·m
    assert case.config.motor.salient and case.name.startswith("IPM")
    log = make_log(case)  # the MTPA drive of mhe_qp.drive.salient_drive.SalientDrive
    assert theta_bound(case, log) is None  # the bound's model is the surface machine
    surface = for_case(EstimatorConfig(), case)  # the default MHE has no salient form
    assert not surface.motor.salient
    assert 0.5 * (case.config.motor.Ld + case.config.motor.Lq) == surface.motor.L
    ekf = salient_estimators()["active-flux EKF (its Q)"]
    assert for_case(ekf, case).motor == case.config.motor
    r_ekf, r_mhe = run_config(ekf, case, log), run_config(EstimatorConfig(), case, log)
    # measured 0.064° and 5.6° rms (seed 1)
    assert r_ekf["theta_rms"] < 0.3 and r_mhe["theta_rms"] > 10 * r_ekf["theta_rms"]
