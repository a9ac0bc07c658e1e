"""The one table of per-backend tolerances, and the reference solution they are measured against.

The deviation of a backend's answer x from the reference x_ref is
‖x − x_ref‖∞ / max(1, ‖x_ref‖∞) (dimensionless); a backend agrees when the deviation is at
most :func:`tolerance` of its name. The values are what the backends reach on the MHE
formulations and on the random test QPs at qpbenchmark's high-accuracy settings
(eps_abs = 1e-9, eps_rel = 0), rounded up to a power of ten, measured (see the equivalence
tests), not loosened to make a test pass. The tests, the ``compare`` harness and the report
all read this table; nothing else holds a tolerance.

The reference (:func:`reference_solve`) is ``kkt-ldl`` (a backward-stable LDLᵀ of the KKT
matrix) for unconstrained and equality-constrained QPs. For QPs with inequalities it is an
active-set certificate: an interior-point solver (Clarabel, then PIQP, then DAQP) proposes the
active set, ``kkt-ldl`` solves the equality QP on it exactly, and the result is accepted only
if it is primal feasible and its multipliers have the right signs — then it satisfies the KKT
conditions to rounding, so it is the optimum, whichever solver proposed the set.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mhe_qp.qp import Qp, QpKind, Solution, Status
from mhe_qp.solvers import SOLVERS, SolverSettings, solve
from mhe_qp.solvers.kkt_ldl import kkt_ldl_solve_problem

__all__ = [
    "FAILS_ON_DEGENERATE_WINDOWS",
    "FAMILY_TOLERANCES",
    "NEEDS_POSITIVE_DEFINITE",
    "SOLVER_TOLERANCES",
    "deviation",
    "reference_solve",
    "tolerance",
]

#: Default relative tolerance of a backend family.
FAMILY_TOLERANCES: dict[str, float] = {
    "closed-form": 1e-9,
    "active-set": 1e-8,
    "interior-point": 1e-7,
    "first-order": 1e-6,
    "other": 1e-6,
}

#: Per-backend tolerance. Measured worst deviation (simulated windows at 70-2000 rpm, N = 1-20,
#: all five formulations, and the random test QPs; casadi 3.8.2, osqp 1.1.3, proxsuite 0.8.0,
#: qpsolvers 4.13) in the comment, the tolerance the next power of ten up.
SOLVER_TOLERANCES: dict[str, float] = {
    "kkt": 1e-9,  # 3e-12 (paper, N = 20)
    "kkt-ldl": 1e-9,  # it is the reference for equality QPs; 1e-15 on the known-solution QPs
    # banded LU with partial pivoting of the RCM-reordered KKT matrix, against kkt-ldl:
    # 5.5e-13 (noise, N = 20, 2000 rpm); 2e-15 on the known-solution QPs
    "kkt-banded": 1e-10,
    "condensed-chol": 1e-9,  # 7e-16
    # OSQP's polishing solves a KKT system regularised by delta = 1e-6 and refined 3 times:
    # on the 70 rpm bounded windows that leaves 7e-6 (without polishing, qpsolvers:osqp: 5e-9);
    # `mhe-qp compare` meets 3.8e-5 on bounded N = 2 at 1000 rpm and shows osqp "not correct"
    # there — the table is not widened to hide that
    "osqp": 1e-5,
    "proxqp": 1e-6,  # 4e-9
    "proxqp-sparse": 1e-6,  # 4e-9
    "qpsolvers:clarabel": 1e-7,  # 4e-9
    "qpsolvers:daqp": 1e-7,  # 1.3e-8 on singular-P fullspace windows (DAQP's proximal steps)
    "qpsolvers:highs": 1e-8,  # 9e-13 once its Hessian regularisation is off
    "qpsolvers:osqp": 1e-6,  # 5e-9
    "qpsolvers:piqp": 1e-7,  # 2e-9
    "qpsolvers:proxqp": 1e-6,  # 4e-9
    "qpsolvers:quadprog": 1e-8,  # 1e-13
    "casadi:qrqp": 1e-8,  # 2e-12
    "casadi:qpoases": 1e-8,  # 8e-13
    "casadi:daqp": 1e-8,  # 1e-12
    "casadi:highs": 1e-8,  # 2e-11
    "casadi:osqp": 1e-5,  # 7e-6, polishing as for osqp (compare: 3.7e-5 / 1e-4 on bounded)
    # CasADi's proxqp interface cannot switch on the duality-gap check: 2e-7
    "casadi:proxqp": 1e-6,
    "casadi:piqp": 1e-7,  # 2e-9
}

#: Backends that need a positive definite P by design (they factor P itself) and return a
#: non-optimal status, not a wrong answer, on the singular-P formulations (fullspace, noise,
#: bounded): the paper's range-space closed form, Goldfarb–Idnani, and DAQP as CasADi calls
#: it (qpsolvers' DAQP call does solve them).
NEEDS_POSITIVE_DEFINITE: frozenset[str] = frozenset({"kkt", "qpsolvers:quadprog", "casadi:daqp"})

#: Solvers that fail (a flagged status, never a wrong answer) on some synthetic, degenerate
#: windows that no simulated run produces, with the reason found.
FAILS_ON_DEGENERATE_WINDOWS: dict[str, str] = {
    "qpsolvers:highs": "HiGHS reports 'Solve error' on e.g. paper N=1 with y = 0, x_prior = 0",
    "casadi:highs": "HiGHS reports 'Solve error' on e.g. paper N=1 with y = 0, x_prior = 0",
}


def tolerance(solver: str) -> float:
    """Relative tolerance on ‖x − x_ref‖∞ / max(1, ‖x_ref‖∞) for backend ``solver``.

    Parameters
    ----------
    solver : str
        Registry name (``"osqp"``, ``"qpsolvers:daqp"``, ``"casadi:qrqp"``, …).

    Returns
    -------
    float
        The table entry if there is one, else the default of the backend's family
        (from the registry; first-order if the backend is unknown).
    """
    if solver in SOLVER_TOLERANCES:
        return SOLVER_TOLERANCES[solver]
    backend = SOLVERS.get(solver)
    family = backend.family if backend is not None else "other"
    return FAMILY_TOLERANCES.get(family, FAMILY_TOLERANCES["other"])


def deviation(x: np.ndarray, x_ref: np.ndarray) -> float:
    """‖x − x_ref‖∞ / max(1, ‖x_ref‖∞) (inf if x is missing or not finite)."""
    if x is None or not np.all(np.isfinite(x)):
        return float("inf")
    return float(
        np.max(np.abs(x - x_ref), initial=0.0) / max(1.0, np.max(np.abs(x_ref), initial=0.0))
    )


#: Solvers that propose the active set of an inequality QP, in order of preference.
_PROPOSERS = ("qpsolvers:clarabel", "qpsolvers:piqp", "qpsolvers:daqp", "osqp")


def _certified(qp: Qp, x_guess: np.ndarray, y_guess: np.ndarray | None) -> Solution | None:
    """kkt-ldl on the active set of a guess; the solution if it passes the KKT checks."""
    scale = max(1.0, float(np.max(np.abs(qp.q), initial=0.0)))
    ax = qp.A @ x_guess
    span = np.maximum(
        1.0,
        np.maximum(
            np.abs(np.where(np.isfinite(qp.l), qp.l, 0.0)),
            np.abs(np.where(np.isfinite(qp.u), qp.u, 0.0)),
        ),
    )
    near_u = np.isfinite(qp.u) & (qp.u - ax <= 1e-6 * span)
    near_l = np.isfinite(qp.l) & (ax - qp.l <= 1e-6 * span)
    if y_guess is not None:
        near_u &= (y_guess >= 0) | (qp.l == qp.u)
        near_l &= (y_guess <= 0) | (qp.l == qp.u)
    eq = qp.l == qp.u
    active = eq | near_u | near_l
    rows = np.flatnonzero(active)
    rhs = np.where(eq | near_u, qp.u, qp.l)[rows]
    sub = Qp.from_matrices(qp.P.scipy, qp.q, qp.A.scipy[rows], rhs, rhs)
    s = kkt_ldl_solve_problem(sub, SolverSettings())
    if not s.found:
        return None
    y = np.zeros(qp.m)
    y[rows] = s.y
    sol = Solution(qp, "reference", Status.OPTIMAL, x=s.x, y=y)
    tol = 1e-9 * scale
    lam_ok = np.all(y[near_u & ~eq] >= -tol) and np.all(y[near_l & ~eq] <= tol)
    if sol.primal_residual() <= 1e-9 * float(np.max(span)) and lam_ok:
        return sol
    return None


def reference_solve(qp: Qp) -> Solution:
    """The reference solution of ``qp`` that every backend's x is compared with.

    Parameters
    ----------
    qp : Qp
        Any convex QP.

    Returns
    -------
    Solution
        Named ``"reference"``, with ``extras["method"]`` saying how it was obtained
        (``"kkt-ldl"`` or ``"active-set certificate via <solver>"``). Non-optimal status when
        no method produced a certified solution (``extras["reason"]`` says why).
    """
    if qp.kind is not QpKind.INEQUALITY:
        s = kkt_ldl_solve_problem(qp, SolverSettings())
        return dataclasses.replace(s, solver="reference", extras={**s.extras, "method": "kkt-ldl"})
    for name in _PROPOSERS:
        if name not in SOLVERS:
            continue
        guess = solve(qp, name, SolverSettings())
        if guess.x is None or not np.all(np.isfinite(guess.x)):
            continue
        cert = _certified(qp, guess.x, guess.y)
        if cert is not None:
            return dataclasses.replace(
                cert, extras={"method": f"active-set certificate via {name}"}
            )
    return Solution(
        qp, "reference", Status.FAILED, extras={"reason": "no active set could be certified"}
    )
