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
    "meta",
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


def meta(
    help: str,
    *,
    flag: str | bool = False,
    short: str | None = None,
    order: int | None = None,
    python_only: bool = False,
) -> dict[str, Any]:
    """Keywords of :func:`pydantic.Field` that describe an option: its help, its flag, its reach.

    The one place an option's command-line face is declared: :mod:`mhe_qp.cli._config` makes
    a flag of every field whose ``flag`` is set, for every command that takes estimator
    options.

    Parameters
    ----------
    help : str
        One line on what the option does, with its unit; the field's ``description`` and the
        flag's help text.
    flag : str or bool
        False: no flag (``--set TABLE.KEY=VALUE`` still reaches it); True: the flag is the
        key with dashes (``i_max`` → ``--i-max``); a string: that flag (``"--estimator"``).
    short : str, optional
        A one-letter alias (``"-N"``).
    order : int, optional
        Place among the flags in ``--help`` (default: after the numbered ones, in the order
        of the configuration).
    python_only : bool
        The generated C has no such option: the C backend refuses a value other than the
        default (:func:`mhe_qp.estimators.factory.check_c_backend`).
    """
    extra: dict[str, Any] = {}
    if flag:
        extra["cli"] = {"flag": None if flag is True else flag, "short": short, "order": order}
    if python_only:
        extra["backends"] = ["python"]
    return {"description": help, "json_schema_extra": extra}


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

    formulation: str = Field(
        "nonlinear",
        **meta(
            "MHE formulation (default nonlinear, the speed-state MHE; condensed: the paper's "
            "φ-form with a PLL).",
            flag=True,
            order=3,
        ),
    )
    horizon: int = Field(
        2,
        ge=0,
        le=MAX_HORIZON,
        **meta("MHE horizon N (default 2).", flag=True, short="-N", order=5),
    )
    solver: str = Field(
        "auto",
        **meta(
            "QP backend (python backend; default: kkt-ldl, condensed-chol or osqp as the "
            "formulation needs).",
            flag=True,
            order=4,
        ),
    )
    float32: bool = False
    weights: dict[str, Positive] = Field(
        default_factory=dict,
        **meta(
            "Weight NAME=VALUE (repeatable), or a number for the main arrival weight.",
            flag="--eta",
            order=8,
        ),
    )


class LimitsConfig(Section):
    """Plausibility bounds of a measured sample (see :mod:`mhe_qp.model.bounds`).

    Attributes
    ----------
    i_max : float or "auto"
        |i_α|, |i_β| above this (A) is refused like a NaN; ``"auto"``: from the motor.
    u_max : float or "auto"
        |u_α|, |u_β| above this (V) likewise.
    """

    i_max: Positive | Auto = Field(
        "auto",
        **meta(
            "Largest plausible |i_alpha|, |i_beta| (A); beyond it a sample is bad "
            "(default: from the motor, mhe_qp/model/bounds.py).",
            flag=True,
            order=9,
        ),
    )
    u_max: Positive | Auto = Field(
        "auto",
        **meta(
            "Largest plausible |u_alpha|, |u_beta| (V); beyond it a sample is bad "
            "(default: from the motor).",
            flag=True,
            order=10,
        ),
    )
