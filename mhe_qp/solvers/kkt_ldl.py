"""LDLᵀ of the full KKT matrix, no perturbation needed.

Solves [[P, Aᵀ], [A, 0]] [z; y] = [−q; b] with LAPACK's symmetric-indefinite
Bunch–Kaufman factorisation, called directly (``dsysv``): ``scipy.linalg.solve`` adds
~60 µs of checks and workspace queries per call at this size. The KKT matrix is
nonsingular whenever A has full row rank and P is positive definite on the null space
of A, which holds for an observable MHE window even when P itself is singular (the
``fullspace`` formulation without ε).
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.linalg import lapack

from mhe_qp.qp import Qp, Solution, Status
from mhe_qp.solvers._base import CLOSED_FORM_KINDS, Backend, SolverSettings

__all__ = ["backends", "kkt_ldl_solve_problem"]


@functools.cache
def _lwork(size: int) -> int:
    """Optimal dsysv workspace size.

    Without it the wrapper's default ran 1000× slower at size 124 under multithreaded OpenBLAS.
    """
    work, info = lapack.dsysv_lwork(size, lower=1)
    return max(int(work), 1) if info == 0 else 64 * size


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
    K = np.zeros((n + m, n + m), order="F")
    P, A = qp.P, qp.A
    K[P.indices, np.repeat(np.arange(n), np.diff(P.indptr))] = P.data
    if m:
        # only the lower triangle is read: A below P
        K[n + A.indices, np.repeat(np.arange(n), np.diff(A.indptr))] = A.data
    rhs = np.concatenate([-qp.q, qp.l])
    _, _, sol, info = lapack.dsysv(K, rhs, lower=1, lwork=_lwork(n + m), overwrite_a=1)
    if info != 0 or not np.all(np.isfinite(sol)):
        reason = f"dsysv info={info}" + (" (exactly singular pivot)" if info > 0 else "")
        return Solution(qp, "kkt-ldl", Status.SINGULAR, extras={"reason": reason})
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
