"""Every registered backend on reference QPs whose KKT solution is known by construction.

Problems are factories returning ``(problem, reference_solution)``: x*, y* are drawn first
and q, b, the bounds are made so that (x*, y*) satisfy the KKT conditions exactly.
Tolerances come from the one table (``solvers_compare.tolerances``).
"""

from __future__ import annotations

import numpy as np
import pytest
from mhe_qp.solvers_compare.tolerances import (
    NEEDS_POSITIVE_DEFINITE,
    deviation,
    reference_solve,
    tolerance,
)

from mhe_qp.qp import Qp, QpKind, Solution, Status
from mhe_qp.solvers import SOLVERS, SolverSettings, solve

SETTINGS = SolverSettings()
#: What a backend may answer to an infeasible QP (some stop at their iteration limit).
FLAGGED_INFEASIBLE = frozenset({Status.INFEASIBLE, Status.FAILED, Status.MAX_ITER})


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    M = rng.normal(size=(n, n))
    return M @ M.T + 0.5 * np.eye(n)


def unconstrained(seed: int) -> tuple[Qp, Solution]:
    rng = np.random.default_rng(seed)
    n = 6
    P = _spd(rng, n)
    x = rng.normal(size=n)
    qp = Qp.from_matrices(P, -P @ x)
    return qp, Solution(qp, "known", Status.OPTIMAL, x=x, y=np.zeros(0))


def equality(seed: int) -> tuple[Qp, Solution]:
    rng = np.random.default_rng(seed)
    n, m = 8, 3
    P = _spd(rng, n)
    A = rng.normal(size=(m, n))
    x, y = rng.normal(size=n), rng.normal(size=m)
    b = A @ x
    qp = Qp.from_matrices(P, -P @ x - A.T @ y, A, b, b)
    return qp, Solution(qp, "known", Status.OPTIMAL, x=x, y=y)


def inequality(seed: int) -> tuple[Qp, Solution]:
    """2 equalities, 3 active upper, 1 active lower, 2 inactive two-sided, 1 one-sided row."""
    rng = np.random.default_rng(seed)
    n = 8
    P = _spd(rng, n)
    A = rng.normal(size=(9, n))
    x = rng.normal(size=n)
    ax = A @ x
    y = np.zeros(9)
    l, u = ax.copy(), ax.copy()
    y[0:2] = rng.normal(size=2)  # equalities
    y[2:5] = rng.uniform(0.5, 2.0, 3)  # active upper bounds
    l[2:5] = ax[2:5] - rng.uniform(0.5, 2.0, 3)
    y[5] = -rng.uniform(0.5, 2.0)  # active lower bound
    u[5] = ax[5] + 1.0
    l[6:8] -= rng.uniform(0.5, 2.0, 2)  # inactive
    u[6:8] += rng.uniform(0.5, 2.0, 2)
    l[8], u[8] = -np.inf, ax[8] + 0.7  # inactive, one-sided
    qp = Qp.from_matrices(P, -P @ x - A.T @ y, A, l, u)
    return qp, Solution(qp, "known", Status.OPTIMAL, x=x, y=y)


CASES = {
    "unconstrained-0": lambda: unconstrained(0),
    "unconstrained-1": lambda: unconstrained(1),
    "equality-0": lambda: equality(0),
    "equality-1": lambda: equality(1),
    "inequality-0": lambda: inequality(0),
    "inequality-1": lambda: inequality(1),
    "inequality-2": lambda: inequality(2),
}


def _residuals(qp: Qp, x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Primal and dual residuals, recomputed here from dense matrices."""
    P, A = qp.P.dense, qp.A.dense
    ax = A @ x
    rp = float(np.max(np.abs(ax - np.clip(ax, qp.l, qp.u)), initial=0.0))
    rd = float(np.max(np.abs(P @ x + qp.q + A.T @ y)))
    return rp, rd


def test_registry_has_the_expected_backends() -> None:
    names = set(SOLVERS)
    assert {"kkt", "kkt-ldl", "condensed-chol", "osqp", "proxqp", "proxqp-sparse"} <= names
    assert any(n.startswith("qpsolvers:") for n in names)
    assert any(n.startswith("casadi:") for n in names)
    assert len(names) >= 8


@pytest.mark.parametrize("case", CASES)
def test_reference_solve_recovers_the_known_solution(case: str) -> None:
    qp, known = CASES[case]()
    ref = reference_solve(qp)
    assert ref.found, ref.extras
    assert deviation(ref.x, known.x) <= tolerance("kkt-ldl")
    rp, rd = _residuals(qp, ref.x, ref.y)
    assert rp <= 1e-9 and rd <= 1e-9 * max(1.0, np.max(np.abs(qp.q)))


@pytest.mark.parametrize("solver", list(SOLVERS))
@pytest.mark.parametrize("case", CASES)
def test_backend_on_known_qp(solver: str, case: str) -> None:
    qp, known = CASES[case]()
    backend = SOLVERS[solver]
    sol = solve(qp, solver, SETTINGS)
    assert sol.solver == solver
    if qp.kind not in backend.accepts:
        assert sol.status is Status.UNSUPPORTED
        assert sol.x is None
        return
    assert sol.found, (sol.status, sol.extras)
    dev = deviation(sol.x, known.x)
    assert dev <= tolerance(solver), f"{solver}: deviation {dev:.2e} > {tolerance(solver):.0e}"
    assert sol.y is not None and sol.y.shape == (qp.m,)
    rp, rd = _residuals(qp, sol.x, sol.y)
    scale = max(1.0, float(np.max(np.abs(qp.q))))
    # the residuals of Solution agree with the independent ones
    assert sol.primal_residual() == pytest.approx(rp, abs=1e-12)
    assert sol.dual_residual() == pytest.approx(rd, rel=1e-6, abs=1e-12)
    assert rp <= 1e3 * tolerance(solver) and rd <= 1e3 * tolerance(solver) * scale
    # multipliers in OSQP's convention, sign and value
    ydev = deviation(sol.y, known.y) if qp.m else 0.0
    assert ydev <= 1e3 * tolerance(solver), f"{solver}: multipliers off by {ydev:.2e}"
    assert sol.iterations is None or sol.iterations >= 0
    assert sol.solve_time_s > 0


@pytest.mark.parametrize(
    "solver", [s for s, b in SOLVERS.items() if QpKind.INEQUALITY in b.accepts]
)
def test_infeasible_problem_is_flagged_not_raised(solver: str) -> None:
    # the feasible half alone (x1 ≥ 1): optimal at x* = (1, −1), so the backend can say "optimal"
    half = Qp.from_matrices(np.eye(2), [1.0, 1.0], np.array([[1.0, 0.0]]), [1.0], [np.inf])
    ok = solve(half, solver, SETTINGS)
    assert ok.status is Status.OPTIMAL and "error" not in ok.extras, (ok.status, ok.extras)
    assert ok.x == pytest.approx([1.0, -1.0], abs=1e-4)
    # x1 ≥ 1 and x1 ≤ 0: the backend itself reports a non-optimal status; it did not raise
    # (solve() turns an exception into FAILED with extras["error"]: that is not "flagged")
    qp = Qp.from_matrices(
        np.eye(2), [1.0, 1.0], np.array([[1.0, 0.0], [1.0, 0.0]]), [1.0, -np.inf], [np.inf, 0.0]
    )
    sol = solve(qp, solver, SETTINGS)
    assert isinstance(sol, Solution)
    assert "error" not in sol.extras, sol.extras
    assert sol.status in FLAGGED_INFEASIBLE, (sol.status, sol.x)
    assert not sol.found


@pytest.mark.parametrize("solver", [s for s, b in SOLVERS.items() if b.family == "closed-form"])
def test_closed_forms_flag_singular_problems(solver: str) -> None:
    # P = 0 and an inconsistent, rank-deficient A: no closed form can factor this
    zero = np.zeros((2, 2))
    A = np.array([[1.0, 1.0], [1.0, 1.0]])
    qp = Qp.from_matrices(zero, [1.0, 0.0], A, [1.0, 2.0], [1.0, 2.0])
    if QpKind.EQUALITY not in SOLVERS[solver].accepts:
        qp = Qp.from_matrices(zero, [1.0, 0.0])
    sol = solve(qp, solver, SETTINGS)
    assert sol.status in (Status.SINGULAR, Status.FAILED), sol.status
    assert not sol.found


@pytest.mark.parametrize("solver", sorted(NEEDS_POSITIVE_DEFINITE & set(SOLVERS)))
def test_positive_definite_solvers_flag_singular_p(solver: str) -> None:
    # P singular but the KKT matrix is not: kkt-ldl solves it, these do not pretend to
    P = np.diag([2.0, 0.0])
    A = np.array([[1.0, 1.0]])
    qp = Qp.from_matrices(P, [1.0, 1.0], A, [1.0], [1.0])
    assert reference_solve(qp).found
    sol = solve(qp, solver, SETTINGS)
    assert sol.status is not Status.OPTIMAL or deviation(sol.x, reference_solve(qp).x) <= tolerance(
        solver
    )


def test_closed_forms_reject_inequalities() -> None:
    qp, _ = inequality(0)
    for name in ("kkt", "kkt-ldl", "condensed-chol"):
        sol = solve(qp, name, SETTINGS)
        assert sol.status is Status.UNSUPPORTED
        assert "inequality" in sol.extras["reason"]


def test_casadi_multiplier_convention_matches_osqp() -> None:
    casadi = [s for s in SOLVERS if s.startswith("casadi:")]
    assert casadi
    qp, _ = inequality(3)
    for name in casadi:
        sol = solve(qp, name, SETTINGS)
        assert sol.found, name
        # active upper bounds carry positive multipliers, the active lower one a negative one
        assert np.all(sol.y[2:5] > 0) and sol.y[5] < 0, name


# --- cached solver objects (osqp, proxqp, proxqp-sparse) and kkt-banded -------------------

CACHED = [s for s in ("osqp", "proxqp", "proxqp-sparse") if s in SOLVERS]
#: proxsuite resets iterates, mu, rho and the preconditioner on update: bit-identical
BIT_IDENTICAL = {"proxqp", "proxqp-sparse"}


def _mhe_windows(name: str, N: int, count: int) -> list[Qp]:
    from mhe_qp.formulations import build_formulation

    from mhe_qp.drive.openloop import simulate_open_loop, windows_from_trace
    from mhe_qp.model.motor import MotorParams

    tr = simulate_open_loop(MotorParams(), 1000, N + count + 20, noise_std=0.01, seed=11)
    f = build_formulation(name, N)
    return [f.qp(w) for w in windows_from_trace(tr, N, count, seed=N)]


def _clear_caches() -> None:
    from mhe_qp.solvers import osqp_, proxqp_

    osqp_.clear_cache()
    proxqp_.clear_cache()


@pytest.mark.parametrize("formulation", ["fullspace", "bounded", "condensed"])
@pytest.mark.parametrize("solver", CACHED)
def test_cached_solver_leaks_no_state_between_windows(solver: str, formulation: str) -> None:
    # A fresh, then B and C through the cached object, then A again: A's answer must not
    # depend on what the cached object solved in between
    _clear_caches()
    A, B, C = _mhe_windows(formulation, 2, 3)
    first = solve(A, solver, SETTINGS)
    assert first.found and first.extras["cached"] is False
    for other in (B, C):
        s = solve(other, solver, SETTINGS)
        assert s.found and s.extras["cached"] is True
        assert deviation(s.x, reference_solve(other).x) <= tolerance(solver)
    again = solve(A, solver, SETTINGS)
    assert again.found and again.extras["cached"] is True
    if solver in BIT_IDENTICAL:
        np.testing.assert_array_equal(again.x, first.x)
        np.testing.assert_array_equal(again.y, first.y)
        assert again.iterations == first.iterations
    else:
        assert deviation(again.x, first.x) <= tolerance(solver)
        assert deviation(again.y, first.y) <= 1e3 * tolerance(solver)
    assert deviation(again.x, reference_solve(A).x) <= tolerance(solver)


@pytest.mark.parametrize("solver", CACHED)
def test_cached_solver_is_per_pattern_and_bounded(solver: str) -> None:
    from mhe_qp.solvers import osqp_, proxqp_

    _clear_caches()
    a2, b2 = _mhe_windows("noise", 2, 2)
    assert solve(a2, solver, SETTINGS).extras["cached"] is False
    assert solve(b2, solver, SETTINGS).extras["cached"] is True
    # another horizon is another pattern: a fresh solver, a correct answer
    (a5,) = _mhe_windows("noise", 5, 1)
    s5 = solve(a5, solver, SETTINGS)
    assert s5.extras["cached"] is False
    assert s5.found and deviation(s5.x, reference_solve(a5).x) <= tolerance(solver)
    # other settings are another key
    other = SolverSettings(eps_abs=1e-8)
    assert solve(b2, solver, other).extras["cached"] is False
    assert solve(b2, solver, SETTINGS).extras["cached"] is True
    # bounded (LRU)
    cache = osqp_._cache if solver == "osqp" else proxqp_._cache
    for N in range(1, osqp_._CACHE_SIZE + 4):
        solve(_mhe_windows("condensed", N, 1)[0], solver, SETTINGS)
    assert len(cache) <= max(osqp_._CACHE_SIZE, proxqp_._CACHE_SIZE)


@pytest.mark.parametrize("solver", CACHED)
def test_cached_solver_survives_a_bad_window(solver: str) -> None:
    _clear_caches()
    a, b = _mhe_windows("fullspace", 2, 2)
    assert solve(a, solver, SETTINGS).found
    bad = Qp(b.P, np.full_like(b.q, np.nan), b.A, b.l, b.u)
    assert not solve(bad, solver, SETTINGS).found
    s = solve(b, solver, SETTINGS)
    assert s.found and deviation(s.x, reference_solve(b).x) <= tolerance(solver)


@pytest.mark.parametrize("N", (1, 2, 5, 10, 20, 50))
@pytest.mark.parametrize("formulation", ["paper", "fullspace", "noise", "condensed"])
def test_kkt_banded_equals_kkt_ldl(formulation: str, N: int) -> None:
    from mhe_qp.solvers.kkt_banded import band_layout

    assert "kkt-banded" in SOLVERS
    for qp in _mhe_windows(formulation, N, 3):
        assert qp.kind is not QpKind.INEQUALITY
        ldl = solve(qp, "kkt-ldl", SETTINGS)
        banded = solve(qp, "kkt-banded", SETTINGS)
        assert ldl.found and banded.found, banded.extras
        assert deviation(banded.x, ldl.x) <= tolerance("kkt-banded")
        assert deviation(banded.y, ldl.y) <= 1e3 * tolerance("kkt-banded")
    # the reordering makes the band independent of the horizon
    assert band_layout(qp).kl <= 13, band_layout(qp).kl


# ------------------------------------------------------------------ the one LRU helper
def test_lru_cache_evicts_the_least_recently_used() -> None:
    from mhe_qp.errors import InvalidParameterError
    from mhe_qp.solvers.lru import LruCache

    c: LruCache[str, int] = LruCache(2)
    c.put("a", 1)
    c.put("b", 2)
    assert c.get("a") == 1  # "a" is now the most recent: "b" goes first
    c.put("c", 3)
    assert list(c) == ["a", "c"] and "b" not in c and c.get("b") is None
    c.put("a", 10)  # replacing refreshes too
    c.put("d", 4)
    assert list(c) == ["a", "d"] and c.get("a") == 10 and len(c) == 2
    c.discard("a")
    c.discard("zzz")
    assert list(c) == ["d"]
    c.clear()
    assert len(c) == 0 and c.get("d", -1) == -1
    for bad in (0, -1, 1.5, True):
        with pytest.raises(InvalidParameterError, match="maxsize"):
            LruCache(bad)


def test_updated_or_fresh_drops_an_entry_whose_update_fails() -> None:
    from mhe_qp.solvers.lru import LruCache, updated_or_fresh

    c: LruCache[str, list] = LruCache(4)
    made = []

    def fresh() -> list:
        made.append(1)
        return [len(made)]

    def ok(e: list) -> None:
        e.append("updated")

    def broken(e: list) -> None:
        raise RuntimeError("update failed")

    first, cached = updated_or_fresh(c, "k", ok, fresh)
    assert first == [1] and not cached and c.get("k") is first
    again, cached = updated_or_fresh(c, "k", ok, fresh)
    assert again is first and cached and first == [1, "updated"]
    # a failed update: the entry is replaced by a fresh one, not reused
    third, cached = updated_or_fresh(c, "k", broken, fresh)
    assert third == [2] and not cached and c.get("k") is third
    # a fresh entry that cannot be made is not cached, and the error reaches the caller
    with pytest.raises(ValueError, match="no set-up"):
        updated_or_fresh(c, "other", ok, lambda: (_ for _ in ()).throw(ValueError("no set-up")))
    assert "other" not in c


def test_pattern_key_follows_the_sparsity_not_the_values() -> None:
    from mhe_qp.solvers.lru import pattern_key

    a, _ = equality(0)
    b = Qp.from_matrices(2.0 * a.P.dense, a.q, a.A.dense, a.l, a.u)
    assert pattern_key(a) == pattern_key(b)
    c, _ = inequality(0)
    assert pattern_key(a) != pattern_key(c)
