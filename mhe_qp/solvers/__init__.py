"""Registry of QP solver backends, one module each (like qpsolvers' ``solvers/``).

Each backend module exposes ``backends() -> list[Backend]``; a module whose library is
missing raises ImportError and is skipped, so :data:`SOLVERS` holds exactly what works
on this machine. :func:`solve` is the only entry point a caller needs: it checks that the
backend accepts the problem's kind, times the backend call alone with
``time.perf_counter_ns``, and turns any exception into a ``FAILED`` solution, so a
sweep never stops on one solver.
"""

from __future__ import annotations

import dataclasses
import importlib
import time

from mhe_qp.errors import SolverNotFoundError
from mhe_qp.qp import Qp, Solution, Status
from mhe_qp.solvers._base import Backend, SolveFn, SolverSettings

__all__ = [
    "SOLVERS",
    "Backend",
    "SolveFn",
    "SolverSettings",
    "available_solvers",
    "get_backend",
    "solve",
]

_MODULES = (
    "kkt",
    "kkt_ldl",
    "kkt_banded",
    "condensed_chol",
    "osqp_",
    "proxqp_",
    "qpsolvers_",
    "casadi_",
)


def _load() -> dict[str, Backend]:
    registry: dict[str, Backend] = {}
    for mod in _MODULES:
        try:
            module = importlib.import_module(f"mhe_qp.solvers.{mod}")
            found = module.backends()
        except ImportError:
            continue
        for backend in found:
            registry[backend.name] = backend
    return registry


#: Every backend usable on this machine, by registry name.
SOLVERS: dict[str, Backend] = _load()


def available_solvers() -> list[str]:
    """Names of the backends usable on this machine, in registry order."""
    return list(SOLVERS)


def get_backend(name: str) -> Backend:
    """Look a backend up by name.

    Raises
    ------
    SolverNotFoundError
        If ``name`` is unknown; the message lists the available backends.
    """
    try:
        return SOLVERS[name]
    except KeyError:
        raise SolverNotFoundError(
            f"unknown solver {name!r}; available: {', '.join(SOLVERS)}"
        ) from None


def solve(qp: Qp, solver: str | Backend, settings: SolverSettings | None = None) -> Solution:
    """Solve ``qp`` with one backend; never raises for a solver failure.

    Parameters
    ----------
    qp : Qp
        The problem.
    solver : str or Backend
        Registry name (e.g. ``"osqp"``, ``"qpsolvers:daqp"``) or a Backend.
    settings : SolverSettings, optional
        Tolerances and limits; default: qpbenchmark's high accuracy (eps_abs = 1e-9, eps_rel = 0).

    Returns
    -------
    Solution
        With ``solve_time_s`` the wall time of the backend call alone; status
        ``UNSUPPORTED`` if the backend does not accept the problem's kind, ``FAILED`` if it raised.

    Raises
    ------
    SolverNotFoundError
        If ``solver`` names no backend.
    """
    backend = solver if isinstance(solver, Backend) else get_backend(solver)
    settings = settings or SolverSettings()
    if qp.kind not in backend.accepts:
        return Solution(
            qp,
            backend.name,
            Status.UNSUPPORTED,
            extras={"reason": f"{backend.name} does not accept {qp.kind.value} QPs"},
        )
    t0 = time.perf_counter_ns()
    try:
        sol = backend.solve(qp, settings)
    except Exception as exc:  # a failing solver must not stop a sweep
        elapsed = (time.perf_counter_ns() - t0) * 1e-9
        return Solution(
            qp,
            backend.name,
            Status.FAILED,
            solve_time_s=elapsed,
            extras={"error": f"{type(exc).__name__}: {exc}"},
        )
    elapsed = (time.perf_counter_ns() - t0) * 1e-9
    # the wall time is reported, never turned into a status: a result must not depend on load
    return dataclasses.replace(sol, solve_time_s=elapsed)
