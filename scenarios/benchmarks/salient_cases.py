"""The battery's salient set (``mhe-qp study estimators --salient``): interior PM motor cases.

Each case is a sensored bench drive (:func:`mhe_qp.scenarios.battery_cases.bench_drive`,
closed on the true angle, 0.02 A noise, 5 mA quantisation, the rotor at 1 rad) of an
interior PM motor (:func:`ipm`: R = 0.5 Ω, L_d = 2 mH, L_q = saliency·L_d, ψ_f = 0.08 Wb,
3 pole pairs, J = 5e-4 kg·m², 3000 rpm rated) under MTPA control
(:class:`mhe_qp.drive.salient_drive.SalientDrive`):

- L_q/L_d = 2, 1000 rpm, load 0.5 → 3 N·m (rated current level);
- L_q/L_d = 1.4, 500 → 1500 rpm under 1 N·m;
- L_q/L_d = 3, ±1000 rpm reversal at 5000 rpm/s under 0.5 N·m.

In this set every estimator runs with the true salient motor where it has a salient form
(the EKF: the active-flux EKF, :mod:`mhe_qp.estimators.ekf_salient`), and with the surface
motor of the mean inductance where it has none (the speed-state and φ-form MHEs, the gated
EKF, the flux observer): the model such an estimator is given today
(:func:`mhe_qp.estimators.salient_factory.motor_for`). :data:`ACTIVE_FLUX_EKF` adds the
active-flux EKF with its own Q (:data:`~mhe_qp.estimators.ekf_salient.SALIENT_Q_DIAG`).
"""

from __future__ import annotations

from mhe_qp.scenarios.battery_cases import Case, bench_drive

from mhe_qp.estimators.config import EstimatorConfig
from mhe_qp.model.motor import MotorParams

__all__ = ["ACTIVE_FLUX_EKF", "ipm", "salient_cases", "salient_estimators"]

#: Name of the active-flux EKF with its own Q in the salient set.
ACTIVE_FLUX_EKF = "active-flux EKF (its Q)"


def ipm(saliency: float) -> MotorParams:
    """The set's interior PM motor with L_q = ``saliency``·L_d."""
    ld = 2e-3
    return MotorParams(
        R=0.5, L=0.5 * (1.0 + saliency) * ld, L_d=ld, L_q=saliency * ld, psi_f=0.08,
        pole_pairs=3, J=5e-4, rated_rpm=3000.0,
    )  # fmt: skip


def salient_cases(quick: bool = False) -> list[Case]:
    """The salient set's cases; ``quick`` shortens the step logs (events move with it)."""
    d = 0.3 if quick else 0.5
    t1 = 0.5 * d
    load = ((0.0, 0.5), (t1, 0.5), (t1, 3.0))
    speed = ((0.0, 500.0), (t1, 500.0), (t1 + 0.02, 1500.0))
    rev = ((0.0, 1000.0), (0.1, 1000.0), (0.5, -1000.0))
    z = 0.3  # the reversal's zero crossing
    return [
        Case("IPM L_q/L_d = 2, 1000 rpm, 0.5→3 N·m", bench_drive(d, ((0.0, 1000.0),), load,
             motor=ipm(2.0)), (t1,)),
        Case("IPM L_q/L_d = 1.4, 500→1500 rpm", bench_drive(d, speed, ((0.0, 1.0),),
             motor=ipm(1.4)), (t1,)),
        Case("IPM L_q/L_d = 3, ±1000 rpm reversal", bench_drive(0.6, rev, ((0.0, 0.5),),
             motor=ipm(3.0)), (0.1, z)),
    ]  # fmt: skip


def salient_estimators() -> dict[str, EstimatorConfig]:
    """The estimators the salient set adds to the battery's (name → configuration)."""
    return {ACTIVE_FLUX_EKF: EstimatorConfig(kind="ekf")}
