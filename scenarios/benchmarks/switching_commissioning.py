"""Each switching-battery case's inverter, commissioned at standstill as a user would.

:func:`commission` runs the standstill plan (``mhe-qp identify inverter plan``: here 6
directions, the default 6 levels up to the case's largest current) on the case's own power
stage — the switching-level inverter with its dead time, node capacitance, drops and
minimum pulse, the rotor locked — with the case's current sensors (offsets, gains and noise,
no quantisation; :func:`mhe_qp.drive.standstill.simulate_standstill`), fits the V–I curve
(:func:`~mhe_qp.studies.commissioning.fit_standstill`), the per-period model
(:func:`~mhe_qp.studies.commissioning_period.fit_period_inverter`) and the three sensors'
zero and relative gains (:func:`~mhe_qp.studies.commissioning_period.sensor_zero_and_gains`),
and returns the inverter file that ``mhe-qp identify inverter fit --motor`` would write: the
firmware's nominal values (nominal dead time, compensated, its sign threshold, one period of
computational delay) with the commissioned curve, the sensors' zero and gains and the
``period_*`` keys. Nothing of the case's true inverter reaches the estimator but through
this test.
"""

from __future__ import annotations

import numpy as np

from mhe_qp.drive.standstill import SwitchingStage, simulate_standstill
from mhe_qp.logio.phases import clarke, duties_to_alpha_beta
from mhe_qp.model.inverter import InverterParams
from mhe_qp.studies.commissioning import fit_standstill, make_plan
from mhe_qp.studies.commissioning_period import commissioned_keys

__all__ = ["commission"]

#: Directions of the battery's plan, and its measuring time per step (s; quick form).
ANGLES, MEASURE_S, QUICK_MEASURE_S = 6, 0.01, 0.005


def commission(case, quick: bool = False) -> InverterParams:
    """The commissioned inverter file of one switching-battery case (module docstring).

    Parameters
    ----------
    case : SwitchingCase
        From :func:`scenarios.benchmarks.switching_battery.switching_case`.
    quick : bool
        Shorter measuring windows (CI).
    """
    inv, motor = case.inverter, case.motor
    sw, fw = inv["switching"], inv["firmware"]
    ts, v_dc = inv["ts"], inv["v_dc"]
    plan = make_plan(
        motor,
        inv["i_max"],
        angles=ANGLES,
        measure_s=QUICK_MEASURE_S if quick else MEASURE_S,
        off_s=0.02,
    )
    log = simulate_standstill(
        plan,
        motor,
        SwitchingStage(sw, v_dc, inv["dead_time"]),
        ts=ts,
        noise_std=inv["noise_std"],
        offsets=tuple(fw.adc_offset_a),
        gains=tuple(fw.adc_gain),
        seed=case.meta["seed"],
    )
    t = log["t"]
    u = np.column_stack(duties_to_alpha_beta(log["d_a"], log["d_b"], log["d_c"], log["v_dc"]))
    i_ab = np.column_stack(clarke(log["i_a"], log["i_b"], log["i_c"]))
    nominal = InverterParams(
        dead_time=fw.dead_time_nominal,
        compensated=fw.dead_time_nominal > 0.0,
        v_dc=v_dc,
        device=sw.device,
        comp_threshold=fw.comp_threshold_a,
        comp_lag=1,
        voltage="commanded",
    )
    curve = fit_standstill(t, u, i_ab, np.arange(t.size) + 2, plan, nominal)
    d = np.column_stack([log["d_a"], log["d_b"], log["d_c"]])
    i = np.column_stack([log["i_a"], log["i_b"], log["i_c"]])
    keys, _, _ = commissioned_keys(
        t, d, i, log["v_dc"], plan, ts=ts, motor=motor, curve=curve, r_device=0.0,
        r_motor=motor.R, three_sensors=True,
    )  # fmt: skip
    return curve.inverter(nominal).replace(**keys)
