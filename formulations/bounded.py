"""``noise`` plus box constraints on the states: a QP with inequalities.

Every state of the window satisfies |φ1|, |φ2| ≤ ω_max (rad/s, electrical) and
|i_α|, |i_β| ≤ i_max (A): physical limits that keep a poorly excited window from producing
an absurd estimate. The bounds are parameters (last two entries of ``w``).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
from mhe_qp.formulations.noise import NoiseWeights, noise_problem

from mhe_qp.estimators.formulation import Built, Symbols
from mhe_qp.estimators.qp_builder import qp_builder
from mhe_qp.estimators.registry import register_formulation

__all__ = ["BoundedWeights", "build"]


@dataclass(frozen=True)
class BoundedWeights(NoiseWeights):
    """Covariances of ``noise`` plus the state bounds (every field > 0, checked as there).

    Parameters
    ----------
    r, q_i, q_phi, p_i, p_phi : float
        As in :class:`formulations.noise.NoiseWeights`.
    omega_max : float
        Bound on |φ1|, |φ2| (electrical rad/s).
    i_max : float
        Bound on |i_α|, |i_β| (A).
    """

    omega_max: float = 1500.0
    i_max: float = 20.0


def _build(s: Symbols) -> Built:
    z, J, g, rhs, X = noise_problem(s)
    omega_max, i_max = s.w[5], s.w[6]
    N = s.horizon
    box = ca.vec(X)  # i_α, i_β, φ1, φ2 per sample
    lim = ca.repmat(ca.vertcat(i_max, i_max, omega_max, omega_max), N + 1, 1)
    return Built(
        z,
        J,
        ca.vertcat(g, box),
        ca.vertcat(rhs, -lim),
        ca.vertcat(rhs, lim),
        X[:, 0],
        X[:, N],
    )


build = register_formulation("bounded", default_solver="osqp")(
    qp_builder(
        "bounded",
        _build,
        BoundedWeights,
        title="bounded formulation",
        weights_doc="""r, q_i, q_phi, p_i, p_phi : float
    Covariances, see :class:`formulations.noise.NoiseWeights`.
omega_max : float
    Bound on |φ1|, |φ2| (rad/s); default 1500, 1.8× the rated 838 rad/s.
i_max : float
    Bound on |i_α|, |i_β| (A).""",
        returns="QP with 8N + 4 variables, 4N equalities and 4(N+1) two-sided inequalities.",
    )
)
