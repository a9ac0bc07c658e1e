"""CasADi's own QP plugins (``ca.conic``), one backend ``casadi:<plugin>`` each.

CasADi's conic form is min ½ xᵀHx + gᵀx s.t. lba ≤ A x ≤ uba, the :class:`~mhe_qp.qp.Qp`
form; its ``lam_a`` satisfies H x + g + Aᵀ lam_a = 0 (lam_a > 0 on an active upper bound),
which is OSQP's convention, so y = lam_a unchanged (checked by the tests).

A ``ca.conic`` object is created once per (plugin, sparsity of H and A, settings) and cached:
every formulation has a fixed sparsity per horizon, so a sweep builds one per horizon.
Each candidate plugin is probed at import on a tiny inequality QP with a known solution and
kept only if it solves it; on the casadi 3.8 wheel qrqp, osqp, proxqp, daqp, qpoases, highs
and piqp do. Left out on purpose:

- ``hpipm`` and ``fatrop`` are OCP solvers that need the stage structure
  ([x0 u0 x1 u1 …], gap rows) declared or detected; hpipm fails on generic sparsity
  (init error), and fatrop prints timing tables its options do not silence.
- ``superscs`` reports success on the probe with x off by 0.1 (conic splitting at low accuracy).

High accuracy as close to qpbenchmark's as each interface allows: eps_abs = 1e-9,
eps_rel = 0 where the plugin exposes them (CasADi's proxqp interface rejects the
duality-gap settings, so it stops with complementarity met to ~1e-7 only; its osqp
interface has no time limit). No plugin gets a wall-clock limit (qpOASES' CPUtime
included): iteration caps only, so a solve's outcome does not depend on the machine's load).
"""

from __future__ import annotations

import contextlib

import casadi as ca
import numpy as np

from mhe_qp.qp import Qp, Solution, Status
from mhe_qp.solvers._base import ALL_KINDS, Backend, SolverSettings, bind_solver
from mhe_qp.solvers._quiet import quiet_stdout
from mhe_qp.solvers.lru import LruCache, pattern_key

__all__ = ["CANDIDATE_PLUGINS", "backends", "casadi_solve_problem", "plugin_options"]

#: Plugins tried at import, with their algorithm family.
CANDIDATE_PLUGINS: dict[str, str] = {
    "qrqp": "active-set",
    "qpoases": "active-set",
    "daqp": "active-set",
    "highs": "active-set",
    "osqp": "first-order",
    "proxqp": "first-order",
    "piqp": "interior-point",
}

#: Plugins whose ``iter_count`` statistic is meaningful (the others report -1).
_ITER_PLUGINS = frozenset({"qrqp", "qpoases"})

#: Most conic objects kept alive (one per plugin × sparsity pattern × settings).
_CACHE_SIZE = 256
_cache: LruCache[tuple, ca.Function] = LruCache(_CACHE_SIZE)


def plugin_options(plugin: str, settings: SolverSettings, m: int = 1) -> dict:
    """``ca.conic`` options for ``plugin`` at ``settings``' accuracy, printing silenced.

    Parameters
    ----------
    plugin : str
        CasADi conic plugin name.
    settings : SolverSettings
        eps_abs, eps_rel, max_iter (the only cap: no wall-clock limit), verbose.
    m : int
        Number of constraint rows (OSQP polishes only when there are some).

    Returns
    -------
    dict
        Options for ``ca.conic(name, plugin, sparsity, options)``.
    """
    ea, er, it, v = settings.eps_abs, settings.eps_rel, settings.max_iter, settings.verbose
    opts: dict = {"error_on_fail": False, "print_time": v}
    if plugin == "qrqp":
        opts.update(
            constr_viol_tol=ea,
            dual_inf_tol=ea,
            max_iter=it,
            print_iter=v,
            print_header=v,
            print_info=v,
        )
    elif plugin == "osqp":
        opts["osqp"] = {
            "eps_abs": ea,
            "eps_rel": er,
            "max_iter": it,
            # no constraints, no active set: OSQP would print "polishing not needed"
            "polishing": m > 0,
            "verbose": v,
        }
    elif plugin == "proxqp":
        opts["proxqp"] = {"eps_abs": ea, "eps_rel": er, "max_iter": it, "verbose": v}
    elif plugin == "daqp":
        opts["daqp"] = {"primal_tol": ea, "dual_tol": ea, "iter_limit": it}
    elif plugin == "qpoases":
        # nWSR (working-set recalculations) is the cap; no "CPUtime": a wall-clock cap
        # makes the answer depend on the machine's load
        opts.update(printLevel="high" if v else "none", nWSR=it)
    elif plugin == "highs":
        h = {
            "primal_feasibility_tolerance": ea,
            "dual_feasibility_tolerance": ea,
            # default Hessian regularisation 1e-7 biases x by up to 1e-3 here (measured)
            "qp_regularization_value": 0.0,
            "output_flag": v,
        }
        # no "time_limit": HiGHS counts it over the life of the (cached) solver object, so
        # after ~10 ms of earlier solves every call stopped at once with "Time limit
        # reached" (measured: half the compare windows failed)
        opts["highs"] = h
    elif plugin == "piqp":
        opts["piqp"] = {
            "eps_abs": ea,
            "eps_rel": er,
            "eps_duality_gap_abs": ea,
            "eps_duality_gap_rel": er,
            "max_iter": it,
            "verbose": v,
        }
    return opts


def _sparsity(M) -> ca.Sparsity:
    return ca.Sparsity(
        M.shape[0],
        M.shape[1],
        M.indptr.astype(np.int64).tolist(),
        M.indices.astype(np.int64).tolist(),
    )


def _conic(plugin: str, qp: Qp, settings: SolverSettings) -> ca.Function:
    P, A = qp.P, qp.A
    key = (plugin, *pattern_key(qp), settings)
    f = _cache.get(key)
    if f is None:
        # qpOASES prints its licence banner on every construction, whatever printLevel says
        with quiet_stdout(not settings.verbose):
            f = ca.conic(
                f"mhe_{plugin}",
                plugin,
                {"h": _sparsity(P), "a": _sparsity(A)},
                plugin_options(plugin, settings, qp.m),
            )
        _cache.put(key, f)
    return f


def _status(stats: dict) -> Status:
    if stats.get("success"):
        return Status.OPTIMAL
    unified = str(stats.get("unified_return_status", ""))
    raw = str(stats.get("return_status", "")).lower()
    if "INFEASIBLE" in unified or "infeasible" in raw:
        return Status.INFEASIBLE
    if "time" in raw:
        return Status.TIME_LIMIT
    if "LIMITED" in unified or "iter" in raw:
        return Status.MAX_ITER
    return Status.FAILED


def casadi_solve_problem(qp: Qp, settings: SolverSettings, plugin: str) -> Solution:
    """Solve ``qp`` with CasADi's conic plugin ``plugin``.

    Parameters
    ----------
    qp : Qp
        Any convex QP.
    settings : SolverSettings
        Mapped by :func:`plugin_options`.
    plugin : str
        CasADi conic plugin name.

    Returns
    -------
    Solution
        ``OPTIMAL`` only when the plugin's ``stats()["success"]`` is true and x is finite;
        a plugin that throws gives ``FAILED`` with the message in ``extras["error"]``.
    """
    name = f"casadi:{plugin}"
    try:
        f = _conic(plugin, qp, settings)
        res = f(
            h=ca.DM(f.sparsity_in("h"), qp.P.data),
            g=qp.q,
            a=ca.DM(f.sparsity_in("a"), qp.A.data),
            lba=qp.l,
            uba=qp.u,
        )
        stats = f.stats()
    except RuntimeError as exc:
        return Solution(qp, name, Status.FAILED, extras={"error": str(exc).splitlines()[-1]})
    x = np.array(res["x"], dtype=float).ravel()
    y = np.array(res["lam_a"], dtype=float).ravel()
    status = _status(stats)
    if status is Status.OPTIMAL and not np.all(np.isfinite(x)):
        status = Status.FAILED
    it = stats.get("iter_count") if plugin in _ITER_PLUGINS else None
    return Solution(
        qp,
        name,
        status,
        x=x,
        y=y,
        iterations=int(it) if it is not None and it >= 0 else None,
        extras={"status": str(stats.get("return_status", stats.get("unified_return_status")))},
    )


def _probe(plugin: str) -> bool:
    """Check that ``plugin`` solves min x₁² + x₂² + x₁ + x₂ s.t. x₁ + x₂ = 1, x₁ ≤ 0.2."""
    qp = Qp.from_matrices(
        np.diag([2.0, 2.0]),
        [1.0, 1.0],
        np.array([[1.0, 1.0], [1.0, 0.0]]),
        [1.0, -np.inf],
        [1.0, 0.2],
    )
    with contextlib.suppress(Exception):
        sol = casadi_solve_problem(qp, SolverSettings(), plugin)
        return sol.found and bool(np.max(np.abs(sol.x - [0.2, 0.8])) < 1e-5)
    return False


def backends() -> list[Backend]:
    """One ``casadi:<plugin>`` backend per candidate plugin that passes the probe."""
    return [
        Backend(
            f"casadi:{p}",
            bind_solver(casadi_solve_problem, p, f"casadi_{p}_solve_problem"),
            ALL_KINDS,
            family,
            f"CasADi {ca.__version__} conic plugin {p!r}",
        )
        for p, family in CANDIDATE_PLUGINS.items()
        if _probe(p)
    ]
