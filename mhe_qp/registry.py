"""The formulation registry: formulations register themselves, the core looks them up by name.

A formulation is one module that decorates its builder::

    from mhe_qp.registry import register_formulation

    @register_formulation("condensed", default_solver="condensed-chol")
    def build(horizon, *, motor=None, ts=..., discretisation=..., eta_i=1.0, eta_phi=1e-4):
        ...

The builder's keyword-only parameters other than ``motor``, ``ts`` and ``discretisation`` are
the formulation's weights (their defaults are its default weights). The core never imports the
``formulations`` package by name: the packages that provide formulations are found through
the ``mhe_qp.formulations`` entry-point group of the installed distributions (mhe-qp's own
pyproject declares its ``formulations`` package there), imported on the first lookup.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib.metadata import entry_points

from mhe_qp.errors import FormulationNotFoundError, InvalidParameterError
from mhe_qp.formulation import QpFormulation

__all__ = [
    "FORMULATIONS",
    "FormulationInfo",
    "available_formulations",
    "formulation_info",
    "register_formulation",
]

_NOT_WEIGHTS = frozenset({"motor", "ts", "discretisation"})


@dataclass(frozen=True)
class FormulationInfo:
    """A registered formulation.

    Attributes
    ----------
    name : str
        Registry name (``"condensed"``).
    build : callable
        ``build(horizon, *, motor, ts, discretisation, **weights) -> QpFormulation``.
    default_solver : str
        The solver backend used when a configuration says ``solver = "auto"``.
    """

    name: str
    build: Callable[..., QpFormulation]
    default_solver: str

    def weight_defaults(self) -> dict[str, float | None]:
        """Weight name → default value (None where the builder derives it)."""
        return {
            n: (None if p.default is inspect.Parameter.empty else p.default)
            for n, p in inspect.signature(self.build).parameters.items()
            if p.kind is inspect.Parameter.KEYWORD_ONLY and n not in _NOT_WEIGHTS
        }

    def resolve_weights(self, given: Mapping[str, float]) -> dict[str, float]:
        """The weights ``given``, checked by name, with every numeric default filled in.

        Raises
        ------
        InvalidParameterError
            On a weight the formulation does not have (the message lists its weights).
        """
        defaults = self.weight_defaults()
        bad = sorted(set(given) - set(defaults))
        if bad:
            raise InvalidParameterError(
                f"formulation {self.name!r} has no weight(s) {', '.join(bad)}; "
                f"its weights are {', '.join(defaults) or 'none'}"
            )
        out = {k: float(v) for k, v in defaults.items() if isinstance(v, (int, float))}
        out.update({k: float(v) for k, v in given.items()})
        return out


#: Every registered formulation, by name, in registration order.
FORMULATIONS: dict[str, FormulationInfo] = {}
_loaded = False


def register_formulation(
    name: str, *, default_solver: str
) -> Callable[[Callable[..., QpFormulation]], Callable[..., QpFormulation]]:
    """Decorator that registers a formulation builder under ``name``.

    Parameters
    ----------
    name : str
        Registry name.
    default_solver : str
        Backend for ``solver = "auto"``.
    """

    def deco(build: Callable[..., QpFormulation]) -> Callable[..., QpFormulation]:
        FORMULATIONS[name] = FormulationInfo(name, build, default_solver)
        return build

    return deco


def _load_plugins() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for ep in entry_points(group="mhe_qp.formulations"):
        importlib.import_module(ep.value.split(":")[0])


def available_formulations() -> list[str]:
    """Names of every registered formulation."""
    _load_plugins()
    return list(FORMULATIONS)


def formulation_info(name: str) -> FormulationInfo:
    """The registered formulation ``name``.

    Raises
    ------
    FormulationNotFoundError
        If ``name`` is unknown; the message lists the formulations.
    """
    _load_plugins()
    try:
        return FORMULATIONS[name]
    except KeyError:
        raise FormulationNotFoundError(
            f"unknown formulation {name!r}; available: {', '.join(FORMULATIONS)}"
        ) from None
