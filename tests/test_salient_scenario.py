"""Salient motors in the scenario runner: the motor's L_d, L_q reach the plant and estimators."""

from __future__ import annotations

import pytest
from mhe_qp.scenarios.runner import parse_scenario, run_scenario

from mhe_qp.errors import InvalidParameterError, SalientMotorError

MOTOR = {"R": 0.5, "L_d": 2e-3, "L_q": 5e-3, "psi_f": 0.08, "pole_pairs": 3, "J": 5e-4,
         "rated_rpm": 3000.0}  # fmt: skip


def _scenario(**over) -> dict:
    data = {
        "name": "ipm",
        "motor": MOTOR,
        "drive": {
            "duration": 0.3,
            "speed_profile": [[0.0, 600.0]],
            "load_profile": [[0.0, 0.5], [0.2, 3.0]],
            "noise_std": 0.02,
        },
        "run": {"closing": "ekf"},
        "metrics": {"window": [0.15, 0.3]},
        "estimators": [{"name": "ekf", "kind": "ekf"}],
    }
    for k, v in over.items():
        data[k] = {**data[k], **v} if isinstance(v, dict) else v
    return data


def test_closed_on_the_active_flux_ekf_under_mtpa() -> None:
    """V/f start, the switch at 300 rpm, then closed on the active-flux EKF through a load step."""
    out = run_scenario(parse_scenario(_scenario()))
    run = out.metrics["runs"][0]
    assert run["lost_time_s"] is None and run["switch_time_s"] is not None
    m = out.metrics["estimators"]["ekf"]
    assert m["theta_err_deg"]["rms"] < 0.3 and m["theta_err_deg"]["max"] < 1.5  # 0.09°, 0.5°
    r = out.results[0]
    assert abs(r.rpm[-1] - 600.0) < 30.0 and r.torque[-1] == pytest.approx(3.0, rel=0.1)
    i_d = r.i_dq[-500:, 0].mean()
    assert i_d < -0.5  # MTPA: a negative d current under load (0 on a surface motor's PI)


def test_surface_only_parts_refuse_a_salient_motor() -> None:
    mhe = _scenario(estimators=[{"name": "mhe"}], run={"closing": "true"})
    with pytest.raises(SalientMotorError, match="surface motors"):
        run_scenario(parse_scenario(mhe))
    with pytest.raises(InvalidParameterError, match="current_controller"):
        run_scenario(parse_scenario(_scenario(drive={"current_controller": "mpc"})))
