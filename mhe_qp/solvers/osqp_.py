"""OSQP (ADMM, first order) through its own Python interface (osqp ≥ 1.0).

OSQP's form is the :class:`~mhe_qp.qp.Qp` form itself (min ½ zᵀPz + qᵀz, l ≤ Az ≤ u,
y with P z + q + Aᵀ y = 0), so no mapping of data or multipliers is needed; OSQP reads
only the upper triangle of P. High accuracy as in qpbenchmark: eps_abs = 1e-9,
eps_rel = 0, with solution polishing (an active-set refinement on OSQP's guess).

Setting OSQP up (Python-side checks, AMD ordering, symbolic factorisation) costs
~300-450 µs here, several times an MHE window's solve. Every window of one formulation and
horizon has the same sparsity pattern, so one solver object is kept per (pattern, settings)
(LRU of ``_CACHE_SIZE``) and later windows go through ``update(q, l, u, Px, Ax)``, which
rescales and refactorises numerically only. No state of the previous window may change the
answer, so before each cached solve:

* ``warm_starting`` is off: OSQP cold-starts x, z, y at 0, as a fresh setup does;
* ρ is put back to its initial value (adaptive ρ leaves the last window's ρ in the solver;
  starting from it would make a window's iterations depend on its predecessor).

What remains is rounding: ``update`` unscales and rescales the stored data, so a cached
solve agrees with a fresh one to ~1e-10 (measured), not bit for bit. Warm starting from the
previous window's solution is deliberately not offered: ``mhe-qp compare`` repeats each
window, so a warm start would time a solve started at its own answer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from mhe_qp.qp import Qp, Solution, Status
from mhe_qp.solvers._base import ALL_KINDS, Backend, SolverSettings
from mhe_qp.solvers.lru import LruCache, pattern_key, updated_or_fresh

__all__ = ["backends", "clear_cache", "osqp_solve_problem"]

_S = osqp.SolverStatus
_STATUS = {
    _S.OSQP_SOLVED: Status.OPTIMAL,
    _S.OSQP_MAX_ITER_REACHED: Status.MAX_ITER,
    _S.OSQP_TIME_LIMIT_REACHED: Status.TIME_LIMIT,
    _S.OSQP_PRIMAL_INFEASIBLE: Status.INFEASIBLE,
    _S.OSQP_PRIMAL_INFEASIBLE_INACCURATE: Status.INFEASIBLE,
}


#: Most OSQP solver objects kept alive (one per sparsity pattern × settings).
_CACHE_SIZE = 16
#: Initial ADMM step ρ (OSQP's default), restored before every cached solve.
_RHO0 = 0.1


@dataclass
class _Cached:
    """One cached OSQP object and the map from the Qp's P data to OSQP's upper triangle."""

    solver: osqp.OSQP
    triu: np.ndarray  # indices into P.data of the upper-triangular entries, column by column
    P_triu: sp.csc_matrix


_cache: LruCache[tuple, _Cached] = LruCache(_CACHE_SIZE)


def _options(qp: Qp, settings: SolverSettings) -> dict:
    options = {
        "eps_abs": settings.eps_abs,
        "eps_rel": settings.eps_rel,
        "max_iter": settings.max_iter,
        # polishing refines the active set; with no constraints there is none (and OSQP
        # prints a notice even when not verbose)
        "polishing": qp.m > 0,
        "verbose": settings.verbose,
        # every solve starts from x = z = y = 0, whatever the solver solved before
        "warm_starting": False,
        "rho": _RHO0,
    }
    # no "time_limit": a wall-clock cap makes the answer depend on the machine's load;
    # max_iter is the cap
    return options


def _key(qp: Qp, settings: SolverSettings) -> tuple:
    return (*pattern_key(qp), settings)


def _triu(qp: Qp) -> tuple[np.ndarray, sp.csc_matrix]:
    """Indices of P's upper-triangular entries and the upper triangle as CSC (zeros kept)."""
    P = qp.P
    cols = np.repeat(np.arange(qp.n), np.diff(P.indptr))
    keep = P.indices <= cols
    idx = np.flatnonzero(keep)
    indptr = np.concatenate([[0], np.cumsum(np.bincount(cols[keep], minlength=qp.n))])
    M = sp.csc_matrix((P.data[idx], P.indices[idx], indptr), shape=P.shape)
    return idx, M


def _fresh(qp: Qp, settings: SolverSettings) -> _Cached:
    idx, P_triu = _triu(qp)
    solver = osqp.OSQP()
    # a copy: OSQP's update(Ax=...) rebinds the data of the matrix it was set up with, which
    # would silently change this Qp (and every later backend's view of it)
    A = qp.A.scipy.copy()
    solver.setup(P=P_triu, q=qp.q, A=A, l=qp.l, u=qp.u, **_options(qp, settings))
    return _Cached(solver, idx, P_triu)


def _update(entry: _Cached, qp: Qp) -> None:
    """Load ``qp``'s values into a cached solver and reset what a solve changes."""
    s = entry.solver
    # adaptive rho stores the last rho in the solver's settings; restoring it refactors
    # (read from the C side: the Python-side copy keeps the value given at setup)
    if s._solver.get_settings().rho != _RHO0:
        s.update_settings(rho=_RHO0)
    mats = {"Px": np.ascontiguousarray(qp.P.data[entry.triu])}
    if qp.m:
        s.update(q=qp.q, l=qp.l, u=qp.u)
        if qp.A.nnz:
            mats["Ax"] = np.ascontiguousarray(qp.A.data)
    else:
        s.update(q=qp.q)
    s.update(**mats)


def _solver_for(qp: Qp, settings: SolverSettings) -> tuple[osqp.OSQP, bool]:
    """A solver loaded with ``qp``: cached and updated, or set up afresh (then cached)."""
    finite = (
        np.all(np.isfinite(qp.P.data))
        and np.all(np.isfinite(qp.A.data))
        and np.all(np.isfinite(qp.q))
        and not np.any(np.isnan(qp.l))
        and not np.any(np.isnan(qp.u))
    )
    if not finite:  # a fresh setup rejects it with OSQP's own error; never cache it
        return _fresh(qp, settings).solver, False
    entry, cached = updated_or_fresh(
        _cache, _key(qp, settings), lambda e: _update(e, qp), lambda: _fresh(qp, settings)
    )
    return entry.solver, cached


def clear_cache() -> None:
    """Drop every cached OSQP object (the next solve of each pattern sets up afresh)."""
    _cache.clear()


def osqp_solve_problem(qp: Qp, settings: SolverSettings) -> Solution:
    """Solve ``qp`` with OSQP, reusing the solver object of its sparsity pattern.

    Parameters
    ----------
    qp : Qp
        Any convex QP.
    settings : SolverSettings
        ``eps_abs``, ``eps_rel``, ``max_iter`` and ``verbose`` are passed to OSQP (no
        wall-clock limit); the settings are part of the cache key.

    Returns
    -------
    Solution
        ``OPTIMAL`` only for OSQP's "solved" (not "solved inaccurate", which maps to
        ``FAILED``); the raw status string is in ``extras["status"]``, and
        ``extras["cached"]`` says whether a cached solver object was updated.
    """
    solver, cached = _solver_for(qp, settings)
    res = solver.solve(raise_error=False)
    info = res.info
    status = _STATUS.get(info.status_val, Status.FAILED)
    # copies: the cached solver reuses its solution buffers on the next window
    x = np.array(res.x, dtype=float) if res.x is not None else None
    y = np.array(res.y, dtype=float) if res.y is not None else None
    return Solution(
        qp,
        "osqp",
        status,
        x=x,
        y=y,
        iterations=int(info.iter),
        extras={
            "status": str(info.status),
            "polished": int(info.status_polish),
            "cached": cached,
        },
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
