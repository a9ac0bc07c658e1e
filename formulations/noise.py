"""MHE with the process noise kept as decision variables (paper eq. 7), weighted by covariances.

Decision z = [X; Ξ], X = [x_{k−N}; …; x_k] ∈ R^{4(N+1)}, Ξ = [ξ_{k−N}; …; ξ_{k−1}] ∈ R^{4N};
constraints x_{i+1} − A_d x_i − ξ_i = B_d u_i; cost (a maximum-a-posteriori estimate)

    J = (x_{k−N} − x̃)ᵀ P₀⁻¹ (x_{k−N} − x̃)
        + Σ_i (y_i − C x_i)ᵀ R⁻¹ (y_i − C x_i) + Σ_i ξ_iᵀ Q_ξ⁻¹ ξ_i

with diagonal covariances R = r I₂, Q_ξ = diag(q_i, q_i, q_φ, q_φ), P₀ = diag(p_i, p_i, p_φ, p_φ).
The QP carries r·J (same minimiser): a unit weight on each current residual, as in
``fullspace``, instead of 1/r = 10⁴ everywhere, which first-order solvers' absolute
tolerances would otherwise feel. As Q_ξ → 0 this tends to ``fullspace`` with
η_i = r/p_i, η_φ = r/p_φ.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import casadi as ca
import numpy as np
from mhe_qp.formulations.fullspace import dynamics, measurement_cost

from mhe_qp.estimators.formulation import Built, Symbols, check_positive
from mhe_qp.estimators.qp_builder import qp_builder
from mhe_qp.estimators.registry import register_formulation

__all__ = ["NoiseWeights", "build", "noise_problem"]


@dataclass(frozen=True)
class NoiseWeights:
    """Covariances of the noise formulation (all variances, diagonal).

    Parameters
    ----------
    r : float
        Current measurement noise variance (A²).
    q_i : float
        Process noise variance on the current equations, per step (A²).
    q_phi : float
        Process noise variance on φ1, φ2, per step ((rad/s)²).
    p_i : float
        Arrival covariance of the prior currents (A²).
    p_phi : float
        Arrival covariance of the prior φ ((rad/s)²).
    """

    r: float = 1e-4
    q_i: float = 1e-4
    q_phi: float = 1e-2
    p_i: float = 1e-4
    p_phi: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            check_positive(f.name, getattr(self, f.name))

    def to_vector(self) -> np.ndarray:
        """The fields in order: [r, q_i, q_φ, p_i, p_φ] (then a subclass's own)."""
        return np.array([getattr(self, f.name) for f in fields(self)], dtype=float)


def noise_problem(s: Symbols) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
    """(z, J, g, rhs, X) of the noise formulation; ``s.w[0:5]`` = [r, q_i, q_φ, p_i, p_φ]."""
    N = s.horizon
    X = ca.SX.sym("X", 4, N + 1)
    Xi = ca.SX.sym("xi", 4, N)
    r, q_i, q_phi, p_i, p_phi = (s.w[j] for j in range(5))
    d0 = X[:, 0] - s.x_prior
    # r·J: unit weight on the current residuals (see the module docstring)
    J = (r / p_i) * ca.dot(d0[0:2], d0[0:2]) + (r / p_phi) * ca.dot(d0[2:4], d0[2:4])
    J = measurement_cost(s, X, J)
    for i in range(N):
        J += (r / q_i) * ca.dot(Xi[0:2, i], Xi[0:2, i])
        J += (r / q_phi) * ca.dot(Xi[2:4, i], Xi[2:4, i])
    g, rhs = dynamics(s, X, Xi)
    return ca.vertcat(ca.vec(X), ca.vec(Xi)), J, g, rhs, X


def _build(s: Symbols) -> Built:
    z, J, g, rhs, X = noise_problem(s)
    return Built(z, J, g, rhs, rhs, X[:, 0], X[:, s.horizon])


build = register_formulation("noise", default_solver="kkt-ldl")(
    qp_builder(
        "noise",
        _build,
        NoiseWeights,
        title="noise formulation",
        weights_doc="""r, q_i, q_phi, p_i, p_phi : float
    Covariances, see :class:`NoiseWeights`.""",
        returns="Equality-constrained QP with 8N + 4 variables and 4N constraints.",
    )
)
