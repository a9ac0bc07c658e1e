"""The numeric QP every formulation exports and the Solution every backend returns.

A :class:`Qp` is in OSQP form::

    minimise ½ zᵀ P z + qᵀ z   subject to   l ≤ A z ≤ u

with P symmetric (both triangles stored). Rows with l = u are equalities; the views
:attr:`Qp.A_eq`, :attr:`Qp.b_eq`, :attr:`Qp.G`, :attr:`Qp.h` give the
``A_eq z = b_eq, G z ≤ h`` form that qpsolvers and the closed forms use.

Multipliers follow OSQP's sign convention: y ∈ R^m with P z + q + Aᵀ y = 0 at the optimum,
y_i > 0 on an active upper bound, y_i < 0 on an active lower bound. Residuals are computed
here, identically for every backend, never taken from a solver's own report.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp

__all__ = ["Ccs", "Qp", "QpKind", "Solution", "Status"]


@dataclass(frozen=True, eq=False)
class Ccs:
    """A sparse matrix in compressed column storage, cheap to create.

    Formulations fill ``data`` from a CasADi evaluation on a fixed sparsity pattern;
    building a ``scipy.sparse`` matrix costs ~10 µs, so it is made only when a backend asks.

    Parameters
    ----------
    shape : tuple of int
        (rows, columns).
    indptr, indices : ndarray of int
        Column pointers and row indices (CasADi's ``colind`` and ``row``).
    data : ndarray of float
        Nonzero values, column by column.
    cols : ndarray of int, optional
        Column of each stored entry (derived from ``indptr``); a formulation whose pattern is
        fixed passes it once computed, so :attr:`dense` does not rebuild it every window.
    """

    shape: tuple[int, int]
    indptr: np.ndarray
    indices: np.ndarray
    data: np.ndarray
    cols: np.ndarray | None = None

    @classmethod
    def from_any(cls, M: np.ndarray | sp.spmatrix | Ccs) -> Ccs:
        """Build from a dense array, a scipy sparse matrix, or a :class:`Ccs`."""
        if isinstance(M, Ccs):
            return M
        S = sp.csc_matrix(M, dtype=float)
        S.sort_indices()
        return cls((int(S.shape[0]), int(S.shape[1])), S.indptr, S.indices, S.data)

    @cached_property
    def scipy(self) -> sp.csc_matrix:
        """As a ``scipy.sparse.csc_matrix`` (shares no memory with ``data``)."""
        return sp.csc_matrix((self.data.copy(), self.indices, self.indptr), shape=self.shape)

    @cached_property
    def dense(self) -> np.ndarray:
        """As a dense array."""
        out = np.zeros(self.shape)
        cols = self.cols
        if cols is None:
            cols = np.repeat(np.arange(self.shape[1]), np.diff(self.indptr))
        out[self.indices, cols] = self.data
        return out

    @property
    def nnz(self) -> int:
        """Number of stored entries."""
        return int(self.data.shape[0])

    def __matmul__(self, v: np.ndarray) -> np.ndarray:
        return self.scipy @ v

    @property
    def T(self) -> sp.csr_matrix:
        """Transpose (scipy)."""
        return self.scipy.T


class QpKind(str, enum.Enum):
    """What constraints a QP has; backends declare which kinds they accept."""

    UNCONSTRAINED = "unconstrained"
    EQUALITY = "equality"
    INEQUALITY = "inequality"


class Status(str, enum.Enum):
    """Outcome of a solve."""

    OPTIMAL = "optimal"
    MAX_ITER = "max_iter"
    TIME_LIMIT = "time_limit"
    INFEASIBLE = "infeasible"
    SINGULAR = "singular"
    UNSUPPORTED = "unsupported"
    FAILED = "failed"


@dataclass(frozen=True, eq=False)
class Qp:
    """A convex QP in OSQP form.

    Parameters
    ----------
    P : Ccs, shape (n, n)
        Symmetric positive semidefinite Hessian, both triangles stored.
    q : ndarray, shape (n,)
        Linear cost.
    A : Ccs, shape (m, n)
        Constraint matrix (m may be 0).
    l, u : ndarray, shape (m,)
        Lower and upper bounds (±inf allowed; l = u marks an equality).
    """

    P: Ccs
    q: np.ndarray
    A: Ccs
    l: np.ndarray
    u: np.ndarray
    meta: dict = field(default_factory=dict, compare=False)

    @classmethod
    def from_matrices(
        cls,
        P: np.ndarray | sp.spmatrix,
        q: np.ndarray,
        A: np.ndarray | sp.spmatrix | None = None,
        l: np.ndarray | None = None,
        u: np.ndarray | None = None,
        meta: dict | None = None,
    ) -> Qp:
        """Build from dense or scipy matrices (A, l, u may be None for no constraints)."""
        q = np.asarray(q, dtype=float).ravel()
        n = q.shape[0]
        if A is None:
            A = np.zeros((0, n))
            l = np.zeros(0)
            u = np.zeros(0)
        return cls(
            Ccs.from_any(P),
            q,
            Ccs.from_any(A),
            np.asarray(l, dtype=float).ravel(),
            np.asarray(u, dtype=float).ravel(),
            dict(meta or {}),
        )

    @property
    def n(self) -> int:
        """Number of decision variables."""
        return self.q.shape[0]

    @property
    def m(self) -> int:
        """Number of constraint rows."""
        return self.l.shape[0]

    @cached_property
    def eq_rows(self) -> np.ndarray:
        """Indices of the equality rows (l = u)."""
        return np.flatnonzero(self.l == self.u)

    @cached_property
    def ineq_rows(self) -> np.ndarray:
        """Indices of the inequality rows (l < u)."""
        return np.flatnonzero(self.l != self.u)

    @cached_property
    def kind(self) -> QpKind:
        """Unconstrained, equality-only, or with inequalities."""
        if self.m == 0:
            return QpKind.UNCONSTRAINED
        if self.ineq_rows.size == 0:
            return QpKind.EQUALITY
        return QpKind.INEQUALITY

    @cached_property
    def A_eq(self) -> sp.csc_matrix:
        """Rows of A that are equalities."""
        return sp.csc_matrix(self.A.scipy[self.eq_rows])

    @cached_property
    def b_eq(self) -> np.ndarray:
        """Right-hand side of the equalities."""
        return self.l[self.eq_rows]

    @cached_property
    def G(self) -> sp.csc_matrix:
        """Inequalities as G z ≤ h: finite upper bounds, then negated finite lower bounds."""
        A_in = self.A.scipy[self.ineq_rows]
        up = np.isfinite(self.u[self.ineq_rows])
        lo = np.isfinite(self.l[self.ineq_rows])
        return sp.csc_matrix(sp.vstack([A_in[up], -A_in[lo]]))

    @cached_property
    def h(self) -> np.ndarray:
        """Right-hand side of :attr:`G`."""
        u_in, l_in = self.u[self.ineq_rows], self.l[self.ineq_rows]
        return np.concatenate([u_in[np.isfinite(u_in)], -l_in[np.isfinite(l_in)]])

    def multipliers_from_split(
        self, y_eq: np.ndarray | None, z_ineq: np.ndarray | None
    ) -> np.ndarray:
        """Map multipliers of the (A_eq, G) form back to OSQP's y ∈ R^m.

        Parameters
        ----------
        y_eq : ndarray or None
            Multipliers of ``A_eq z = b_eq`` with ``P z + q + A_eqᵀ y_eq + Gᵀ z_ineq = 0``.
        z_ineq : ndarray or None
            Multipliers (≥ 0) of ``G z ≤ h``.
        """
        y = np.zeros(self.m)
        if y_eq is not None and self.eq_rows.size:
            y[self.eq_rows] = y_eq
        if z_ineq is not None and self.ineq_rows.size:
            rows = self.ineq_rows
            up = np.isfinite(self.u[rows])
            lo = np.isfinite(self.l[rows])
            n_up = int(up.sum())
            y[rows[up]] += z_ineq[:n_up]
            y[rows[lo]] -= z_ineq[n_up:]
        return y


@dataclass(frozen=True, eq=False)
class Solution:
    """Result of one backend solve, with residuals computed by mhe-qp.

    Parameters
    ----------
    qp : Qp
        The problem that was solved.
    solver : str
        Registry name of the backend.
    status : Status
        Outcome reported by the backend, mapped to :class:`Status`.
    x : ndarray or None
        Primal solution (None when the backend produced nothing).
    y : ndarray or None
        Constraint multipliers in OSQP's convention (None when unavailable).
    iterations : int or None
        Iterations, when the backend reports them.
    solve_time_s : float
        Wall time of the backend call (s), measured with ``time.perf_counter_ns``.
    extras : dict
        Backend-specific information (raw status string, ...).
    """

    qp: Qp
    solver: str
    status: Status
    x: np.ndarray | None = None
    y: np.ndarray | None = None
    iterations: int | None = None
    solve_time_s: float = float("nan")
    extras: dict = field(default_factory=dict)

    @property
    def found(self) -> bool:
        """True when the backend reported an optimal solution and returned x."""
        return self.status is Status.OPTIMAL and self.x is not None

    def primal_residual(self) -> float:
        """‖A x − Π_[l,u](A x)‖∞ (inf when there is no x)."""
        if self.x is None or not np.all(np.isfinite(self.x)):
            return float("inf")
        if self.qp.m == 0:
            return 0.0
        ax = self.qp.A @ self.x
        return float(np.max(np.abs(ax - np.clip(ax, self.qp.l, self.qp.u))))

    def dual_residual(self) -> float:
        """‖P x + q + Aᵀ y‖∞ (nan when the backend gave no multipliers)."""
        if self.x is None or not np.all(np.isfinite(self.x)):
            return float("inf")
        r = self.qp.P @ self.x + self.qp.q
        if self.qp.m:
            if self.y is None:
                return float("nan")
            r = r + self.qp.A.T @ self.y
        return float(np.max(np.abs(r)))

    def is_optimal(self, eps_abs: float = 1e-6) -> bool:
        """Found, with primal (and, when available, dual) residual below ``eps_abs``."""
        if not self.found:
            return False
        if self.primal_residual() > eps_abs:
            return False
        d = self.dual_residual()
        return bool(np.isnan(d) or d <= eps_abs * max(1.0, float(np.max(np.abs(self.qp.q)))))
