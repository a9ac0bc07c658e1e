"""Closed-loop sensorless PMSM drive simulation (paper Fig. 2).

``plant``: motor with mechanics, inverter, ADC. ``control``: speed PI, current PI, FCS-MPC,
V/f start-up. ``sim``: the sample-by-sample loop with several estimators at once.
``metrics``: error statistics, loss of control, lowest stable speed.
"""

from mhe_qp.drive.control import CurrentPi, FcsMpc, SpeedPi, VfStartup
from mhe_qp.drive.plant import Adc, Inverter, Pmsm
from mhe_qp.drive.sim import (
    TRUE_ANGLE,
    DriveConfig,
    DriveResult,
    EstimatorTrace,
    model_with_mismatch,
    simulate_drive,
)

__all__ = [
    "TRUE_ANGLE",
    "Adc",
    "CurrentPi",
    "DriveConfig",
    "DriveResult",
    "EstimatorTrace",
    "FcsMpc",
    "Inverter",
    "Pmsm",
    "SpeedPi",
    "VfStartup",
    "model_with_mismatch",
    "simulate_drive",
]
