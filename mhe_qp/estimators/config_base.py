"""The parts of every estimator's configuration, and the tables all estimators share.

The value types, the frozen section, the ``[mhe]`` and ``[limits]`` tables
(:mod:`mhe_qp.estimators.config` assembles them into one configuration).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from mhe_qp.errors import MheQpError
from mhe_qp.estimators.formulation import MAX_HORIZON

__all__ = [
    "DEFAULT_DISCRETISATION",
    "DEFAULT_TS",
    "Auto",
    "ConfigError",
    "Diag4",
    "Frequency",
    "LimitsConfig",
    "MheConfig",
    "NonNegative",
    "PosDiag4",
    "Positive",
    "Section",
    "list_to_tuple",
]

#: Sample time used where nothing gives one (codegen and compare without --ts) (s).
DEFAULT_TS = 1e-4
#: Model discretisation of every estimator unless configured.
DEFAULT_DISCRETISATION = "exact"

#: Finite numbers up to 1e12 (weights, covariances): beyond it a value is a typo, and products of
#: two of them must stay finite.
Positive = Annotated[float, Field(gt=0.0, le=1e12, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, le=1e12, allow_inf_nan=False)]
#: A frequency of the angle output (Hz): above 100 kHz it is beyond any sample rate.
Frequency = Annotated[float, Field(gt=0.0, le=1e5, allow_inf_nan=False)]


def list_to_tuple(v: Any) -> Any:
    """A TOML array (list) as a tuple, for tuple-typed fields in strict mode."""
    return tuple(v) if isinstance(v, list) else v


Diag4 = Annotated[
    tuple[NonNegative, NonNegative, NonNegative, NonNegative], BeforeValidator(list_to_tuple)
]
PosDiag4 = Annotated[tuple[Positive, Positive, Positive, Positive], BeforeValidator(list_to_tuple)]
Auto = Literal["auto"]


class ConfigError(MheQpError, ValueError):
    """An estimator configuration (file or override) has an unknown key or an invalid value."""


class Section(BaseModel):
    """Frozen, strict, closed: unknown keys and wrong types are errors."""

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)


class MheConfig(Section):
    """The MHE's window problem and its solver.

    Attributes
    ----------
    formulation : str
        Registered formulation name (``condensed``, ``fullspace``, ``paper``, …).
    horizon : int
        N, 1 … 500; 0 for the speed-state MHE (formulation ``nonlinear``) alone, whose window
        is then x_k: its step is an EKF's, with the gate and the mirror start.
    solver : str
        Solver backend name, or ``"auto"`` (the formulation's default backend).
    float32 : bool
        Single precision in the generated C (``backend = "c"``).
    weights : dict
        The formulation's weights by name; empty: the formulation's defaults.
    """

    formulation: str = "nonlinear"
    horizon: int = Field(2, ge=0, le=MAX_HORIZON)
    solver: str = "auto"
    float32: bool = False
    weights: dict[str, Positive] = Field(default_factory=dict)


class LimitsConfig(Section):
    """Plausibility bounds of a measured sample (see :mod:`mhe_qp.model.bounds`).

    Attributes
    ----------
    i_max : float or "auto"
        |i_α|, |i_β| above this (A) is refused like a NaN; ``"auto"``: from the motor.
    u_max : float or "auto"
        |u_α|, |u_β| above this (V) likewise.
    """

    i_max: Positive | Auto = "auto"
    u_max: Positive | Auto = "auto"
