"""Cholesky solve of an unconstrained QP: the ``condensed`` formulation's 4×4 system.

With the dynamics eliminated the MHE is min ½ zᵀ P z + qᵀ z over z = x_{k−N} ∈ R⁴, so
z = −P⁻¹ q with P = L Lᵀ. LAPACK's ``dposv`` is called directly (a Python-level loop or
``scipy.linalg.cho_solve`` costs more than the flops at 4×4); the generated C code carries
its own unrolled 4×4 Cholesky.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from mhe_qp.qp import Qp, QpKind, Solution, Status
from mhe_qp.solvers._base import Backend, SolverSettings

__all__ = ["backends", "condensed_chol_solve_problem"]


def condensed_chol_solve_problem(qp: Qp, settings: SolverSettings) -> Solution:
    """Solve an unconstrained QP by Cholesky of P.

    Parameters
    ----------
    qp : Qp
        Unconstrained QP (m = 0) with positive definite P.
    settings : SolverSettings
        Unused.

    Returns
    -------
    Solution
        ``SINGULAR`` when P is not positive definite.
    """
    _, z, info = lapack.dposv(qp.P.dense, -qp.q, lower=1)
    if info != 0 or not np.all(np.isfinite(z)):
        return Solution(
            qp, "condensed-chol", Status.SINGULAR, extras={"reason": f"P not PD (info={info})"}
        )
    return Solution(qp, "condensed-chol", Status.OPTIMAL, x=z, y=np.zeros(0))


def backends() -> list[Backend]:
    """The ``condensed-chol`` backend."""
    return [
        Backend(
            "condensed-chol",
            condensed_chol_solve_problem,
            frozenset({QpKind.UNCONSTRAINED}),
            "closed-form",
            "Cholesky of the condensed 4x4 system (unconstrained QPs only)",
        )
    ]
