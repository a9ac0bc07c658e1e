"""OSQP (ADMM, first order) through its own Python interface (osqp ≥ 1.0).

OSQP's form is the :class:`~mhe_qp.qp.Qp` form itself (min ½ zᵀPz + qᵀz, l ≤ Az ≤ u,
y with P z + q + Aᵀ y = 0), so no mapping of data or multipliers is needed; OSQP reads
only the upper triangle of P. High accuracy as in qpbenchmark: eps_abs = 1e-9,
eps_rel = 0, with solution polishing (an active-set refinement on OSQP's guess).
"""

from __future__ import annotations

import numpy as np
import osqp
import scipy.sparse as sp

from mhe_qp.qp import Qp, Solution, Status
from mhe_qp.solvers._base import ALL_KINDS, Backend, SolverSettings

__all__ = ["backends", "osqp_solve_problem"]

_S = osqp.SolverStatus
_STATUS = {
    _S.OSQP_SOLVED: Status.OPTIMAL,
    _S.OSQP_MAX_ITER_REACHED: Status.MAX_ITER,
    _S.OSQP_TIME_LIMIT_REACHED: Status.TIME_LIMIT,
    _S.OSQP_PRIMAL_INFEASIBLE: Status.INFEASIBLE,
    _S.OSQP_PRIMAL_INFEASIBLE_INACCURATE: Status.INFEASIBLE,
}


def osqp_solve_problem(qp: Qp, settings: SolverSettings) -> Solution:
    """Solve ``qp`` with OSQP.

    Parameters
    ----------
    qp : Qp
        Any convex QP.
    settings : SolverSettings
        ``eps_abs``, ``eps_rel``, ``max_iter``, ``time_limit_s`` (s; 0 disables) and
        ``verbose`` are passed to OSQP.

    Returns
    -------
    Solution
        ``OPTIMAL`` only for OSQP's "solved" (not "solved inaccurate", which maps to
        ``FAILED``); the raw status string is in ``extras["status"]``.
    """
    options = {
        "eps_abs": settings.eps_abs,
        "eps_rel": settings.eps_rel,
        "max_iter": settings.max_iter,
        # polishing refines the active set; with no constraints there is none (and OSQP
        # prints a notice even when not verbose)
        "polishing": qp.m > 0,
        "verbose": settings.verbose,
    }
    if settings.time_limit_s > 0:
        options["time_limit"] = settings.time_limit_s
    solver = osqp.OSQP()
    solver.setup(
        P=sp.triu(qp.P.scipy, format="csc"), q=qp.q, A=qp.A.scipy, l=qp.l, u=qp.u, **options
    )
    res = solver.solve(raise_error=False)
    info = res.info
    status = _STATUS.get(info.status_val, Status.FAILED)
    x = np.array(res.x, dtype=float) if res.x is not None else None
    y = np.array(res.y, dtype=float) if res.y is not None else None
    return Solution(
        qp,
        "osqp",
        status,
        x=x,
        y=y,
        iterations=int(info.iter),
        extras={"status": str(info.status), "polished": int(info.status_polish)},
    )


def backends() -> list[Backend]:
    """The ``osqp`` backend."""
    return [
        Backend(
            "osqp",
            osqp_solve_problem,
            ALL_KINDS,
            "first-order",
            f"OSQP {osqp.__version__} ADMM with polishing (osqp Python interface)",
        )
    ]
