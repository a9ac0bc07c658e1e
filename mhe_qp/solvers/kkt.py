"""The paper's closed form (Zhuo & Du eqs. 11–15): range-space solution of the KKT system.

With Q = P invertible (the paper perturbs Q2 by ε for that)::

    λ* = (A Q⁻¹ Aᵀ)⁻¹ (A Q⁻¹ c + b),   X* = Q⁻¹ (Aᵀ λ* − c)

(the paper's start X̃ = A⁺ b cancels out of eqs. 14–15, so it is not formed). The paper's
KKT matrix is [[Q, −Aᵀ], [A, 0]], so its λ is minus OSQP's y. A diagonal Q is inverted
entry by entry; otherwise Q is Cholesky-factored. A singular Q gives ``Status.SINGULAR``:
the ``fullspace`` formulation (no ε) needs ``kkt-ldl`` instead.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from scipy.linalg import lapack

from mhe_qp.qp import Qp, Solution, Status
from mhe_qp.solvers._base import CLOSED_FORM_KINDS, Backend, SolverSettings

__all__ = ["backends", "kkt_solve_problem"]


def _is_diagonal(qp: Qp) -> bool:
    P = qp.P
    if P.nnz != P.shape[0]:
        return False
    return bool(np.array_equal(P.indices, np.arange(P.shape[0])))


def kkt_solve_problem(qp: Qp, settings: SolverSettings) -> Solution:
    """Solve an equality-constrained QP by the paper's range-space formula.

    Parameters
    ----------
    qp : Qp
        Unconstrained or equality-constrained QP with positive definite P.
    settings : SolverSettings
        Unused (the closed form is exact up to rounding).

    Returns
    -------
    Solution
        ``SINGULAR`` when P (or A P⁻¹ Aᵀ) is not positive definite.
    """
    c = qp.q
    if _is_diagonal(qp):
        d = qp.P.data
        if np.any(d <= 0.0):
            return Solution(qp, "kkt", Status.SINGULAR, extras={"reason": "Q has a zero pivot"})
        qinv_apply = lambda v: (v.T / d).T  # noqa: E731
    else:
        try:
            fac = sla.cho_factor(qp.P.dense, check_finite=False)
        except np.linalg.LinAlgError:
            return Solution(
                qp, "kkt", Status.SINGULAR, extras={"reason": "Q not positive definite"}
            )
        qinv_apply = lambda v: sla.cho_solve(fac, v, check_finite=False)  # noqa: E731
    if qp.m == 0:
        x = -qinv_apply(c)
        return Solution(qp, "kkt", Status.OPTIMAL, x=x, y=np.zeros(0))
    A = qp.A.dense
    b = qp.l
    QiAt = qinv_apply(A.T)
    Qic = qinv_apply(c)
    # Schur complement A Q⁻¹ Aᵀ is symmetric positive definite: Cholesky (LAPACK dposv)
    _, lam, info = lapack.dposv(A @ QiAt, A @ Qic + b, lower=1)
    if info != 0:
        return Solution(qp, "kkt", Status.SINGULAR, extras={"reason": "A Q⁻¹ Aᵀ not PD"})
    x = QiAt @ lam - Qic
    if not np.all(np.isfinite(x)):
        return Solution(qp, "kkt", Status.SINGULAR, extras={"reason": "non-finite solution"})
    return Solution(qp, "kkt", Status.OPTIMAL, x=x, y=-lam)


def backends() -> list[Backend]:
    """The ``kkt`` backend."""
    return [
        Backend(
            "kkt",
            kkt_solve_problem,
            CLOSED_FORM_KINDS,
            "closed-form",
            "paper eqs. 11-15, range space, needs Q invertible (numpy)",
        )
    ]
