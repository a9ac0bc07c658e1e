"""A simulated commissioning run: the standstill plan on the switching-level inverter.

``mhe-qp log simulate --switching --plan plan.csv`` writes what a drive's firmware would log
while running a commissioning plan (``mhe-qp identify inverter plan``) with the rotor locked:
``t`` on the plan's clock, the three phase currents as its sensors read them (the
``[firmware]`` table's offsets and gains, Gaussian noise) and the duties it loaded with the
DC link (``d_a, d_b, d_c, v_dc``), on the power stage of the ``[switching]`` table
(:func:`mhe_qp.drive.standstill.simulate_standstill`). It is the log ``mhe-qp identify
inverter fit`` reads, so that the whole commissioning can be tried without a drive.
"""

from __future__ import annotations

from pathlib import Path

from mhe_qp.drive.inverter_params import FirmwareParams, SwitchingParams
from mhe_qp.drive.standstill import SwitchingStage, simulate_standstill
from mhe_qp.logio.firmware_sample import firmware_log_csv
from mhe_qp.model.motor import MotorParams
from mhe_qp.studies.commissioning import read_plan

__all__ = ["COLUMNS", "commissioning_log_csv"]

#: The columns written, in order.
COLUMNS = ("t", "i_a", "i_b", "i_c", "d_a", "d_b", "d_c", "v_dc")


def commissioning_log_csv(
    plan_path: str | Path,
    motor: MotorParams,
    switching: SwitchingParams,
    firmware: FirmwareParams,
    *,
    v_dc: float,
    ts: float,
    dead_time: float,
    noise_std: float,
    seed: int = 0,
) -> tuple[bytes, int]:
    """The commissioning log as CSV bytes, and its number of rows.

    Parameters
    ----------
    plan_path : str or Path
        The plan file (:func:`mhe_qp.studies.commissioning.read_plan` checks it).
    motor : MotorParams
        The motor, rotor locked (R, L).
    switching, firmware : SwitchingParams, FirmwareParams
        The power stage, and the sensors' offsets (``adc_offset_a``) and gains (``adc_gain``).
    v_dc : float
        DC link (V).
    ts : float
        PWM period = sample time (s).
    dead_time : float
        True dead time (s).
    noise_std : float
        Sensor noise per phase, standard deviation (A).
    seed : int
        Seed of the noise.
    """
    plan = read_plan(plan_path)
    log = simulate_standstill(
        plan,
        motor,
        SwitchingStage(switching, v_dc, dead_time),
        ts=ts,
        noise_std=noise_std,
        offsets=tuple(firmware.adc_offset_a),
        gains=tuple(firmware.adc_gain),
        seed=seed,
    )
    return firmware_log_csv({c: log[c] for c in COLUMNS}), int(log["t"].size)
