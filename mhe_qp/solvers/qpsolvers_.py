"""Every solver qpsolvers finds on this machine, as ``qpsolvers:<name>``.

The QP goes in as ``qpsolvers.Problem(P, q, G, h, A, b)`` (the :attr:`~mhe_qp.qp.Qp.G`,
:attr:`~mhe_qp.qp.Qp.h`, :attr:`~mhe_qp.qp.Qp.A_eq`, :attr:`~mhe_qp.qp.Qp.b_eq` views),
dense for the solvers qpsolvers lists as dense-only, sparse otherwise; qpsolvers' Solution
gives x, y (equalities) and z (inequalities), mapped back to OSQP's y with
:meth:`~mhe_qp.qp.Qp.multipliers_from_split`.

Each solver gets qpbenchmark's "high accuracy" settings (its ``SolverSettings.set_eps_abs``,
``set_eps_rel``, ``qpbenchmark/solver_settings.py``; its ``set_time_limit`` is left out:
a wall-clock cap makes a solve's outcome depend on the machine's load): the same
eps_abs = 1e-9, eps_rel = 0 under each solver's own option names. quadprog (Goldfarb–Idnani,
exact up to rounding) has no tolerance to set. One addition to qpbenchmark's list: HiGHS's
Hessian regularisation is switched off (see :func:`high_accuracy_kwargs`). "qpsolvers:osqp"
is OSQP with qpbenchmark's settings (no polishing) next to the native ``osqp`` backend
(with polishing), on purpose.
"""

from __future__ import annotations

import contextlib
import warnings

import numpy as np
import qpsolvers

from mhe_qp.qp import Qp, QpKind, Solution, Status
from mhe_qp.solvers._base import ALL_KINDS, Backend, SolverSettings, bind_solver
from mhe_qp.solvers._quiet import quiet_stdout

__all__ = ["SOLVER_FAMILIES", "backends", "high_accuracy_kwargs", "qpsolvers_solve_problem"]

#: Algorithm family of each qpsolvers backend (for the tolerance table and listings).
SOLVER_FAMILIES: dict[str, str] = {
    "clarabel": "interior-point",
    "cvxopt": "interior-point",
    "daqp": "active-set",
    "ecos": "interior-point",
    "highs": "active-set",
    "hpipm": "interior-point",
    "osqp": "first-order",
    "piqp": "interior-point",
    "proxqp": "first-order",
    "qpalm": "first-order",
    "qpoases": "active-set",
    "qpswift": "interior-point",
    "quadprog": "active-set",
    "scs": "first-order",
}


def high_accuracy_kwargs(solver: str, settings: SolverSettings) -> dict:
    """Solver keyword arguments for ``settings`` under each solver's own names.

    Parameters
    ----------
    solver : str
        qpsolvers name (``"daqp"``, ``"osqp"``, …).
    settings : SolverSettings
        eps_abs, eps_rel, max_iter (the only cap: no solver gets a wall-clock limit).

    Returns
    -------
    dict
        Keyword arguments for ``qpsolvers.solve_problem``; empty for a solver with no
        tolerance settings (quadprog) or one not in the table.
    """
    ea, er, it = settings.eps_abs, settings.eps_rel, settings.max_iter
    table: dict[str, dict] = {
        "clarabel": {"tol_feas": ea, "tol_gap_abs": ea, "tol_gap_rel": er, "max_iter": it},
        "daqp": {"primal_tol": ea, "dual_tol": ea, "iter_limit": it},
        # HiGHS regularises the QP Hessian by 1e-7 by default, which alone moves x by up to
        # 1e-3 (relative) on the ill-conditioned MHE windows (measured): off at high accuracy
        "highs": {
            "primal_feasibility_tolerance": ea,
            "dual_feasibility_tolerance": ea,
            "qp_regularization_value": 0.0,
        },
        "osqp": {"eps_abs": ea, "eps_rel": er, "max_iter": it},
        "piqp": {
            "eps_abs": ea,
            "eps_rel": er,
            "eps_duality_gap_abs": ea,
            "eps_duality_gap_rel": er,
            "max_iter": it,
        },
        "proxqp": {
            "eps_abs": ea,
            "eps_rel": er,
            "eps_duality_gap_abs": ea,
            "eps_duality_gap_rel": er,
            # as in the native proxqp backend: the gap tolerances act only when checked
            "check_duality_gap": True,
            "max_iter": it,
        },
    }
    return dict(table.get(solver, {}))


def _raw_status(solver: str, sol) -> str:
    ex = sol.extras or {}
    if "status" in ex:
        return str(ex["status"])
    info = ex.get("info")
    if info is not None and hasattr(info, "status"):
        return str(info.status)
    return "found" if sol.found else "not found"


def _iterations(sol) -> int | None:
    ex = sol.extras or {}
    if "iterations" in ex:  # quadprog: [iterations, ...]
        it = np.atleast_1d(ex["iterations"])
        return int(it[0])
    info = ex.get("info")
    for attr in ("iter", "iterations"):
        if info is not None and hasattr(info, attr):
            return int(getattr(info, attr))
    return None


def _status(found: bool, raw: str) -> Status:
    if found:
        return Status.OPTIMAL
    r = raw.lower().replace("_", " ")
    if "time" in r and "limit" in r:
        return Status.TIME_LIMIT
    if "max iter" in r or "maxiter" in r or "iteration limit" in r:
        return Status.MAX_ITER
    if "primal infeasible" in r or "primalinfeasible" in r:
        return Status.INFEASIBLE
    return Status.FAILED


def qpsolvers_solve_problem(qp: Qp, settings: SolverSettings, solver: str) -> Solution:
    """Solve ``qp`` with qpsolvers' backend ``solver`` at high accuracy.

    Parameters
    ----------
    qp : Qp
        Any convex QP.
    settings : SolverSettings
        Tolerances and limits, mapped by :func:`high_accuracy_kwargs`.
    solver : str
        qpsolvers name.

    Returns
    -------
    Solution
        ``OPTIMAL`` only when qpsolvers reports the solution found; a solver that rejects
        the problem (quadprog on a singular P) gives ``FAILED`` with the reason in
        ``extras["error"]``.
    """
    name = f"qpsolvers:{solver}"
    dense = solver in qpsolvers.dense_solvers and solver not in qpsolvers.sparse_solvers
    P = qp.P.dense if dense else qp.P.scipy
    has_eq, has_in = qp.eq_rows.size > 0, qp.h.size > 0
    A = (qp.A_eq.toarray() if dense else qp.A_eq) if has_eq else None
    G = (qp.G.toarray() if dense else qp.G) if has_in else None
    problem = qpsolvers.Problem(
        P, qp.q, G, qp.h if has_in else None, A, qp.b_eq if has_eq else None
    )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # qpsolvers warns on every non-found solve
            sol = qpsolvers.solve_problem(
                problem,
                solver=solver,
                verbose=settings.verbose,
                **high_accuracy_kwargs(solver, settings),
            )
    except (ValueError, qpsolvers.QPError) as exc:  # e.g. quadprog: P not positive definite
        return Solution(qp, name, Status.FAILED, extras={"error": f"{type(exc).__name__}: {exc}"})
    raw = _raw_status(solver, sol)
    x = None if sol.x is None else np.array(sol.x, dtype=float).ravel()
    y = None
    if x is not None and sol.found:
        y_eq = np.asarray(sol.y, dtype=float) if has_eq and sol.y is not None else None
        z_in = np.asarray(sol.z, dtype=float) if has_in and sol.z is not None else None
        if (not has_eq or y_eq is not None) and (not has_in or z_in is not None):
            y = qp.multipliers_from_split(y_eq, z_in)
    return Solution(
        qp,
        name,
        _status(bool(sol.found), raw),
        x=x,
        y=y,
        iterations=_iterations(sol),
        extras={"status": raw},
    )


def _silence_highs_banner() -> None:
    """HiGHS prints its banner when the first ``Highs`` object of a process is made."""
    if "highs" in qpsolvers.available_solvers:
        with quiet_stdout(), contextlib.suppress(ImportError):
            import highspy

            highspy.Highs()


#: Solvers to which qpsolvers never hands an unconstrained QP (it solves those with SciPy's
#: LSQR instead, which rejects the ill-conditioned condensed P): such a solve would time and
#: judge LSQR under the solver's name, so these backends do not accept unconstrained QPs.
_UNCONSTRAINED_VIA_LSQR = frozenset({"clarabel", "scs"})


def backends() -> list[Backend]:
    """One ``qpsolvers:<name>`` backend per solver in ``qpsolvers.available_solvers``."""
    _silence_highs_banner()
    return [
        Backend(
            f"qpsolvers:{s}",
            bind_solver(qpsolvers_solve_problem, s, f"qpsolvers_{s}_solve_problem"),
            ALL_KINDS - {QpKind.UNCONSTRAINED} if s in _UNCONSTRAINED_VIA_LSQR else ALL_KINDS,
            SOLVER_FAMILIES.get(s, "other"),
            f"{s} through qpsolvers {qpsolvers.__version__}, qpbenchmark high-accuracy settings",
        )
        for s in qpsolvers.available_solvers
    ]
