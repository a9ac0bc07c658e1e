"""The paper's formulation (Zhuo & Du eq. 10), with its typos corrected.

Decision X = [x_{k−N}; …; x_k] ∈ R^{4(N+1)}; constraints A_D X = B_D (rows
x_{i+1} − A_d x_i = B_d u_i); cost ½ XᵀQX + cᵀX with Q = blkdiag(Q1, Q2, …, Q2),
Q1 = diag(2(η+1), 2(η+1), 2η, 2η), Q2 = diag(2, 2, 2ε, 2ε), i.e.

    J = η‖x_{k−N} − x̃‖² + Σ_i ‖y_i − C x_i‖² + ε Σ_{i>k−N} ‖φ_i‖²

(the paper prints Q2 = diag(2, 2, 2, 2); its own cost gives 2CᵀC = diag(2, 2, 0, 0),
which it then perturbs to be invertible: ε is that perturbation, and it biases the answer).
Default discretisation: ``euler``, the paper's eq. 4 (with A_d[4,4] = +1).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from mhe_qp.formulations.fullspace import dynamics

from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.formulation import Built, Symbols, check_positive
from mhe_qp.estimators.qp_builder import qp_builder
from mhe_qp.estimators.registry import register_formulation

__all__ = ["PaperWeights", "build"]


@dataclass(frozen=True)
class PaperWeights:
    """Weights of the paper's cost.

    Parameters
    ----------
    eta : float
        Arrival weight η > 0 on every state (1/A² and 1/(rad/s)² alike: the paper's scalar).
    eps : float
        Perturbation ε ≥ 0 added to the φ entries of Q2 (ε = 0 makes Q singular).
    """

    eta: float = 1e-4
    eps: float = 1e-8

    def __post_init__(self) -> None:
        check_positive("eta", self.eta)
        if not (np.isfinite(self.eps) and self.eps >= 0.0):
            raise InvalidParameterError(f"eps must be >= 0 and finite, got {self.eps!r}")

    def to_vector(self) -> np.ndarray:
        """[η, ε]."""
        return np.array([self.eta, self.eps], dtype=float)


def _build(s: Symbols) -> Built:
    N = s.horizon
    X = ca.SX.sym("X", 4, N + 1)
    eta, eps = s.w[0], s.w[1]
    d0 = X[:, 0] - s.x_prior
    J = eta * ca.dot(d0, d0)
    for i in range(N + 1):
        e = s.Y[:, i] - X[0:2, i]
        J += ca.dot(e, e)
        if i > 0:
            J += eps * ca.dot(X[2:4, i], X[2:4, i])
    g, rhs = dynamics(s, X)
    return Built(ca.vec(X), J, g, rhs, rhs, X[:, 0], X[:, N])


build = register_formulation("paper", default_solver="kkt-ldl")(
    qp_builder(
        "paper",
        _build,
        PaperWeights,
        title="paper's formulation",
        weights_doc="""eta : float
    Arrival weight η > 0.
eps : float
    Perturbation ε ≥ 0 of Q2.""",
        returns="Equality-constrained QP with 4(N+1) variables and 4N constraints.",
        discretisation="euler",
        discretisation_note=" (default: the paper's ``euler``)",
    )
)
