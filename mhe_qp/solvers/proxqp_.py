"""ProxQP (proximal augmented Lagrangian) from proxsuite, dense and sparse back ends.

proxsuite takes equalities and two-sided inequalities separately::

    min ½ xᵀHx + gᵀx   s.t.   A x = b,   l ≤ C x ≤ u

with multipliers y (equalities) and z (inequalities) in the same sign convention as OSQP
(H x + g + Aᵀy + Cᵀz = 0, z > 0 on an active upper bound), so OSQP's y ∈ R^m is y on the
equality rows and z on the inequality rows. proxsuite has no time limit. High accuracy as
in qpbenchmark: eps_abs = eps_duality_gap_abs = 1e-9, eps_rel = eps_duality_gap_rel = 0.
"""

from __future__ import annotations

import numpy as np
import proxsuite
from proxsuite import proxqp

from mhe_qp.qp import Qp, Solution, Status
from mhe_qp.solvers._base import ALL_KINDS, Backend, SolverSettings

__all__ = ["backends", "proxqp_dense_solve_problem", "proxqp_sparse_solve_problem"]

_O = proxqp.QPSolverOutput
_STATUS = {
    _O.PROXQP_SOLVED: Status.OPTIMAL,
    _O.PROXQP_MAX_ITER_REACHED: Status.MAX_ITER,
    _O.PROXQP_PRIMAL_INFEASIBLE: Status.INFEASIBLE,
}
#: proxsuite's stand-in for an infinite bound
_BIG = 1e20


def _split(qp: Qp, dense: bool):
    eq, ineq = qp.eq_rows, qp.ineq_rows
    A = qp.A.scipy
    A_eq, C = A[eq], A[ineq]
    l_in = np.maximum(qp.l[ineq], -_BIG)
    u_in = np.minimum(qp.u[ineq], _BIG)
    if dense:
        return qp.P.dense, A_eq.toarray(), qp.l[eq], C.toarray(), l_in, u_in
    return qp.P.scipy, A_eq.tocsc(), qp.l[eq], C.tocsc(), l_in, u_in


def _solve(qp: Qp, settings: SolverSettings, module, name: str) -> Solution:
    H, A_eq, b, C, l_in, u_in = _split(qp, dense=module is proxqp.dense)
    solver = module.QP(qp.n, qp.eq_rows.size, qp.ineq_rows.size)
    s = solver.settings
    s.eps_abs = settings.eps_abs
    s.eps_rel = settings.eps_rel
    s.eps_duality_gap_abs = settings.eps_abs
    s.eps_duality_gap_rel = settings.eps_rel
    # qpbenchmark's high accuracy bounds the duality gap too; proxsuite ignores the gap
    # tolerances unless asked, and then stops with complementarity violated by ~1e-7
    s.check_duality_gap = True
    s.max_iter = settings.max_iter
    s.verbose = settings.verbose
    solver.init(H, qp.q, A_eq, b, C, l_in, u_in)
    solver.solve()
    r = solver.results
    status = _STATUS.get(r.info.status, Status.FAILED)
    y = np.zeros(qp.m)
    y[qp.eq_rows] = r.y
    y[qp.ineq_rows] = r.z
    return Solution(
        qp,
        name,
        status,
        x=np.array(r.x, dtype=float),
        y=y,
        iterations=int(r.info.iter),
        extras={"status": str(r.info.status)},
    )


def proxqp_dense_solve_problem(qp: Qp, settings: SolverSettings) -> Solution:
    """Solve ``qp`` with proxsuite's dense ProxQP.

    Parameters
    ----------
    qp : Qp
        Any convex QP.
    settings : SolverSettings
        ``eps_abs``, ``eps_rel``, ``max_iter``, ``verbose`` (no time limit in proxsuite).

    Returns
    -------
    Solution
        ``OPTIMAL`` only for ``PROXQP_SOLVED``.
    """
    return _solve(qp, settings, proxqp.dense, "proxqp")


def proxqp_sparse_solve_problem(qp: Qp, settings: SolverSettings) -> Solution:
    """Solve ``qp`` with proxsuite's sparse ProxQP (same settings as the dense one)."""
    return _solve(qp, settings, proxqp.sparse, "proxqp-sparse")


def backends() -> list[Backend]:
    """The ``proxqp`` (dense) and ``proxqp-sparse`` backends."""
    v = proxsuite.__version__
    return [
        Backend(
            "proxqp",
            proxqp_dense_solve_problem,
            ALL_KINDS,
            "first-order",
            f"proxsuite {v} ProxQP, dense backend",
        ),
        Backend(
            "proxqp-sparse",
            proxqp_sparse_solve_problem,
            ALL_KINDS,
            "first-order",
            f"proxsuite {v} ProxQP, sparse backend",
        ),
    ]
