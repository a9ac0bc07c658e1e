"""MHE formulations, one module each, written symbolically in CasADi.

Every module exposes one builder ``build(horizon, *, motor, ts, discretisation, **weights)``
returning a :class:`mhe_qp.formulation.CasadiQpFormulation` (which satisfies
:class:`mhe_qp.formulation.QpFormulation`).

============  ======================================================================  =========
name          decision and constraints                                               QP kind
============  ======================================================================  =========
paper         X ∈ R^{4(N+1)}, A_D X = B_D, cost of eq. 10 with scalar η and ε          equality
fullspace     the same without ε, per-state arrival weights                           equality
condensed     x_{k−N} ∈ R⁴ only, dynamics eliminated (exact in the model)             none
condensed-kf  as ``condensed``, full SPD arrival weight W (Kalman arrival)            none
noise         X and the process noise Ξ ∈ R^{4N}, weights from covariances (eq. 7)     equality
bounded       ``noise`` plus |φ1|, |φ2| ≤ ω_max and |i_α|, |i_β| ≤ i_max                inequality
============  ======================================================================  =========
"""

from __future__ import annotations

from collections.abc import Callable

from formulations import bounded, condensed, condensed_kf, fullspace, noise, paper
from mhe_qp.errors import FormulationNotFoundError
from mhe_qp.estimator import MheEstimator
from mhe_qp.formulation import CasadiQpFormulation

__all__ = [
    "FORMULATIONS",
    "available_formulations",
    "build_formulation",
    "get_builder",
    "make_estimator",
]

#: Builder of every formulation, by name.
FORMULATIONS: dict[str, Callable[..., CasadiQpFormulation]] = {
    "paper": paper.build,
    "fullspace": fullspace.build,
    "condensed": condensed.build,
    "condensed-kf": condensed_kf.build,
    "noise": noise.build,
    "bounded": bounded.build,
}


def available_formulations() -> list[str]:
    """Names of all formulations."""
    return list(FORMULATIONS)


def get_builder(name: str) -> Callable[..., CasadiQpFormulation]:
    """Builder of formulation ``name``.

    Raises
    ------
    FormulationNotFoundError
        If ``name`` is unknown; the message lists the formulations.
    """
    try:
        return FORMULATIONS[name]
    except KeyError:
        raise FormulationNotFoundError(
            f"unknown formulation {name!r}; available: {', '.join(FORMULATIONS)}"
        ) from None


def build_formulation(name: str, horizon: int, **kwargs) -> CasadiQpFormulation:
    """Build formulation ``name`` at ``horizon``; keyword arguments go to its builder.

    Raises
    ------
    FormulationNotFoundError
        If ``name`` is unknown.
    TypeError
        On a keyword the builder does not take.
    """
    return get_builder(name)(horizon, **kwargs)


def make_estimator(
    name: str = "condensed", solver: str = "condensed-chol", horizon: int = 2, **kwargs
) -> MheEstimator:
    """A streaming :class:`~mhe_qp.estimator.MheEstimator` of formulation ``name``.

    Parameters
    ----------
    name : str
        Formulation name.
    solver : str
        Backend registry name.
    horizon : int
        N.
    **kwargs
        Passed to :class:`~mhe_qp.estimator.MheEstimator` (motor, ts, weights,
        discretisation, speed_bandwidth_hz, settings).

    Raises
    ------
    FormulationNotFoundError
        If ``name`` is unknown.
    """
    return MheEstimator(get_builder(name), solver, horizon, **kwargs)
