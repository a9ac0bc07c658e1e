"""Shared by every command that builds an estimator: ``--config FILE``, ``--set``, named overrides.

Precedence: the defaults (:mod:`mhe_qp.estimators.config`) < the estimator file (``--config``) < the
named options (``--horizon``, ``--angle-output``, …) < ``--set TABLE.KEY=VALUE`` (any field).

The named options are not listed here: each is a configuration field whose metadata names a
flag (:func:`mhe_qp.estimators.config_base.meta`), collected by :func:`flags_of`.
"""

from __future__ import annotations

import functools
import inspect
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, make_dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

import typer
from pydantic import BaseModel

from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.config import EstimatorConfig, apply_overrides, load_config, parse_assignment

__all__ = [
    "CONFIG_OPTION",
    "ESTIMATOR_FLAGS",
    "SET_OPTION",
    "EstimatorFlags",
    "Flag",
    "estimator_options",
    "field_help",
    "flags_of",
    "parse_eta",
    "resolve_config",
    "resolve_config_sourced",
]

CONFIG_OPTION = typer.Option(
    None, "--config", help="Estimator file (TOML; `mhe-qp config show` writes one; - = stdin)."
)
SET_OPTION = typer.Option(
    [], "--set", help="Override any configuration field: TABLE.KEY=VALUE (repeatable)."
)

_PRIMARY_ETA = ("eta", "eta_phi")
#: The field ``--eta`` fills, through :func:`parse_eta` (against the final formulation).
_ETA_PATH = "mhe.weights"


@dataclass(frozen=True)
class Flag:
    """One estimator option on the command line and the configuration field it sets.

    Made from the field's metadata (:func:`mhe_qp.estimators.config_base.meta`) by
    :func:`flags_of`; nothing here is written by hand.

    Attributes
    ----------
    name : str
        The long flag, e.g. ``"--horizon"``.
    param : str
        The Python name (an :class:`EstimatorFlags` attribute).
    path : str
        The :class:`~mhe_qp.estimators.config.EstimatorConfig` field, dotted (``mhe.horizon``);
        ``--eta`` fills ``mhe.weights`` through :func:`parse_eta`.
    annotation : object
        The type typer parses the value as.
    help : str
        Help text (the field's ``description``).
    short : str or None
        A one-letter alias.
    """

    name: str
    param: str
    path: str
    annotation: Any
    help: str
    short: str | None = None

    def option(self, help_text: str | None = None) -> Any:
        """The typer option (default: not given) with the field's or the command's help."""
        names = (self.name, self.short) if self.short else (self.name,)
        default: Any = [] if self.annotation == list[str] else None
        return typer.Option(default, *names, help=help_text or field_help(self.path, self.help))


def _flag_type(annotation: Any) -> Any:
    """The type typer parses a field's flag as: a table is repeatable ``NAME=VALUE`` text."""
    args = {annotation}
    while any(get_origin(a) is not None and get_origin(a) is not Literal for a in args):
        args = {x for a in args for x in (get_args(a) if get_origin(a) is not Literal else (a,))}
    if annotation is dict or get_origin(annotation) is dict:
        return list[str]
    for kind in (bool, int, float):
        if kind in args:
            return kind | None
    return str | None


def flags_of(model: type[BaseModel], prefix: str = "") -> tuple[Flag, ...]:
    """The flags of every field of ``model`` (and of its tables) whose metadata names one.

    Ordered by their ``order`` (:func:`~mhe_qp.estimators.config_base.meta`), then as the
    configuration lists them.
    """
    found: list[tuple[float, int, Flag]] = []

    def walk(node: type[BaseModel], dotted: str) -> None:
        for key, info in node.model_fields.items():
            path = f"{dotted}{key}"
            if isinstance(info.annotation, type) and issubclass(info.annotation, BaseModel):
                walk(info.annotation, f"{path}.")
                continue
            extra = info.json_schema_extra
            cli = extra.get("cli") if isinstance(extra, dict) else None
            if not isinstance(cli, dict):
                continue
            name = cli.get("flag") or "--" + key.replace("_", "-")
            flag = Flag(
                name, name[2:].replace("-", "_"), path, _flag_type(info.annotation),
                info.description or "", cli.get("short"),
            )  # fmt: skip
            order = cli.get("order")
            found.append((math.inf if order is None else order, len(found), flag))

    walk(model, prefix)
    return tuple(f for _, _, f in sorted(found, key=lambda x: x[:2]))


#: flag → configuration field, from the configuration's own metadata (``meta(flag=…)``).
ESTIMATOR_FLAGS: tuple[Flag, ...] = flags_of(EstimatorConfig)
_FLAG_BY_NAME = {f.name: f for f in ESTIMATOR_FLAGS}
#: Named options that only an MHE has (refused with kind = "ekf"): their tables are not the
#: EKF's.
_MHE_ONLY = tuple(
    f.param
    for f in ESTIMATOR_FLAGS
    if "." in f.path and f.path.split(".")[0] not in EstimatorConfig(kind="ekf").used_sections()
)


def field_help(path: str, fallback: str) -> str:
    """The pydantic ``description`` of the field at dotted ``path``, or ``fallback``."""
    model: Any = EstimatorConfig
    info = None
    for part in path.split("."):
        info = getattr(model, "model_fields", {}).get(part)
        if info is None:
            return fallback
        model = info.annotation
    return (info.description if info is not None else None) or fallback


#: The estimator options a command was given (None / empty: not given), one attribute per
#: flag of :data:`ESTIMATOR_FLAGS`.
EstimatorFlags = make_dataclass(
    "EstimatorFlags",
    [
        (f.param, f.annotation, field(default=() if f.annotation == list[str] else None))
        for f in ESTIMATOR_FLAGS
    ],
    frozen=True,
)
EstimatorFlags.__module__ = __name__
EstimatorFlags.__doc__ = "The estimator options a command was given (None / empty: not given)."


_F = TypeVar("_F", bound=Callable[..., Any])


def estimator_options(*names: str, helps: Mapping[str, str] | None = None) -> Callable[[_F], _F]:
    """Add the :data:`ESTIMATOR_FLAGS` options (all, or the flags ``names``) to a typer command.

    The decorated function takes a keyword-only ``flags: EstimatorFlags`` instead of one
    parameter per option; put this decorator below ``@app.command``.

    Parameters
    ----------
    *names : str
        Long flags to add (default: every one in the table).
    helps : mapping of str to str, optional
        Help text of a flag for this command, where it differs from the table's.
    """
    chosen = [_FLAG_BY_NAME[n] for n in names] if names else list(ESTIMATOR_FLAGS)
    helps = dict(helps or {})

    def attach(func: _F) -> _F:
        sig = inspect.signature(func)
        kept = [p for p in sig.parameters.values() if p.name != "flags"]
        added = [
            inspect.Parameter(
                f.param,
                inspect.Parameter.KEYWORD_ONLY,
                default=f.option(helps.get(f.name)),
                annotation=f.annotation,
            )
            for f in chosen
        ]

        @functools.wraps(func)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            given = {f.param: kwargs.pop(f.param, None) for f in chosen}
            for f in chosen:  # repeatable flags: a tuple, empty when not given
                if f.annotation == list[str]:
                    given[f.param] = tuple(given[f.param] or ())
            return func(*args, flags=EstimatorFlags(**given), **kwargs)

        wrapper.__signature__ = sig.replace(parameters=[*kept, *added])  # type: ignore[attr-defined]
        notes = {k: v for k, v in func.__annotations__.items() if k != "flags"}
        wrapper.__annotations__ = {**notes, **{f.param: f.annotation for f in chosen}}
        return wrapper  # type: ignore[return-value]

    return attach


def parse_eta(values: list[str], formulation: str) -> dict[str, float]:
    """Turn ``--eta`` values into weights of ``formulation``.

    Parameters
    ----------
    values : list of str
        Each ``NAME=VALUE`` or a bare number (the formulation's main arrival weight:
        ``eta`` for ``paper``, ``eta_phi`` for ``fullspace``/``condensed``).
    formulation : str
        Registered formulation name.

    Raises
    ------
    InvalidParameterError
        On an unknown name, a malformed or non-positive value, a repeated weight, or a
        formulation without weights (the speed-state MHE, ``nonlinear``).
    """
    from mhe_qp.estimators.registry import formulation_info

    info = formulation_info(formulation)
    names = list(info.weight_defaults())
    if values and info.kind != "qp":
        raise InvalidParameterError(
            f"--eta does not apply to formulation {formulation!r} (it has no weights; its "
            f"covariances are the [{info.kind}] table, --set {info.kind}.q_diag=[…]); "
            "--formulation condensed is the φ-form with the η weights"
        )
    out: dict[str, float] = {}
    for raw in values:
        if "=" in raw:
            name, _, text = raw.partition("=")
            name = name.strip().replace("-", "_")
        else:
            name = next((n for n in _PRIMARY_ETA if n in names), "")
            text = raw
            if not name:
                raise InvalidParameterError(
                    f"--eta {raw}: this formulation has no single arrival weight; "
                    f"write NAME=VALUE with NAME one of {', '.join(names)}"
                )
        if name not in names:
            raise InvalidParameterError(
                f"--eta {raw}: unknown weight {name!r}; this formulation takes {', '.join(names)}"
            )
        try:
            value = float(text)
        except ValueError:
            raise InvalidParameterError(f"--eta {raw}: {text!r} is not a number") from None
        if not (math.isfinite(value) and value > 0):
            raise InvalidParameterError(f"--eta {raw}: weights must be positive")
        if name in out:
            raise InvalidParameterError(f"--eta: weight {name!r} given twice")
        out[name] = value
    return out


def resolve_config(
    config_path: Path | None, sets: list[str] | None = None, **options: Any
) -> EstimatorConfig:
    """The configuration a command's options describe (:func:`resolve_config_sourced`'s)."""
    return resolve_config_sourced(config_path, sets, **options)[0]


def resolve_config_sourced(
    config_path: Path | None,
    sets: list[str] | None = None,
    *,
    motor: Path | None = None,
    motor_required: tuple[str, ...] = (),
    flags: EstimatorFlags | None = None,
    ts: float | None = None,
    discretisation: str | None = None,
    float32: bool | None = None,
    weights: dict[str, float] | None = None,
) -> tuple[EstimatorConfig, str]:
    """The configuration a command's options describe, and where its motor came from.

    Returns
    -------
    config : EstimatorConfig
    motor_source : str
        :func:`mhe_qp.cli._assumed.motor_source`: the ``--motor`` file, the estimator file's
        ``[motor]``, ``--set`` keys over them, or the built-in default.

    Raises
    ------
    ConfigError
        On a bad file or override (one line naming the key).
    InvalidParameterError
        On MHE options given with ``--estimator ekf``.
    """
    flags = flags or EstimatorFlags()
    eta = list(flags.eta)
    cfg = load_config(config_path)
    file_motor = config_path is not None and "motor" in cfg.model_fields_set
    # the table's flags onto their fields (--eta: just below, against the final formulation)
    named: dict[str, Any] = {
        f.path: getattr(flags, f.param) for f in ESTIMATOR_FLAGS if f.path != _ETA_PATH
    }
    named.update({"ts": ts, "discretisation": discretisation, "mhe.float32": float32})
    if motor is not None:
        from mhe_qp.model.motor import MotorParams

        named["motor"] = MotorParams.from_toml(motor, required=motor_required).__dict__
    cfg = apply_overrides(cfg, named, source="command line")
    if weights:
        cfg = apply_overrides(cfg, {"mhe.weights": weights}, source="command line")
    set_items = [parse_assignment(s) for s in sets or []]
    kinds = [v for k, v in set_items if k == ["kind"]]
    # against the formulation the --set options leave, applied just below them (with an EKF
    # the check below names --eta instead)
    if eta and (kinds[-1] if kinds else cfg.kind) != "ekf":
        final = [v for k, v in set_items if k == ["mhe", "formulation"]]
        weights_eta = parse_eta(eta, final[-1] if final else cfg.mhe.formulation)
        set_items = [(["mhe", "weights"], weights_eta), *set_items]
    if set_items:
        cfg = apply_overrides(cfg, set_items, source="--set" if sets else "--eta")
    if cfg.kind == "ekf":
        given = {k: getattr(flags, k) for k in _MHE_ONLY}
        given["eta"] = eta or None
        bad = [f"--{k.replace('_', '-')}" for k in _MHE_ONLY if given.get(k) is not None]
        if bad:
            verb = "does" if len(bad) == 1 else "do"
            names = bad[0] if len(bad) == 1 else f"{', '.join(bad[:-1])} and {bad[-1]}"
            raise InvalidParameterError(f"{names} {verb} not apply to --estimator ekf")
    from mhe_qp.cli._assumed import motor_source

    source = motor_source(
        motor_path=motor,
        config_path=config_path,
        config_has_motor=file_motor,
        set_keys=[".".join(k) for k, _ in set_items if k and k[0] == "motor"],
    )
    return cfg, source
