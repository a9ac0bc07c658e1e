"""The EKF from several starts: the copy nearest the rotor is kept, whatever θ0."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.config import EstimatorConfig, apply_overrides
from mhe_qp.estimators.factory import build_estimator
from mhe_qp.estimators.multistart import MultiStart
from mhe_qp.logio.logsim import simulate_drive_log
from mhe_qp.model.angles import wrap_angle_array
from mhe_qp.model.motor import MotorParams


def _ekf(starts: int, **extra) -> EstimatorConfig:
    over = {"kind": "ekf", "ekf": {"starts": starts, "start_choice_s": 0.03}, **extra}
    return apply_overrides(EstimatorConfig(), over, source="test")


@pytest.fixture(scope="module")
def log():
    return simulate_drive_log(MotorParams(), 600.0, 0.08, load_nm=0.5, theta0=1.0, seed=3)


def _errors(est, log, theta0: float) -> np.ndarray:
    est.reset(theta0, 0.0)
    th = np.empty(log.t.size)
    for k in range(log.t.size):
        th[k] = est.step(log.i[k], log.u[k - 1] if k else log.u[0])[0]
    return np.degrees(np.abs(wrap_angle_array(th - log.theta_e)))


def test_the_copy_nearest_the_rotor_is_kept(log) -> None:
    est = build_estimator(_ekf(4), "python", ts=1e-4)
    assert isinstance(est, MultiStart)
    # started half a turn from the rotor: one copy starts within 45° of it
    e = _errors(est, log, float(log.theta_e[0]) + math.pi)
    assert est.chosen is not None
    k = est.copies.index(est.chosen)
    start = float(log.theta_e[0]) + math.pi + 2 * math.pi * k / 4
    assert abs(math.remainder(start - float(log.theta_e[0]), 2 * math.pi)) < math.pi / 2
    assert float(np.sqrt(np.mean(e[400:] ** 2))) < 1.0  # after the choice (30 ms)


def test_one_start_is_the_classical_ekf(log) -> None:
    one = build_estimator(_ekf(1), "python", ts=1e-4)
    plain = build_estimator(apply_overrides(EstimatorConfig(), {"kind": "ekf"}), "python", ts=1e-4)
    assert not isinstance(one, MultiStart)
    np.testing.assert_array_equal(_errors(one, log, 0.3), _errors(plain, log, 0.3))


def test_starts_with_the_inverter_model_is_refused() -> None:
    cfg = _ekf(4, inverter_model={"mode": "fixed", "v_err": 2.0})
    with pytest.raises(InvalidParameterError, match="starts > 1"):
        build_estimator(cfg, "python", ts=1e-4)
