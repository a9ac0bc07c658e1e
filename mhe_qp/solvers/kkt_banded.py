"""Banded LU of the KKT matrix, reordered so that its bandwidth does not grow with N.

Solves the same system as ``kkt-ldl``, [[P, Aᵀ], [A, 0]] [z; y] = [−q; b], but first
permutes it symmetrically with reverse Cuthill–McKee (``scipy.sparse.csgraph``) on the
KKT sparsity pattern. An MHE window couples only neighbouring stages, so the permuted
matrix interleaves x₀, λ₀, x₁, λ₁, … (plus ξ for ``noise``) and is banded with a small
half-bandwidth independent of the horizon (7 for ``paper`` / ``fullspace`` from N = 5 on);
LAPACK's banded LU with partial pivoting (``dgbsv``) then costs O(N) instead of the
O(N³) of a dense factorisation. The permutation is derived from the pattern alone, not
from knowledge of a formulation's layout, so it works for any unconstrained or equality
QP; it is computed once per pattern (with the scatter map from P and A into LAPACK's band
storage) and cached. ``dgbsv`` is called directly: ``scipy.linalg.solve_banded`` adds
~15 µs of checks per call at this size.

The KKT matrix is nonsingular under the same conditions as for ``kkt-ldl`` (A of full row
rank, P positive definite on the null space of A), which holds for an observable window
even when P is singular.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack
from scipy.sparse.csgraph import reverse_cuthill_mckee

from mhe_qp.qp import Qp, Solution, Status
from mhe_qp.solvers._base import CLOSED_FORM_KINDS, Backend, SolverSettings
from mhe_qp.solvers.lru import LruCache, pattern_key

__all__ = ["backends", "kkt_banded_solve_problem", "kkt_pattern"]

#: Most band layouts kept (one per sparsity pattern of P and A).
_CACHE_SIZE = 16


@dataclass(frozen=True)
class BandLayout:
    """Where the KKT matrix of one sparsity pattern goes in LAPACK band storage.

    Parameters
    ----------
    size : int
        Order n + m of the KKT matrix.
    perm : ndarray of int, shape (size,)
        Reverse Cuthill–McKee order: row/column ``k`` of the permuted matrix is
        row/column ``perm[k]`` of the original one.
    kl, ku : int
        Lower and upper bandwidths of the permuted matrix (equal: it is symmetric).
    ldab : int
        Leading dimension of ``dgbsv``'s band array, 2·kl + ku + 1.
    flat : ndarray of int
        For each value of ``concatenate([P.data, A.data, A.data])`` (P, A below P,
        Aᵀ right of P), its index in the band array flattened in column-major order.
    """

    size: int
    perm: np.ndarray
    kl: int
    ku: int
    ldab: int
    flat: np.ndarray


def _pattern_coords(qp: Qp) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns in the KKT matrix of P's, A's and Aᵀ's stored entries, in that order."""
    n = qp.n
    P, A = qp.P, qp.A
    p_cols = np.repeat(np.arange(n), np.diff(P.indptr))
    a_cols = np.repeat(np.arange(n), np.diff(A.indptr))
    a_rows = n + A.indices.astype(np.intp)
    rows = np.concatenate([P.indices.astype(np.intp), a_rows, a_cols])
    cols = np.concatenate([p_cols, a_cols, a_rows])
    return rows, cols


def kkt_pattern(qp: Qp) -> sp.csr_matrix:
    """The sparsity pattern of ``qp``'s KKT matrix, as a 0/1 CSR matrix of order n + m.

    Parameters
    ----------
    qp : Qp
        Any QP (only the sparsity of P and A is read; stored zeros count as entries).

    Returns
    -------
    scipy.sparse.csr_matrix
        Symmetric, ones where [[P, Aᵀ], [A, 0]] has a stored entry.
    """
    rows, cols = _pattern_coords(qp)
    size = qp.n + qp.m
    K = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(size, size))
    K.data[:] = 1.0  # duplicates summed; only the pattern matters
    return K


def _layout(qp: Qp) -> BandLayout:
    rows, cols = _pattern_coords(qp)
    size = qp.n + qp.m
    perm = reverse_cuthill_mckee(kkt_pattern(qp), symmetric_mode=True).astype(np.intp)
    inv = np.empty(size, dtype=np.intp)
    inv[perm] = np.arange(size)
    i, j = inv[rows], inv[cols]
    bw = int(np.max(np.abs(i - j), initial=0))
    kl = ku = bw
    ldab = 2 * kl + ku + 1
    # dgbsv: AB(kl + ku + 1 + i − j, j) = K(i, j) (1-based), i.e. row kl + ku + i − j (0-based)
    flat = (kl + ku + i - j) + ldab * j
    return BandLayout(size, perm, kl, ku, ldab, flat)


_cache: LruCache[tuple, BandLayout] = LruCache(_CACHE_SIZE)


def band_layout(qp: Qp) -> BandLayout:
    """The cached :class:`BandLayout` of ``qp``'s sparsity pattern (computed on first use).

    Parameters
    ----------
    qp : Qp
        Any QP; the key is the shapes and index arrays of P and A (as bytes).

    Returns
    -------
    BandLayout
        Shared by every QP with the same pattern; at most ``_CACHE_SIZE`` are kept (LRU).
    """
    key = pattern_key(qp)
    lay = _cache.get(key)
    if lay is None:
        lay = _layout(qp)
        _cache.put(key, lay)
    return lay


def kkt_banded_solve_problem(qp: Qp, settings: SolverSettings) -> Solution:
    """Solve an equality-constrained QP through a banded LU of its reordered KKT matrix.

    Parameters
    ----------
    qp : Qp
        Unconstrained or equality-constrained QP.
    settings : SolverSettings
        Unused.

    Returns
    -------
    Solution
        x and y (OSQP's convention, P x + q + Aᵀ y = 0); ``SINGULAR`` when ``dgbsv``
        meets an exactly zero pivot or the solution is not finite.
    """
    lay = band_layout(qp)
    n = qp.n
    ab = np.zeros(lay.ldab * lay.size)
    ab[lay.flat] = np.concatenate([qp.P.data, qp.A.data, qp.A.data])
    rhs = np.concatenate([-qp.q, qp.l])[lay.perm]
    _, _, sol_p, info = lapack.dgbsv(
        lay.kl,
        lay.ku,
        ab.reshape((lay.ldab, lay.size), order="F"),
        rhs,
        overwrite_ab=1,
        overwrite_b=1,
    )
    if info != 0 or not np.all(np.isfinite(sol_p)):
        reason = f"dgbsv info={info}" + (" (exactly singular pivot)" if info > 0 else "")
        return Solution(qp, "kkt-banded", Status.SINGULAR, extras={"reason": reason})
    sol = np.empty(lay.size)
    sol[lay.perm] = sol_p
    return Solution(
        qp,
        "kkt-banded",
        Status.OPTIMAL,
        x=sol[:n],
        y=sol[n:],
        extras={"bandwidth": lay.kl},
    )


def backends() -> list[Backend]:
    """The ``kkt-banded`` backend."""
    return [
        Backend(
            "kkt-banded",
            kkt_banded_solve_problem,
            CLOSED_FORM_KINDS,
            "closed-form",
            "LU with partial pivoting of the RCM-reordered banded KKT matrix (LAPACK gbsv)",
        )
    ]
