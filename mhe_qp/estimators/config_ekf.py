"""The EKF baseline's table, ``[ekf]``."""

from __future__ import annotations

from pydantic import Field

from mhe_qp.estimators.config_base import Diag4, NonNegative, PosDiag4, Positive, Section

__all__ = ["EkfConfig"]


class EkfConfig(Section):
    """The EKF baseline (Bolognani et al. 2003), state [i_α, i_β, ω, θ].

    Attributes
    ----------
    q_diag : 4 floats
        Process noise covariance per step (A², A², (rad/s)², rad²): a grid search on the
        project's logs (``mhe_qp/estimators/ekf.py``); DESIGN §4's starting tuning is
        (0.3, 0.4, 5, 0.1).
    r_var : float
        Current measurement variance (A²).
    p0_diag : 4 floats
        Initial covariance, units as ``q_diag``.
    gate : float
        Innovation gate: the Mahalanobis distance of the innovation above which the
        measurement update is skipped (d² is χ²(2): 4.0 rejects 0.03 % of good samples);
        0 = no gate.
    gate_max_skips : int
        Consecutive gated samples after which the next one is used anyway (≥ 1), so that a
        filter started from a wrong angle still converges.
    starts : int
        Copies started at θ0 + 2πj/starts (1 … 8; the multi-start of
        ``mhe_qp/estimators/multistart.py``): after ``start_choice_s`` the copy whose
        innovations fit its model best (the sum of d² against the model's own covariance,
        ``trust.model_d2``) runs on alone. 1: the classical EKF from θ0.
    start_choice_s : float
        Time after a reset at which the copy is chosen (s); the first tenth is not scored.
    """

    q_diag: Diag4 = (0.3, 0.3, 500.0, 1e-4)
    r_var: Positive = 0.01
    p0_diag: PosDiag4 = (0.1, 0.1, 200.0, 10.0)
    gate: NonNegative = 0.0
    gate_max_skips: int = Field(5, ge=1, le=1_000_000)
    starts: int = Field(1, ge=1, le=8)
    start_choice_s: Positive = 0.1
