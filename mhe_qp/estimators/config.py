"""One estimator configuration: the only place where an estimator's defaults live.

An *estimator file* is a TOML document of :class:`EstimatorConfig`; every command that builds
an estimator (``estimate``, ``codegen``, ``run``'s scenarios, ``study``) reads one with
``--config FILE``, and single fields are overridden on the command line (named options such as
``--horizon``, or ``--set TABLE.KEY=VALUE`` for any field). ``mhe-qp config show`` prints the
fully resolved configuration, every default written out; feeding it back gives the same
results as the defaults. :func:`mhe_qp.estimators.factory.build_estimator` is the only code that
turns a
configuration into a running estimator.

Layout of an estimator file (units SI; angles and speeds electrical)::

    kind = "mhe"              # "mhe" | "ekf"
    backend = "python"        # "python" | "c" (the generated C, compiled and loaded)
    ts = "auto"               # sample time (s), or "auto": the log's (estimate), the scenario's
                              # (run), 1e-4 s (codegen, compare)
    discretisation = "exact"  # "exact" (ZOH) | "euler" (the paper's eq. 4)

    [mhe]
    formulation = "nonlinear" # a registered formulation (mhe-qp compare lists them)
    horizon = 2               # N, samples in the window minus one
    solver = "auto"           # a solver backend, or "auto": the formulation's default
    float32 = false           # backend "c": single precision
    weights = {}              # the formulation's weights (empty: its defaults)

    [pll]                     # angle output and speed tracking after the MHE
    speed_bandwidth_hz = 40.0 # natural frequency of the type-2 speed PLL (Hz), ζ = 1
    sign_band = 15.0          # |φ̂|, |ω̂| (rad/s) above which sign(ω̂) may correct the branch
    sign_hold_s = 0.005       # time the branch must disagree before it flips (s)
    angle_output = "pll"      # θ̂ from the PLL, the newest MHE state ("mhe"), or a type-3
                              # tracking loop ("type3", no lag in an acceleration)
    type3_bandwidth_hz = 80.0 # its natural frequency (Hz), triple pole, at |φ̂| ≥ …
    type3_full_speed = 200.0  # … this (rad/s); in proportion below, down to …
    type3_min_bandwidth_hz = 25.0  # … this (Hz); it coasts below sign_band

    [arrival]                 # arrival cost of the MHE
    mode = "fixed"            # "fixed" (the formulation's weights) | "kalman" (W = r·P⁻¹)
    q_diag = [1e-6, 1e-6, 1e-4, 1e-4]   # process noise per step over [i_α, i_β, φ1, φ2]
    r_var = 4e-4              # current measurement variance (A²)
    p0_diag = [1e-2, 1e-2, 1e4, 1e4]    # covariance of the first window's prior

    [ekf]                     # the EKF baseline, state [i_α, i_β, ω, θ]
    q_diag = [0.3, 0.3, 500.0, 1e-4]
    r_var = 0.01
    p0_diag = [0.1, 0.1, 200.0, 10.0]
    gate = 0.0                # innovation gate (Mahalanobis distance), 0 = off
    gate_max_skips = 5

    [nonlinear]               # the speed-state MHE (mhe.formulation = "nonlinear"), state
                              # [i_α, i_β, θ, ω] (+ ψ_f, T_L), Gauss–Newton RTI, filtering prior
    q_diag = [0.0003, 0.0003, 1e-08, 0.05] # process noise per step (A², A², rad², (rad/s)²)
    r_var = 0.01              # current measurement variance (A²)
    p0_diag = [0.1, 0.1, 10.0, 200.0]   # covariance after a reset, same order
    flux_state = true         # ψ_f as a fifth, random-walk state
    q_psi = 3e-12             # its process noise per step (Wb²)
    p0_psi = 1e-06            # its initial variance (Wb²): 1 % of 0.1 Wb
    load_state = true         # load torque T_L as the last state, mechanical model for ω
    q_load = 0.001            # its process noise per step ((N·m)²)
    p0_load = 0.25            # its initial variance ((N·m)²)
    iterations = 1            # Gauss–Newton iterations per sample (1 = RTI)
    gate = 4.0                # innovation gate (Mahalanobis distance), 0 = off
    gate_max_skips = 5
    psi_hold_s = 0.05         # ψ_f held at the model's value this long after a reset (s)
    mirror_start_s = 0.05     # the mirror start (θ0 + π, −ω0) runs beside θ0's this long (s) …
    mirror_margin = 23.0      # … or until one start's score leads by this (0 = to the end)
    startup_s = 0.02          # after a reset, this long on the EKF's speed dynamics (s) …
    startup_q_omega = 5.0     # … a random walk of this variance per step ((rad/s)²)

    [inverter_model]          # the inverter's voltage error (mhe_qp.estimators.inverter_model)
    mode = "auto"             # "off" | "fixed" | "estimate" | "auto" (fixed on a log that
                              # declares its voltage commanded when commissioned, else off)
    v_err = 0.0               # error voltage (V), fixed or the prior mean of the estimate
    r_inv = 0.0               # resistive part (Ω), added to the motor's R
    i_smooth = 0.05           # width of the smoothed sign i/√(i² + i_0²) (A)
    q_v_err = 1e-05           # V_err's random walk per phase zero crossing (V²)
    p0_v_err = 1.0            # its variance after a reset (V²)
    commissioned = false      # v_err, r_inv, i_smooth from a commissioning fit (the inverter file)

    [limits]                  # plausibility of a measured sample (mhe_qp.model.bounds)
    i_max = "auto"            # |i_α|, |i_β| above this (A) is refused like a NaN;
                              # "auto": from the motor (mhe_qp.model.bounds.plausible_limits)
    u_max = "auto"            # |u_α|, |u_β| (V), likewise

    [motor]                   # the estimator's model: R (Ω), L (H), psi_f (Wb), pole_pairs,
                              # J (kg·m²), rated_rpm

Every table and key is optional; an unknown key or a wrong type is refused with one line
naming it (:class:`ConfigError`).
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import tomli_w
from pydantic import Field, ValidationError, field_validator

from mhe_qp.errors import MotorFileError
from mhe_qp.estimators.config_base import (
    DEFAULT_DISCRETISATION,
    DEFAULT_TS,
    Auto,
    ConfigError,
    LimitsConfig,
    MheConfig,
    Section,
    list_to_tuple,
    meta,
)
from mhe_qp.estimators.config_ekf import EkfConfig
from mhe_qp.estimators.config_phi import ArrivalConfig, PllConfig
from mhe_qp.estimators.config_speed import NonlinearConfig
from mhe_qp.estimators.inverter_model import InverterModelConfig
from mhe_qp.model.bounds import MAX_TS_S, MIN_TS_S, plausible_limits
from mhe_qp.model.motor import MotorParams

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "DEFAULT_DISCRETISATION",
    "DEFAULT_TS",
    "ArrivalConfig",
    "ConfigError",
    "EkfConfig",
    "EstimatorConfig",
    "LimitsConfig",
    "MheConfig",
    "NonlinearConfig",
    "PllConfig",
    "apply_overrides",
    "format_validation_error",
    "list_to_tuple",
    "load_config",
    "parse_assignment",
]


class EstimatorConfig(Section):
    """A whole estimator: kind, backend, model, the MHE, its angle output, the EKF.

    See the module docstring for the file layout and :mod:`mhe_qp.estimators.factory` for what each
    field becomes.
    """

    kind: Literal["mhe", "ekf"] = Field("mhe", **meta("mhe or ekf.", flag="--estimator", order=1))
    backend: Literal["python", "c"] = Field(
        "python",
        **meta(
            "python or c (compiled); estimate: default c where a C compiler is present and the "
            "estimator has C code, else python (said on stderr).",
            flag=True,
            order=2,
        ),
    )
    ts: Annotated[float, Field(ge=MIN_TS_S, le=MAX_TS_S, allow_inf_nan=False)] | Auto = "auto"
    discretisation: Literal["exact", "euler"] = DEFAULT_DISCRETISATION
    mhe: MheConfig = MheConfig()
    pll: PllConfig = PllConfig()
    arrival: ArrivalConfig = ArrivalConfig()
    ekf: EkfConfig = EkfConfig()
    nonlinear: NonlinearConfig = NonlinearConfig()
    inverter_model: InverterModelConfig = InverterModelConfig()
    limits: LimitsConfig = LimitsConfig()
    motor: MotorParams = MotorParams()

    @field_validator("motor", mode="before")
    @classmethod
    def _motor(cls, v: Any) -> MotorParams:
        if isinstance(v, MotorParams):
            return v
        if not isinstance(v, Mapping):
            raise ValueError(f"must be a table, got {type(v).__name__}")
        try:
            return MotorParams.from_dict(dict(v), source="[motor]")
        except MotorFileError as exc:
            raise ValueError(str(exc).removeprefix("[motor]: ")) from None

    # ------------------------------------------------------------------ resolution
    def resolved_ts(self, fallback: float = DEFAULT_TS) -> float:
        """T_s (s): the configured one, else ``fallback`` (the log's, the scenario's)."""
        return fallback if self.ts == "auto" else float(self.ts)

    def resolved_limits(self) -> tuple[float, float]:
        """(i_max A, u_max V), ``"auto"`` replaced by ``plausible_limits``."""
        m = self.motor
        auto_i, auto_u = plausible_limits(m.R, m.psi_f, m.pole_pairs, m.rated_rpm)
        i_max = auto_i if self.limits.i_max == "auto" else float(self.limits.i_max)
        u_max = auto_u if self.limits.u_max == "auto" else float(self.limits.u_max)
        return i_max, u_max

    def resolved(self) -> EstimatorConfig:
        """The same configuration with the solver and the weights written out.

        ``solver = "auto"`` becomes the formulation's default backend and the weights are
        completed with the formulation's defaults. ``ts`` and ``limits`` keep ``"auto"``:
        they follow the log and the motor (:meth:`resolved_ts`, :meth:`resolved_limits`).

        Raises
        ------
        FormulationNotFoundError, SolverNotFoundError
            On an unknown formulation or solver name.
        InvalidParameterError
            On a weight the formulation does not have.
        """
        from mhe_qp.estimators.registry import formulation_info
        from mhe_qp.solvers import get_backend

        info = formulation_info(self.mhe.formulation)
        weights = info.resolve_weights(self.mhe.weights)
        solver = info.default_solver if self.mhe.solver == "auto" else self.mhe.solver
        get_backend(solver)
        return self.model_copy(
            update={"mhe": self.mhe.model_copy(update={"weights": weights, "solver": solver})}
        )

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict:
        """Plain mapping (TOML-ready: tuples as lists, the motor as a table)."""
        data = self.model_dump(mode="python")
        data["motor"] = self.motor.to_dict()
        return _lists(data)

    def used_sections(self) -> tuple[str, ...]:
        """The tables this estimator reads (``mhe-qp config show`` prints only these).

        The EKF reads ``[ekf]``; the speed-state MHE (``mhe.formulation = "nonlinear"``) reads
        ``[mhe]`` and ``[nonlinear]``; a φ-form formulation reads ``[mhe]``, ``[pll]`` and
        ``[arrival]``. Every estimator reads the top-level keys and the other tables
        (``[limits]``, ``[motor]``, the inverter model). A file without the unused tables loads
        to the same configuration: they take their defaults.
        """
        own = {"ekf": ("ekf",)}.get(self.kind)
        if own is None:
            from mhe_qp.estimators.registry import formulation_info

            nonlinear = formulation_info(self.mhe.formulation).kind == "nonlinear"
            own = ("mhe", "nonlinear") if nonlinear else ("mhe", "pll", "arrival")
        unused = {"mhe", "pll", "arrival", "ekf", "nonlinear"} - set(own)
        return tuple(k for k in type(self).model_fields if k not in unused)

    def to_toml(self, *, used_only: bool = False, omit: tuple[str, ...] = ()) -> str:
        """The configuration as an estimator file.

        ``used_only``: only the tables it reads (:meth:`used_sections`); ``omit``: top-level
        keys left out (they take their defaults, or the command's choice, when read back).
        """
        data = self.to_dict()
        keep = set(self.used_sections()) if used_only else set(data)
        return tomli_w.dumps({k: v for k, v in data.items() if k in keep and k not in omit})

    @classmethod
    def from_dict(cls, data: Mapping, *, source: str = "configuration") -> EstimatorConfig:
        """Validate a mapping (as read from TOML).

        Raises
        ------
        ConfigError
            One line naming ``source``, the table and the key.
        """
        try:
            return cls.model_validate(dict(data))
        except ValidationError as exc:
            raise ConfigError(format_validation_error(exc, source)) from None

    @classmethod
    def from_toml(cls, path: str | Path) -> EstimatorConfig:
        """Load an estimator file (``-`` or ``/dev/stdin`` read standard input).

        Raises
        ------
        ConfigError
            If the file cannot be read, is not TOML, or is invalid.
        """
        p = Path(path)
        try:
            text = sys.stdin.read() if str(path) == "-" else p.read_text(encoding="utf-8")
            if str(path) in STDIN_NAMES:  # standard input cannot be read twice: keep its text
                _STDIN_TEXT[0] = text
        except OSError as exc:
            raise ConfigError(f"{p}: cannot read estimator file ({exc.strerror})") from None
        except UnicodeDecodeError:
            raise ConfigError(f"{p}: estimator file is not UTF-8 text") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{p}: invalid TOML ({exc})") from None
        return cls.from_dict(data, source=str(p))


#: The names under which an estimator file is read from standard input.
STDIN_NAMES = ("-", "/dev/stdin")
_STDIN_TEXT: list[str | None] = [None]


def stdin_config_text() -> str | None:
    """The text of the estimator file read from standard input in this process, if any."""
    return _STDIN_TEXT[0]


def _lists(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _lists(x) for k, x in v.items()}
    if isinstance(v, (tuple, list)):
        return [_lists(x) for x in v]
    return v


def format_validation_error(exc: ValidationError, source: str) -> str:
    """One line from a pydantic error: ``source: [table] key: message`` (+ how many more)."""
    errs = exc.errors()
    e = errs[0]
    loc: list[str] = []
    for x in e["loc"]:
        if isinstance(x, int) and loc:
            loc[-1] += f"[{x}]"  # an array entry: q_diag[3]
        elif not str(x).startswith(("literal[", "constrained-")) and x != "float":
            loc.append(str(x))  # (pydantic's union-branch tags dropped)
    if len(loc) >= 2:
        where = f"[{'.'.join(loc[:-1])}] {loc[-1]}"
    elif loc:
        where = loc[0]
    else:
        where = "top level"
    msg = e["msg"]
    if e["type"] == "extra_forbidden":
        msg = "unknown key"
    elif e["type"] == "value_error":  # our own validators' messages name the value already
        msg = msg.removeprefix("Value error, ")
    elif "input" in e and e["type"] not in ("missing",):
        msg = f"{msg}, got {e['input']!r}"
    more = f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""
    return f"{source}: {where}: {msg}{more}"


def load_config(path: str | Path | None) -> EstimatorConfig:
    """The estimator file at ``path``, or the defaults when ``path`` is None."""
    return EstimatorConfig() if path is None else EstimatorConfig.from_toml(path)


def parse_assignment(text: str) -> tuple[list[str], Any]:
    """``TABLE.KEY=VALUE`` → (path, value); VALUE is TOML (``2``, ``[1, 2]``) or a bare word.

    Raises
    ------
    ConfigError
        If there is no ``=`` or no key.
    """
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set {text!r}: write TABLE.KEY=VALUE, e.g. pll.angle_output=mhe")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word: a string
    return key.split("."), value


def apply_overrides(
    config: EstimatorConfig,
    overrides: Mapping[str, Any] | Iterable[tuple[list[str] | str, Any]],
    *,
    source: str = "command line",
) -> EstimatorConfig:
    """A copy of ``config`` with fields replaced, validated like a file.

    Parameters
    ----------
    config : EstimatorConfig
    overrides : mapping or iterable of (path, value)
        Dotted paths (``"mhe.horizon"``) or key lists; a value of None is skipped.
    source : str
        Where the overrides come from, for error messages.

    A changed ``mhe.formulation`` resets ``mhe.solver`` to ``"auto"`` (unless the same overrides
    set it) and ``mhe.weights`` to the new formulation's defaults plus the weights the same
    overrides give. A table value (``motor = {R = 0.5}``, ``mhe.weights = {eta = 1}``) merges
    into the table it replaces, key by key.

    Raises
    ------
    ConfigError
        On an unknown key or an invalid value.
    """
    items = overrides.items() if isinstance(overrides, Mapping) else overrides
    items = [
        (path.split(".") if isinstance(path, str) else list(path), value)
        for path, value in items
        if value is not None
    ]
    data = config.model_dump(mode="python")
    data["motor"] = dict(config.motor.__dict__)
    given = {tuple(keys) for keys, _ in items}
    new_form = [v for keys, v in items if keys == ["mhe", "formulation"]]
    if new_form and new_form[-1] != config.mhe.formulation:
        # the solver and the weights of the old formulation do not fit the new one: back to
        # "auto" and the new one's defaults, plus what these overrides set
        if ("mhe", "solver") not in given:
            data["mhe"]["solver"] = "auto"
        data["mhe"]["weights"] = {}  # weights given with the new formulation are merged below
    for keys, value in items:
        node = data
        for k in keys[:-1]:
            nxt = node.get(k)
            if not isinstance(nxt, dict):
                raise ConfigError(f"{source}: {'.'.join(keys)}: {k!r} is not a table")
            node = nxt
        if isinstance(value, Mapping) and isinstance(node.get(keys[-1]), dict):
            # a table merges key by key: --set 'motor={R=0.5}' keeps the motor's other values
            node[keys[-1]] = {**node[keys[-1]], **value}
        else:
            node[keys[-1]] = value
    return EstimatorConfig.from_dict(data, source=source)
