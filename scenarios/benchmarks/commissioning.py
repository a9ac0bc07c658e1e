"""Inverter self-commissioning on simulated standstill tests: fitted against true V_err and R.

Runs the default plan (``mhe-qp identify inverter plan``: 12 directions, 6 levels up to
``--current``) on the standstill simulator (:mod:`mhe_qp.drive.standstill`) with the
switching-level inverter (MOSFET and IGBT, true dead time 1 … 2 µs, node capacitance, the
currents' ripple, rotor locked) and with the average model, fits it
(:func:`mhe_qp.studies.commissioning.fit_standstill`) and prints, per case, the fitted error
voltage (mean of the phases) against the DESIGN §8 value at currents well above the ripple,
t_d (V_dc + V_F) / T_s + the device's constant drop, and the fitted R against the true one.
Seeded; ``--quick`` runs two cases::

    python -m scenarios.benchmarks.commissioning [--quick]
"""

from __future__ import annotations

import argparse

import numpy as np

from mhe_qp.drive.inverter_params import SwitchingParams
from mhe_qp.drive.standstill import StandstillInverter, SwitchingStage, simulate_standstill
from mhe_qp.logio.phases import clarke, duties_to_alpha_beta
from mhe_qp.model.inverter import InverterParams
from mhe_qp.model.motor import MotorParams
from mhe_qp.studies.commissioning import fit_standstill, make_plan


def _mosfet(name: str, motor: MotorParams, device: tuple, vdc: float, dead: float, i_max: float):
    """A case on a MOSFET stage: ``device`` is (r_on Ω, v_f V, c_node F, clock Hz).

    Its true V_err is the dead time's average, dead·(V_dc + v_f)/T_s (V, T_s = 100 µs).
    """
    r_on, v_f, c_node, clock_hz = device
    params = SwitchingParams(device="mosfet", r_on=r_on, v_f=v_f, c_node=c_node, clock_hz=clock_hz)
    stage = SwitchingStage(params, vdc, dead)
    nominal = InverterParams(device="mosfet", r_on=r_on)
    return (name, motor, stage, nominal, dead * (vdc + v_f) / 1e-4, i_max)


#: (name, motor, true stage, nominal inverter file, true V_err, largest current A)
CASES = [
    _mosfet("mosfet 48 V, 1 µs", MotorParams(), (0.05, 0.8, 1e-9, 0.0), 48.0, 1e-6, 4.0),
    (
        "igbt 300 V, 2 µs",
        MotorParams(R=0.8, L=4e-3),
        SwitchingStage(
            SwitchingParams(
                device="igbt", v_ce0=1.0, r_ce=0.03, v_f=0.8, r_f=0.02, c_node=2e-9, clock_hz=1e8
            ),
            300.0,
            2e-6,
        ),
        InverterParams(device="igbt", v_ce0=1.0, r_ce=0.03, v_f=0.8, r_f=0.02),
        2e-6 * (300.0 + 0.8) / 1e-4 + 0.9,
        8.0,
    ),
    _mosfet(
        "mosfet 24 V, 0.5 µs",
        MotorParams(R=0.3, L=5e-4, psi_f=0.01),
        (0.01, 0.7, 0.5e-9, 1e8),
        24.0,
        0.5e-6,
        10.0,
    ),
    (
        "average model, i_c 0.05 A",
        MotorParams(),
        StandstillInverter(48.0, (0.5, 0.55, 0.6), (0.05, 0.08, 0.06), 0.05),
        InverterParams(device="mosfet", r_on=0.05),
        0.55,
        4.0,
    ),
]


def run_case(case, seed: int = 0) -> dict:
    """Simulate and fit one case; the relative errors of V_err (mean) and R."""
    name, motor, stage, nominal, v_true, i_max = case
    plan = make_plan(motor, i_max)
    log = simulate_standstill(plan, motor, stage, noise_std=0.005, seed=seed)
    u = np.column_stack(duties_to_alpha_beta(log["d_a"], log["d_b"], log["d_c"], log["v_dc"]))
    i = np.column_stack(clarke(log["i_a"], log["i_b"], log["i_c"]))
    fit = fit_standstill(log["t"], u, i, np.arange(log["t"].size) + 2, plan, nominal)
    v = float(np.mean(fit.v_err))
    return {
        "case": name,
        "v_err": v,
        "v_true": v_true,
        "v_rel": v / v_true - 1.0,
        "R": fit.R,
        "R_true": motor.R,
        "R_rel": fit.R / motor.R - 1.0,
        "i_smooth": float(np.mean(fit.i_smooth)),
    }


def main(argv: list[str] | None = None) -> None:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two cases")
    args = ap.parse_args(argv)
    cases = CASES[:1] + CASES[-1:] if args.quick else CASES
    print(
        f"{'case':<28} {'V_err fit':>9} {'true':>7} {'err %':>7} {'R fit':>8} {'R':>6} "
        f"{'err %':>7} {'i0 A':>7}"
    )
    worst_v = worst_r = 0.0
    for c in cases:
        r = run_case(c)
        worst_v, worst_r = max(worst_v, abs(r["v_rel"])), max(worst_r, abs(r["R_rel"]))
        print(
            f"{r['case']:<28} {r['v_err']:9.4f} {r['v_true']:7.4f} {100 * r['v_rel']:+7.2f} "
            f"{r['R']:8.4f} {r['R_true']:6.3f} {100 * r['R_rel']:+7.2f} {r['i_smooth']:7.3f}"
        )
    print(f"worst: V_err {100 * worst_v:.2f} %, R {100 * worst_r:.2f} % (targets 5 %, 3 %)")


if __name__ == "__main__":
    main()
