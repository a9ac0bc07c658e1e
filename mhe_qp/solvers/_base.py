"""Types shared by the solver backends."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from mhe_qp.qp import Qp, QpKind, Solution

__all__ = ["ALL_KINDS", "CLOSED_FORM_KINDS", "Backend", "SolveFn", "SolverSettings", "bind_solver"]

ALL_KINDS = frozenset(QpKind)
CLOSED_FORM_KINDS = frozenset({QpKind.UNCONSTRAINED, QpKind.EQUALITY})


@dataclass(frozen=True)
class SolverSettings:
    """Accuracy and limits handed to every backend.

    Parameters
    ----------
    eps_abs : float
        Absolute tolerance on primal and dual residuals (qpbenchmark "high accuracy": 1e-9).
    eps_rel : float
        Relative tolerance (high accuracy: 0).
    max_iter : int
        Iteration cap of iterative solvers (the only cap: a solve's outcome never depends
        on the machine's load; direct solvers have none).
    verbose : bool
        Let the solver print.
    """

    eps_abs: float = 1e-9
    eps_rel: float = 0.0
    max_iter: int = 20_000
    verbose: bool = False


class SolveFn(Protocol):
    """Signature of a backend: solve one QP; ``solve_time_s`` is filled in by the registry."""

    def __call__(self, qp: Qp, settings: SolverSettings) -> Solution: ...


@dataclass(frozen=True)
class Backend:
    """One registry entry.

    Parameters
    ----------
    name : str
        Registry name, e.g. ``"kkt"``, ``"qpsolvers:daqp"``, ``"casadi:qrqp"``.
    solve : SolveFn
        The solve function.
    accepts : frozenset of QpKind
        Problem kinds the backend handles (closed forms: unconstrained and equality only).
    family : str
        ``"closed-form"``, ``"active-set"``, ``"interior-point"`` or ``"first-order"``.
    description : str
        One line for listings.
    """

    name: str
    solve: SolveFn
    accepts: frozenset
    family: str
    description: str = ""


def bind_solver(
    solve_problem: Callable[[Qp, SolverSettings, str], Solution], which: str, name: str
) -> SolveFn:
    """The :class:`SolveFn` of one solver of a multi-solver backend module.

    Parameters
    ----------
    solve_problem : callable
        ``solve_problem(qp, settings, which)``, e.g. CasADi's conic or qpsolvers' front end.
    which : str
        The solver (plugin) name handed to it.
    name : str
        ``__name__`` of the returned function (it shows in tracebacks and listings).
    """

    def solve(qp: Qp, settings: SolverSettings) -> Solution:
        return solve_problem(qp, settings, which)

    solve.__name__ = name
    return solve
