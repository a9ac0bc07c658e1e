"""The speed-state MHE's table, ``[nonlinear]`` (:mod:`mhe_qp.estimators.speed_mhe`)."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from mhe_qp.estimators.config_base import Diag4, NonNegative, PosDiag4, Positive, Section, meta

__all__ = ["NonlinearConfig"]


class NonlinearConfig(Section):
    """The speed-state MHE (``mhe.formulation = "nonlinear"``, :mod:`mhe_qp.estimators.speed_mhe`).

    State [i_α, i_β, θ, ω] (electrical), optionally ψ_f; random-walk speed; one Gauss–Newton
    QP per sample (RTI) with the filtering arrival prior (an EKF N samples behind the
    window). ``mhe.horizon`` is its N, ``mhe.solver`` its QP backend (``"auto"``:
    ``kkt-ldl``); the ``[pll]`` and ``[arrival]`` tables do not apply to it.

    Attributes
    ----------
    q_diag : 4 floats
        Process noise per step, diag over [i_α, i_β, θ, ω] (A², A², rad², (rad/s)²), ≥ 0:
        picked on the estimator battery (``scenarios/battery.py``) with the load-torque and
        ψ_f states; with the mechanical model q_ω is a model error, not the acceleration.
    r_var : float
        Current measurement variance (A²).
    p0_diag : 4 floats
        Covariance after a reset, same order and units, > 0.
    flux_state : bool
        ψ_f as a fifth, random-walk state (absorbs a wrong ψ_f and most of a wrong R, L).
    q_psi : float
        Process noise of the ψ_f state per step (Wb²). 3e-12 has the smallest worst ratio
        to the tuned EKF over the battery's cases (1e-11 had the current-sensor gain error at
        1.050×, as ψ_f follows the error's 2ω ripple; 1e-12 adapts slowest to a wrong ψ_f):
        ``python -m scenarios.benchmarks.battery_grid nonlinear.q_psi 1e-12 2e-12 3e-12 5e-12
        1e-11 3e-11``.
    p0_psi : float
        Initial variance of the ψ_f state (Wb²).
    load_state : bool
        The load torque T_L as the last, random-walk state, and the mechanical model
        ω⁺ = ω + T_s p (1.5 p ψ_f i_q − T_L)/J for the speed (``motor.J``).
    q_load : float
        Process noise of the load-torque state per step ((N·m)²).
    p0_load : float
        Initial variance of the load-torque state ((N·m)²).
    iterations : int
        Gauss–Newton iterations per sample: 1 is the real-time iteration.
    gate : float
        Innovation gate as the EKF's (Mahalanobis distance of the innovation against the
        prediction), 0 = off.
    gate_max_skips : int
        Consecutive gated samples after which the next one is used anyway (≥ 1).
    psi_hold_s : float
        After a reset, ψ_f is held at the model's value for this long (s; rounded to samples),
        then learned: the start-up from a wrong θ0 passes through the θ + π, −ω branch, and
        a ψ_f learned there is wrong for a long time (on the battery's 8 seeds, without the
        hold: 24× the EKF on the second motor, 2.9× through the ±300 rpm reversal; 0.1 s
        holds into the metrics and costs the wrong-model case, 0.05 s is the default). 0 =
        off; without the ψ_f state it does not apply.
    mirror_start_s : float
        After a reset, a second estimator started at the mirror (θ0 + π, −ω0) runs beside
        the one started at (θ0, ω0) for this long (s; rounded to samples); then the one whose
        gate distances d² (each clipped at the gate's) sum smaller is kept, the other dropped.
        From θ0 = 0 at standstill either start can settle into the mirror branch
        (θ + π, −ω, −T_L), which explains the same currents and torque until the rotor has
        turned; which one does depends on the noise, and the mirror's innovations grow once
        it turns. Each step costs twice as much until the pick. 0 = off; scored by the gate,
        it does not apply without it (``gate = 0``); at one sample (the gate scores from the
        second) the first start is always kept.
    mirror_margin : float
        The pick is made earlier, as soon as one start's sum leads the other's by this much
        (Wald's sequential test: the sums are −2 log-likelihoods, so a lead of 2 ln(1/α)
        leaves about α chance that the other start fits better; 23 ≈ 2 ln 10⁵). One clipped
        outlier adds at most gate² = 16 to a sum, less than the margin. On the
        battery the pick comes 3–6 ms after a reset at 500–1000 rpm, 32–34 ms at 70 rpm and
        40–42 ms through the ±60 rpm reversal instead of at 50 ms, with the same θ rms. 0 = only
        at the end of ``mirror_start_s``.
    startup_s : float
        After a reset, the estimator (both starts, with ``mirror_start_s``) runs this long
        (s; rounded to samples) on the EKF's speed dynamics: the speed a random walk of
        variance ``startup_q_omega``, no torque coupling (the load-torque state kept but
        unused), then on the model above. From a wrong θ0 the mechanical model computes the
        torque with the wrong angle, and a start is drawn into the mirror branch more often;
        on the battery's slow reversal through zero speed the default's worst seed converged
        40.5 ms after the reset (at the pick) without it, the EKF's worst 16.7 ms; with it,
        16.7 ms. 0 = off.
    startup_q_omega : float
        The start-up's speed process noise per step ((rad/s)²), the tuned EKF's.
    qp_max_iter : int
        Iteration cap of an iterative QP backend (``mhe.solver`` = ``osqp``, ``proxqp``, …)
        on each window's QP; a window it stops short of is a failed solve (status −2, the
        prediction kept). The direct default (``kkt-ldl``) has no iterations; 20000 is
        :class:`~mhe_qp.solvers.SolverSettings`' cap. Python backend only (the generated C
        solves each window directly).
    """

    q_diag: Diag4 = (3e-4, 3e-4, 1e-8, 0.05)
    r_var: Positive = 0.01
    p0_diag: PosDiag4 = (0.1, 0.1, 10.0, 200.0)
    flux_state: bool = True
    q_psi: NonNegative = 3e-12
    p0_psi: Positive = 1e-6
    load_state: bool = True
    q_load: NonNegative = 1e-3
    p0_load: Positive = 0.25
    iterations: int = Field(1, ge=1, le=100)
    gate: NonNegative = 4.0
    gate_max_skips: int = Field(5, ge=1, le=1_000_000)
    psi_hold_s: Annotated[float, Field(ge=0.0, le=10.0, allow_inf_nan=False)] = 0.05
    mirror_start_s: Annotated[float, Field(ge=0.0, le=10.0, allow_inf_nan=False)] = 0.05
    mirror_margin: Annotated[float, Field(ge=0.0, le=1e9, allow_inf_nan=False)] = 23.0
    startup_s: Annotated[float, Field(ge=0.0, le=10.0, allow_inf_nan=False)] = 0.02
    startup_q_omega: Annotated[float, Field(gt=0.0, le=1e9, allow_inf_nan=False)] = 5.0
    qp_max_iter: int = Field(
        20_000,
        ge=1,
        le=10_000_000,
        **meta(
            "Iteration cap of an iterative QP backend per window (a window it stops short of "
            "is a failed solve, status -2); python backend only.",
            python_only=True,
        ),
    )
