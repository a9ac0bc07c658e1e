"""LDLᵀ of the full KKT matrix, no perturbation needed.

Solves [[P, Aᵀ], [A, 0]] [z; y] = [−q; b] with LAPACK's symmetric-indefinite
Bunch–Kaufman factorisation (``?sysv`` through ``scipy.linalg.solve(assume_a="sym")``).
The KKT matrix is nonsingular whenever A has full row rank and P is positive definite on
the null space of A, which holds for an observable MHE window even when P itself is
singular (the ``fullspace`` formulation without ε).
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.linalg as sla

from mhe_qp.qp import Qp, Solution, Status
from mhe_qp.solvers._base import CLOSED_FORM_KINDS, Backend, SolverSettings

__all__ = ["backends", "kkt_ldl_solve_problem"]


def kkt_ldl_solve_problem(qp: Qp, settings: SolverSettings) -> Solution:
    """Solve an equality-constrained QP through an LDLᵀ of its KKT matrix.

    Parameters
    ----------
    qp : Qp
        Unconstrained or equality-constrained QP.
    settings : SolverSettings
        Unused.

    Returns
    -------
    Solution
        ``SINGULAR`` when the KKT matrix is (numerically) singular.
    """
    n, m = qp.n, qp.m
    K = np.zeros((n + m, n + m))
    K[:n, :n] = qp.P.dense
    if m:
        A = qp.A.dense
        K[n:, :n] = A
        K[:n, n:] = A.T
    rhs = np.concatenate([-qp.q, qp.l])
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", sla.LinAlgWarning)
            sol = sla.solve(K, rhs, assume_a="sym", check_finite=False)
    except (np.linalg.LinAlgError, sla.LinAlgWarning) as exc:
        return Solution(qp, "kkt-ldl", Status.SINGULAR, extras={"reason": str(exc)})
    return Solution(qp, "kkt-ldl", Status.OPTIMAL, x=sol[:n], y=sol[n:])


def backends() -> list[Backend]:
    """The ``kkt-ldl`` backend."""
    return [
        Backend(
            "kkt-ldl",
            kkt_ldl_solve_problem,
            CLOSED_FORM_KINDS,
            "closed-form",
            "Bunch-Kaufman LDL of the full KKT matrix, no epsilon (LAPACK sysv)",
        )
    ]
