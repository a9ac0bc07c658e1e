"""Full-space MHE without the ε perturbation, with per-state arrival weights.

Decision X = [x_{k−N}; …; x_k] ∈ R^{4(N+1)}, constraints x_{i+1} − A_d x_i = B_d u_i, cost

    J = Σ_j w_j (x_{k−N,j} − x̃_j)² + Σ_i ‖y_i − C x_i‖²,   w = (η_i, η_i, η_φ, η_φ).

Q is singular (φ is not measured), but the KKT matrix is not when the window is
observable, so ``kkt-ldl`` solves it exactly. One scalar η over amperes and rad/s is badly
scaled (φ enters the current equations through ψ_f T_s / L ≈ 3.3e-3): η_φ ≈ 1e-4 with
η_i ≈ 1 is the honest form (DESIGN §3).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from mhe_qp.estimators.formulation import Built, Symbols, check_positive
from mhe_qp.estimators.qp_builder import qp_builder
from mhe_qp.estimators.registry import register_formulation

__all__ = ["ArrivalWeights", "arrival_cost", "build", "dynamics", "measurement_cost"]


@dataclass(frozen=True)
class ArrivalWeights:
    """Per-state arrival weights, relative to a unit weight on each current measurement.

    Parameters
    ----------
    eta_i : float
        Weight on the prior currents (1/A² relative to the measurement weight).
    eta_phi : float
        Weight on the prior φ1, φ2 (A²/(rad/s)² relative to the measurement weight).
    """

    eta_i: float = 1.0
    eta_phi: float = 1e-4

    def __post_init__(self) -> None:
        check_positive("eta_i", self.eta_i)
        check_positive("eta_phi", self.eta_phi)

    def to_vector(self) -> np.ndarray:
        """[η_i, η_φ]."""
        return np.array([self.eta_i, self.eta_phi], dtype=float)


def arrival_cost(s: Symbols, x0: ca.SX) -> ca.SX:
    """Σ_j w_j (x0_j − x̃_j)² with w = (η_i, η_i, η_φ, η_φ) from ``s.w[0:2]``."""
    d = x0 - s.x_prior
    return s.w[0] * ca.dot(d[0:2], d[0:2]) + s.w[1] * ca.dot(d[2:4], d[2:4])


def measurement_cost(s: Symbols, X: ca.SX, J: ca.SX) -> ca.SX:
    """``J`` + Σ_i ‖y_i − C x_i‖² over the window's N + 1 samples (X: 4 × (N + 1))."""
    for i in range(s.horizon + 1):
        e = s.Y[:, i] - X[0:2, i]
        J += ca.dot(e, e)
    return J


def dynamics(s: Symbols, X: ca.SX, Xi: ca.SX | None = None) -> tuple[ca.SX, ca.SX]:
    """(g, rhs) of the window's dynamics rows x_{i+1} − A_d x_i (− ξ_i) = B_d u_i."""
    N = s.horizon
    if Xi is None:
        g = ca.vertcat(*(X[:, i + 1] - s.A_d @ X[:, i] for i in range(N)))
    else:
        g = ca.vertcat(*(X[:, i + 1] - s.A_d @ X[:, i] - Xi[:, i] for i in range(N)))
    rhs = ca.vertcat(*(s.B_d @ s.U[:, i] for i in range(N)))
    return g, rhs


def _build(s: Symbols) -> Built:
    N = s.horizon
    X = ca.SX.sym("X", 4, N + 1)
    J = measurement_cost(s, X, arrival_cost(s, X[:, 0]))
    g, rhs = dynamics(s, X)
    return Built(ca.vec(X), J, g, rhs, rhs, X[:, 0], X[:, N])


build = register_formulation("fullspace", default_solver="kkt-ldl")(
    qp_builder(
        "fullspace",
        _build,
        ArrivalWeights,
        title="full-space formulation",
        weights_doc="""eta_i, eta_phi : float
    Arrival weights on the currents and on φ (see :class:`ArrivalWeights`).""",
        returns="Equality-constrained QP with 4(N+1) variables and 4N constraints.",
    )
)
