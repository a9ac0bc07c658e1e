"""Cholesky solve of an unconstrained QP: the ``condensed`` formulation's 4×4 system.

With the dynamics eliminated the MHE is min ½ zᵀ P z + qᵀ z over z = x_{k−N} ∈ R⁴, so
z = −P⁻¹ q with P = L Lᵀ. Written out by hand for the 4×4 case that every condensed window
has (a handful of flops, no LAPACK call overhead); larger P falls back to LAPACK's ``potrf``.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla

from mhe_qp.qp import Qp, QpKind, Solution, Status
from mhe_qp.solvers._base import Backend, SolverSettings

__all__ = ["backends", "chol_solve", "condensed_chol_solve_problem"]


def chol_solve(P: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """Solve P z = rhs for a small symmetric positive definite P by Cholesky.

    Parameters
    ----------
    P : ndarray, shape (n, n)
        Symmetric positive definite matrix.
    rhs : ndarray, shape (n,)
        Right-hand side.

    Returns
    -------
    ndarray or None
        The solution, or None when P is not positive definite.
    """
    n = P.shape[0]
    Lm = [[0.0] * n for _ in range(n)]
    Pl = P.tolist()
    for j in range(n):
        s = Pl[j][j] - sum(Lm[j][k] * Lm[j][k] for k in range(j))
        if not s > 0.0:
            return None
        d = math.sqrt(s)
        Lm[j][j] = d
        for i in range(j + 1, n):
            Lm[i][j] = (Pl[i][j] - sum(Lm[i][k] * Lm[j][k] for k in range(j))) / d
    b = rhs.tolist()
    w = [0.0] * n
    for i in range(n):
        w[i] = (b[i] - sum(Lm[i][k] * w[k] for k in range(i))) / Lm[i][i]
    z = [0.0] * n
    for i in reversed(range(n)):
        z[i] = (w[i] - sum(Lm[k][i] * z[k] for k in range(i + 1, n))) / Lm[i][i]
    return np.array(z)


def condensed_chol_solve_problem(qp: Qp, settings: SolverSettings) -> Solution:
    """Solve an unconstrained QP by Cholesky of P.

    Parameters
    ----------
    qp : Qp
        Unconstrained QP (m = 0) with positive definite P.
    settings : SolverSettings
        Unused.

    Returns
    -------
    Solution
        ``SINGULAR`` when P is not positive definite.
    """
    P = qp.P.dense
    if qp.n <= 6:
        z = chol_solve(P, -qp.q)
    else:
        try:
            z = sla.cho_solve(sla.cho_factor(P, check_finite=False), -qp.q, check_finite=False)
        except np.linalg.LinAlgError:
            z = None
    if z is None or not np.all(np.isfinite(z)):
        return Solution(qp, "condensed-chol", Status.SINGULAR, extras={"reason": "P not PD"})
    return Solution(qp, "condensed-chol", Status.OPTIMAL, x=z, y=np.zeros(0))


def backends() -> list[Backend]:
    """The ``condensed-chol`` backend."""
    return [
        Backend(
            "condensed-chol",
            condensed_chol_solve_problem,
            frozenset({QpKind.UNCONSTRAINED}),
            "closed-form",
            "Cholesky of the condensed 4x4 system (unconstrained QPs only)",
        )
    ]
