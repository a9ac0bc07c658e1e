"""Drive scenarios: TOML files (one per paper experiment), their runner, outputs and studies.

A scenario file has these tables (unknown keys anywhere raise :class:`ScenarioError`)::

    name = "fig3"                       # optional, default: the file stem
    description = "..."
    [motor]      # the simulated motor, MotorParams keys (default: the paper's motor)
    [mismatch]   # factors r, l, psi_f on R, L, ψ_f of the estimators' and controller's model
    [drive]      # DriveConfig fields: ts, duration, speed_profile = [[t, rpm], ...],
                 # load_profile = [[t, N·m], ...], current_controller = "pi"|"mpc", mpc_mode,
                 # noise_std, adc_lsb, delay, dead_time, v_dc, startup = "vf"|"none", switch_rpm, …
                 # inverter = "average"|"switching", with [drive.switching] and
                 # [drive.firmware] tables (mhe_qp.drive.inverter_params)
    [run]        # closing = "<estimator name>"|"true"; mode = "single"|"each"
                 #   ("each": one run per estimator, each closing the loop in turn)
    [metrics]    # window = [t0, t1] (s): the steady part the error statistics cover
    [[estimators]]   # name, optionally config = "estimator.toml" (relative to the scenario),
                 # and any estimator-configuration field (mhe_qp.estimators.config), e.g.
                 #   kind = "mhe", backend = "c", mhe.horizon = 2 (the default speed-state MHE);
                 #   mhe.formulation = "condensed", pll.speed_bandwidth_hz = 80.0,
                 #   mhe.weights = { eta_phi = 1e-3 } (the paper's φ-form);
                 #   kind = "ekf", ekf.q_diag = [...]
                 # the estimators' motor is the scenario's [motor] with its [mismatch]

The file is validated by schema types (pydantic, as the estimator configuration): unknown keys,
wrong types and out-of-range values are refused with one line naming the table and key
(:class:`~mhe_qp.errors.ScenarioError`). Every estimator is built by
:func:`mhe_qp.estimators.factory.build_estimator`. ``name`` becomes the stem of the output files,
so it
must be a plain file name (letters, digits, ``_``, ``-``, ``.``).
"""

from __future__ import annotations

import json
import math
import re
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

from mhe_qp.drive.metrics import estimator_metrics, theta_error_deg
from mhe_qp.drive.salient_drive import simulate_any_drive as _simulate
from mhe_qp.drive.sim import TRUE_ANGLE, DriveConfig, DriveResult, model_with_mismatch
from mhe_qp.errors import MheQpError, MotorFileError, ScenarioError
from mhe_qp.estimators.config import (
    EstimatorConfig,
    apply_overrides,
    format_validation_error,
    list_to_tuple,
)
from mhe_qp.estimators.factory import build_estimator as _build
from mhe_qp.logio.atomic import atomic_write, write_text
from mhe_qp.model.motor import MotorParams

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "EstimatorSpec",
    "Scenario",
    "ScenarioOutcome",
    "available_scenarios",
    "build_estimator",
    "load_scenario",
    "parse_scenario",
    "plot_result",
    "result_figure",
    "run_scenario",
    "theta_error_limit",
    "write_outputs",
]

_DRIVE_KEYS = {f.name for f in fields(DriveConfig)} - {"motor", "model"}
#: A scenario name is a file stem: no separators, no "..", no leading dot.
_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$"


@dataclass(frozen=True)
class EstimatorSpec:
    """One ``[[estimators]]`` entry: a name and an estimator configuration.

    Attributes
    ----------
    name : str
        Unique name (used in traces, plots and the metrics JSON).
    config : EstimatorConfig
        The estimator (its motor is replaced by the scenario's model when it is built).
    """

    name: str
    config: EstimatorConfig = field(default_factory=EstimatorConfig)

    @classmethod
    def of(cls, name: str, overrides: Mapping[str, object] | None = None) -> EstimatorSpec:
        """A spec from dotted overrides of the defaults (``{"mhe.horizon": 10}``)."""
        return cls(name, apply_overrides(EstimatorConfig(), overrides or {}, source=name))

    @property
    def kind(self) -> str:
        """``"mhe"`` or ``"ekf"``."""
        return self.config.kind

    @property
    def backend(self) -> str:
        """``"python"`` or ``"c"``."""
        return self.config.backend


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario (see the module docstring for the file layout)."""

    name: str
    description: str
    config: DriveConfig
    estimators: tuple[EstimatorSpec, ...]
    closing: str
    mode: str
    window: tuple[float, float]
    source: str


def build_estimator(spec: EstimatorSpec, model: MotorParams, ts: float) -> object:
    """Build one estimator of a scenario (through ``build_estimator``).

    Parameters
    ----------
    spec : EstimatorSpec
    model : MotorParams
        The estimators' motor model (the scenario's motor with its mismatch).
    ts : float
        The drive's sample time (s).

    Raises
    ------
    ScenarioError
        If the estimator's configuration sets a T_s other than the drive's.
    MheQpError
        From the factory (unknown names, options that do not apply, no compiler …).
    """
    cfg = spec.config
    if cfg.ts != "auto" and float(cfg.ts) != ts:
        raise ScenarioError(
            f"estimator {spec.name!r}: ts = {cfg.ts} differs from the drive's ts = {ts}; "
            'leave it "auto"'
        )
    try:
        return _build(cfg.model_copy(update={"motor": model}), ts=ts)
    except MheQpError as exc:
        raise type(exc)(f"estimator {spec.name!r}: {exc}") from None


# ---------------------------------------------------------------------------- schema
class _Table(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)


class _Mismatch(_Table):
    """Factors on the estimators' and controller's R, L, ψ_f (1 = exact model)."""

    r: float = Field(1.0, gt=0.0, le=100.0, allow_inf_nan=False)
    l: float = Field(1.0, gt=0.0, le=100.0, allow_inf_nan=False)
    psi_f: float = Field(1.0, gt=0.0, le=100.0, allow_inf_nan=False)


class _Run(_Table):
    closing: str = TRUE_ANGLE
    mode: str = Field("single", pattern="^(single|each)$")


class _Metrics(_Table):
    window: Annotated[tuple[float, float], BeforeValidator(list_to_tuple)] | None = None


class _ScenarioFile(_Table):
    name: str | None = Field(None, pattern=_NAME_PATTERN)
    description: str = ""
    motor: dict = Field(default_factory=dict)
    mismatch: _Mismatch = _Mismatch()
    drive: dict = Field(default_factory=dict)
    run: _Run = _Run()
    metrics: _Metrics = _Metrics()
    estimators: list[dict] = Field(default_factory=list)


def _lists_to_tuples(v: object) -> object:
    if isinstance(v, dict):
        return {k: _lists_to_tuples(x) for k, x in v.items()}
    if isinstance(v, list):
        return tuple(_lists_to_tuples(x) for x in v)
    return v


def _parse_estimator(source: str, i: int, e: Mapping) -> EstimatorSpec:
    e = dict(e)
    name = e.pop("name", f"{e.get('kind', 'mhe')}{i}")
    if not isinstance(name, str) or not name or name == TRUE_ANGLE:
        raise ScenarioError(
            f"{source}: [[estimators]] entry {i}: name must be a non-empty string other than "
            f"{TRUE_ANGLE!r}, got {name!r}"
        )
    if "motor" in e:
        raise ScenarioError(
            f"{source}: estimator {name!r}: motor: unknown key (the estimators' motor is the "
            "scenario's [motor] with its [mismatch])"
        )
    where = f"{source} estimator {name!r}"
    base = EstimatorConfig()
    path = e.pop("config", None)
    if path is not None:
        if not isinstance(path, str):
            raise ScenarioError(f"{where}: config must be a path string, got {path!r}")
        p = Path(path)
        if not p.is_absolute():
            p = Path(source).parent / p
        base = EstimatorConfig.from_toml(p)
        if base.motor != MotorParams():
            raise ScenarioError(
                f"{where}: {p} has a [motor] other than the default; the estimators' motor is "
                "the scenario's [motor] with its [mismatch] (remove it from the file)"
            )
    flat = []

    def walk(prefix: list[str], d: Mapping) -> None:
        for k, v in d.items():
            if isinstance(v, dict) and k not in ("weights", "motor"):
                walk([*prefix, k], v)
            else:
                flat.append(([*prefix, k], v))

    walk([], e)
    try:
        cfg = apply_overrides(base, flat, source=where)
    except MheQpError as exc:
        raise ScenarioError(str(exc)) from None
    return EstimatorSpec(name, cfg)


def parse_scenario(data: Mapping, source: str = "scenario") -> Scenario:
    """Build a :class:`Scenario` from a parsed TOML mapping.

    Raises
    ------
    ScenarioError
        On unknown keys, wrong types, out-of-range values, duplicate estimator names, an
        unknown closing estimator, or invalid drive settings (the message names the file,
        the table and the key).
    """
    try:
        top = _ScenarioFile.model_validate(dict(data))
    except ValidationError as exc:
        raise ScenarioError(format_validation_error(exc, source)) from None
    try:
        motor = MotorParams.from_dict(top.motor, source=f"{source} [motor]")
    except MotorFileError as exc:
        raise ScenarioError(str(exc)) from None
    bad = sorted(set(top.drive) - _DRIVE_KEYS)
    if bad:
        raise ScenarioError(
            f"{source}: [drive] {', '.join(bad)}: unknown key(s); known keys are "
            f"{', '.join(sorted(_DRIVE_KEYS))}"
        )
    mism = top.mismatch
    try:
        exact = (mism.r, mism.l, mism.psi_f) == (1.0, 1.0, 1.0)
        model = None if exact else model_with_mismatch(motor, mism.r, mism.l, mism.psi_f)
        config = DriveConfig(motor=motor, model=model, **_lists_to_tuples(top.drive))
    except (MheQpError, TypeError, ValueError) as exc:
        raise ScenarioError(f"{source}: [drive]: {exc}") from None
    ests = tuple(_parse_estimator(source, i, e) for i, e in enumerate(top.estimators))
    names = [e.name for e in ests]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ScenarioError(f"{source}: duplicate estimator name(s) {', '.join(dup)}")
    closing, mode = top.run.closing, top.run.mode
    if mode == "single" and closing != TRUE_ANGLE and closing not in names:
        raise ScenarioError(
            f"{source}: [run] closing = {closing!r} is neither {TRUE_ANGLE!r} nor an estimator "
            f"({', '.join(names) or 'none defined'})"
        )
    dur = config.duration
    t0, t1 = top.metrics.window if top.metrics.window is not None else (0.6 * dur, dur)
    if not (math.isfinite(t0) and math.isfinite(t1) and 0.0 <= t0 < t1 <= dur):
        raise ScenarioError(
            f"{source}: [metrics] window: needs 0 <= t0 < t1 <= duration = {dur:g} s, "
            f"got {[t0, t1]}"
        )
    name = top.name if top.name is not None else Path(source).stem
    if not re.match(_NAME_PATTERN, name) or ".." in name:
        raise ScenarioError(
            f"{source}: name {name!r} is not a plain file name (letters, digits, _ - .); "
            'set name = "..."'
        )
    return Scenario(name, top.description, config, ests, closing, mode, (t0, t1), source)


def available_scenarios() -> list[str]:
    """Names of the scenario files shipped in the ``scenarios`` package."""
    return sorted(
        p.name[:-5]
        for p in resources.files("mhe_qp.scenarios").iterdir()
        if p.name.endswith(".toml")
    )


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Load a scenario from a TOML path, or a shipped one by name (``"fig3"``).

    Raises
    ------
    ScenarioError
        If the file does not exist, is not valid TOML, or is invalid (see :func:`parse_scenario`).
    """
    p = Path(path_or_name)
    if not p.exists() and p.suffix == "" and str(path_or_name) in available_scenarios():
        p = Path(str(resources.files("mhe_qp.scenarios") / f"{path_or_name}.toml"))
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(
            f"{p}: cannot read scenario ({exc.strerror}); shipped scenarios: "
            f"{', '.join(available_scenarios())}"
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: invalid TOML ({exc})") from None
    return parse_scenario(data, str(p))


# ---------------------------------------------------------------------------- running
@dataclass
class ScenarioOutcome:
    """The runs of one scenario and their metrics (the JSON document)."""

    scenario: Scenario
    results: list[DriveResult]
    metrics: dict


def run_scenario(
    scenario: Scenario, progress: Callable[[float], None] | None = None
) -> ScenarioOutcome:
    """Simulate a scenario and compute its metrics.

    Parameters
    ----------
    scenario : Scenario
        The parsed scenario.
    progress : callable, optional
        Called with the completed fraction (0 … 1) of the whole scenario.

    Returns
    -------
    ScenarioOutcome
        ``metrics`` has the layout ``{"scenario", "window_s", "mode", "runs", "estimators":
        {name: {"theta_err_deg": {mean, rms, max}, "speed_err_rpm": {rms}, "lost_control",
        "lowest_stable_rpm", "closed_loop", "step_us", ...}}}``.
    """
    cfg = scenario.config
    model = cfg.controller_model
    if scenario.mode == "each":
        closings = [e.name for e in scenario.estimators]
    else:
        closings = [scenario.closing]
    results, per_est, runs = [], {}, []
    for j, closing in enumerate(closings):
        ests = {e.name: build_estimator(e, model, cfg.ts) for e in scenario.estimators}

        def prog(f: float, j: int = j) -> None:
            if progress is not None:
                progress((j + f) / len(closings))

        r = _simulate(cfg, ests, closing, progress=prog)
        results.append(r)
        runs.append(
            {
                "closing": closing,
                "switch_time_s": r.switch_time,
                "lost_time_s": r.lost_time,
                "wall_s": r.wall_s,
                "real_time_factor": r.real_time_factor(),
            }
        )
        for e in scenario.estimators:
            if scenario.mode == "each" and e.name != closing:
                continue
            m = estimator_metrics(r, e.name, scenario.window)
            m["closing"] = closing
            per_est[e.name] = m
    metrics = {
        "scenario": scenario.name,
        "description": scenario.description,
        "mode": scenario.mode,
        "window_s": list(scenario.window),
        "window_note": "error statistics over window_s (the steady part, after transients)",
        "runs": runs,
        "estimators": per_est,
    }
    return ScenarioOutcome(scenario, results, metrics)


def save_traces(result: DriveResult, path: Path) -> None:
    """Write a run's traces to an NPZ file (SI units; estimator arrays prefixed by name)."""
    arrays = {
        "t": result.t,
        "theta": result.theta,
        "omega": result.omega,
        "rpm": result.rpm,
        "rpm_ref": result.rpm_ref,
        "i_ab": result.i_ab,
        "i_meas": result.i_meas,
        "i_dq": result.i_dq,
        "u_ab": result.u_ab,
        "torque": result.torque,
        "load": result.load,
    }
    if result.switching is not None:  # the switching inverter's duties and exact voltage
        sw = result.switching
        arrays.update(d_abc=sw.d_abc, i_abc=sw.i_abc, u_true=sw.u_true, v_dc=sw.v_dc)
    for nm, e in result.estimates.items():
        arrays[f"{nm}__theta"] = e.theta
        arrays[f"{nm}__omega"] = e.omega
        arrays[f"{nm}__status"] = e.status
        arrays[f"{nm}__step_ns"] = e.step_ns
    atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


#: Estimator traces take these colours in order; the current traces take others (and the
#: truth is black), so no two traces of one panel share a colour.
_ESTIMATOR_COLOURS = (
    "tab:blue", "tab:orange", "tab:green", "tab:red", "tab:pink", "tab:olive", "tab:cyan",
    "tab:gray",
)  # fmt: skip
_CURRENT_COLOURS = ("tab:purple", "tab:brown")


def theta_error_limit(result: DriveResult, window: tuple[float, float] | None) -> float | None:
    """Half-range (el. deg) of the θ-error axis: 1.2 × the largest |error| inside ``window``.

    None when there is no window, no estimator, or no finite error inside it (the axis then
    keeps matplotlib's limits, capped at ±45°).
    """
    if window is None or not result.estimates:
        return None
    sel = (result.t >= window[0]) & (result.t <= window[1])
    peak = 0.0
    for nm in result.estimates:
        e = np.abs(theta_error_deg(result, nm)[sel])
        e = e[np.isfinite(e)]
        if e.size:
            peak = max(peak, float(e.max()))
    return 1.2 * peak if peak > 0 else None


def plot_result(
    result: DriveResult, path: Path, title: str, window: tuple[float, float] | None = None
) -> None:
    """PNG laid out like the paper's figures: speed, position, position error, currents.

    Parameters
    ----------
    result : DriveResult
    path : Path
        PNG to write.
    title : str
        Scenario name.
    window : (t0, t1), optional
        The metrics window (s): shaded on every panel, and the θ-error axis is scaled to the
        errors inside it (symmetric, 1.2 × the largest |error| of all estimators there), so
        start-up transients do not hide the steady differences.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = result_figure(result, title, window)
    try:
        atomic_write(path, lambda f: fig.savefig(f, dpi=110, format="png"))
    finally:
        plt.close(fig)


def result_figure(result: DriveResult, title: str, window: tuple[float, float] | None = None):
    """The matplotlib figure of :func:`plot_result` (the caller closes it)."""
    import matplotlib.pyplot as plt

    p = result.config.motor.pole_pairs
    fig, ax = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    t = result.t
    ax[0].plot(t, result.rpm_ref, "--", color="0.5", lw=1, label="reference")
    ax[0].plot(t, result.rpm, "k", lw=1.2, label="true")
    ax[1].plot(t, result.theta, "k", lw=1.2, label="true")
    for j, (nm, e) in enumerate(result.estimates.items()):
        c = _ESTIMATOR_COLOURS[j % len(_ESTIMATOR_COLOURS)]
        ax[0].plot(t, e.omega / p * 60 / (2 * math.pi), lw=0.8, color=c, label=nm)
        ax[1].plot(t, e.theta, lw=0.8, color=c, label=nm)
        ax[2].plot(t, theta_error_deg(result, nm), lw=0.8, color=c, label=nm)
    ax[3].plot(t, result.i_ab[:, 0], lw=0.8, color=_CURRENT_COLOURS[0], label="i_α")
    ax[3].plot(t, result.i_ab[:, 1], lw=0.8, color=_CURRENT_COLOURS[1], label="i_β")
    ax[3].plot(t, result.i_dq[:, 1], "k", lw=0.8, label="i_q")
    ax[0].set_ylabel("speed (rpm)")
    ax[1].set_ylabel("θ_e (rad)")
    ax[2].set_ylabel("θ error (el. deg)")
    ax[3].set_ylabel("current (A)")
    ax[3].set_xlabel("t (s)")
    half = theta_error_limit(result, window)
    if half is not None:
        ax[2].set_ylim(-half, half)
        ax[2].set_title(
            f"θ error, axis scaled to the metrics window (±{half:.3g}°); "
            "earlier transients may run off the scale",
            fontsize=8,
        )
    else:
        lim = ax[2].get_ylim()
        ax[2].set_ylim(max(lim[0], -45), min(lim[1], 45))
    for k, a in enumerate(ax):
        if window is not None:
            a.axvspan(*window, color="0.85", alpha=0.5, lw=0, zorder=0,
                      label="metrics window" if k == 0 else None)  # fmt: skip
        a.grid(alpha=0.3)
        a.legend(loc="upper right", fontsize=7)
    closing = result.closing if result.closing != TRUE_ANGLE else "true angle"
    ax[0].set_title(f"{title}: loop closed by {closing}")
    fig.tight_layout()
    return fig


def write_outputs(
    outcome: ScenarioOutcome, out_dir: Path | None, json_path: Path | None
) -> list[Path]:
    """Write traces (NPZ), plots (PNG) and metrics (JSON); return the written paths."""
    written = []
    name = outcome.scenario.name
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        for r in outcome.results:
            stem = f"{name}_{r.closing}"
            save_traces(r, out_dir / f"{stem}.npz")
            plot_result(r, out_dir / f"{stem}.png", name, outcome.scenario.window)
            written += [out_dir / f"{stem}.npz", out_dir / f"{stem}.png"]
        if json_path is None:
            json_path = out_dir / f"{name}_metrics.json"
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        write_text(json_path, json.dumps(outcome.metrics, indent=2) + "\n")
        written.append(json_path)
    return written
