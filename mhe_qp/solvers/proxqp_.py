"""ProxQP (proximal augmented Lagrangian) from proxsuite, dense and sparse back ends.

proxsuite takes equalities and two-sided inequalities separately::

    min ½ xᵀHx + gᵀx   s.t.   A x = b,   l ≤ C x ≤ u

with multipliers y (equalities) and z (inequalities) in the same sign convention as OSQP
(H x + g + Aᵀy + Cᵀz = 0, z > 0 on an active upper bound), so OSQP's y ∈ R^m is y on the
equality rows and z on the inequality rows. proxsuite has no time limit. High accuracy as
in qpbenchmark: eps_abs = eps_duality_gap_abs = 1e-9, eps_rel = eps_duality_gap_rel = 0.

The problem data of a window are split with index maps computed once per (sparsity pattern,
equality rows) — the scipy row slicing and densifying they replace cost ~100 µs per window,
most of the time of a ProxQP call here — and one proxsuite object is kept per (pattern,
equality rows, settings) (LRU of ``_CACHE_SIZE``); later windows go through
``update(H, g, A, b, C, l, u, update_preconditioner=True)``. With the default initial guess
(equality-constrained, not the previous result) and no proximal parameters passed, proxsuite
resets its iterates and μ, ρ on every update, and the Ruiz preconditioner is recomputed from
the new data, so a cached solve equals a fresh one bit for bit (measured on every
formulation) — no state of the previous window reaches the answer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import proxsuite
import scipy.sparse as sp
from proxsuite import proxqp

from mhe_qp.qp import Qp, Solution, Status
from mhe_qp.solvers._base import ALL_KINDS, Backend, SolverSettings
from mhe_qp.solvers.lru import LruCache, pattern_key, updated_or_fresh

__all__ = [
    "backends",
    "clear_cache",
    "proxqp_dense_solve_problem",
    "proxqp_sparse_solve_problem",
]

_O = proxqp.QPSolverOutput
_STATUS = {
    _O.PROXQP_SOLVED: Status.OPTIMAL,
    _O.PROXQP_MAX_ITER_REACHED: Status.MAX_ITER,
    _O.PROXQP_PRIMAL_INFEASIBLE: Status.INFEASIBLE,
}
#: proxsuite's stand-in for an infinite bound
_BIG = 1e20


#: Most proxsuite objects kept alive (one per back end × pattern × equality rows × settings).
_CACHE_SIZE = 16


@dataclass
class _Layout:
    """Where a Qp's P and A values go in proxsuite's (H, A_eq, C), for one pattern."""

    n: int
    eq: np.ndarray  # equality rows of the Qp's A
    ineq: np.ndarray  # inequality rows
    P_rows: np.ndarray  # row / column of each P value (dense scatter)
    P_cols: np.ndarray
    A_eq_idx: np.ndarray  # positions in A.data of the entries of A_eq, column by column
    A_eq_rows: np.ndarray  # their rows in A_eq
    A_eq_cols: np.ndarray
    A_eq_indptr: np.ndarray
    C_idx: np.ndarray  # the same for C (the inequality rows)
    C_rows: np.ndarray
    C_cols: np.ndarray
    C_indptr: np.ndarray


def _layout(qp: Qp) -> _Layout:
    n, A = qp.n, qp.A
    eq, ineq = qp.eq_rows, qp.ineq_rows
    a_cols = np.repeat(np.arange(n), np.diff(A.indptr))
    pos = np.empty(qp.m, dtype=np.intp)
    pos[eq] = np.arange(eq.size)
    pos[ineq] = np.arange(ineq.size)
    is_eq = np.zeros(qp.m, dtype=bool)
    is_eq[eq] = True
    row_is_eq = is_eq[A.indices]
    parts = []
    for sel in (row_is_eq, ~row_is_eq):
        idx = np.flatnonzero(sel)
        cols = a_cols[idx]
        indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=n))])
        parts.append((idx, pos[A.indices[idx]], cols, indptr))
    P = qp.P
    return _Layout(
        n,
        eq,
        ineq,
        P.indices.astype(np.intp),
        np.repeat(np.arange(n), np.diff(P.indptr)),
        *parts[0],
        *parts[1],
    )


def _split(qp: Qp, lay: _Layout, dense: bool):
    """(H, g, A_eq, b, C, l, u) in proxsuite's form, infinite bounds clipped to ±1e20."""
    n, eq, ineq = lay.n, lay.eq, lay.ineq
    Ad = qp.A.data
    l_in = np.maximum(qp.l[ineq], -_BIG)
    u_in = np.minimum(qp.u[ineq], _BIG)
    if dense:
        H = np.zeros((n, n))
        H[lay.P_rows, lay.P_cols] = qp.P.data
        A_eq = np.zeros((eq.size, n))
        A_eq[lay.A_eq_rows, lay.A_eq_cols] = Ad[lay.A_eq_idx]
        C = np.zeros((ineq.size, n))
        C[lay.C_rows, lay.C_cols] = Ad[lay.C_idx]
    else:
        P = qp.P
        H = sp.csc_matrix((P.data.copy(), P.indices, P.indptr), shape=P.shape)
        A_eq = sp.csc_matrix((Ad[lay.A_eq_idx], lay.A_eq_rows, lay.A_eq_indptr), shape=(eq.size, n))
        C = sp.csc_matrix((Ad[lay.C_idx], lay.C_rows, lay.C_indptr), shape=(ineq.size, n))
    return H, qp.q, A_eq, qp.l[eq], C, l_in, u_in


def _configure(solver, settings: SolverSettings) -> None:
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
    # never start from the previous window's result (that would leak state between windows)
    s.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS


_cache: LruCache[tuple, tuple[_Layout, object]] = LruCache(_CACHE_SIZE)


def clear_cache() -> None:
    """Drop every cached proxsuite object (the next solve of each pattern starts afresh)."""
    _cache.clear()


def _solve(qp: Qp, settings: SolverSettings, module, name: str) -> Solution:
    dense = module is proxqp.dense
    key = (name, *pattern_key(qp), qp.eq_rows.tobytes(), settings)

    def update(hit: tuple[_Layout, object]) -> None:
        lay, solver = hit
        solver.update(*_split(qp, lay, dense), update_preconditioner=True)

    def fresh() -> tuple[_Layout, object]:
        lay = _layout(qp)
        solver = module.QP(qp.n, qp.eq_rows.size, qp.ineq_rows.size)
        _configure(solver, settings)
        solver.init(*_split(qp, lay, dense))
        return lay, solver

    (_, solver), cached = updated_or_fresh(_cache, key, update, fresh)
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
        extras={"status": str(r.info.status), "cached": cached},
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
