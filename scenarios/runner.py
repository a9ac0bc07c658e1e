"""Drive scenarios: TOML files (one per paper experiment), their runner, outputs and studies.

A scenario file has these tables (unknown keys anywhere raise :class:`ScenarioError`)::

    name = "fig3"                       # optional, default: the file stem
    description = "..."
    [motor]      # the simulated motor, MotorParams keys (default: the paper's motor)
    [mismatch]   # factors r, l, psi_f on R, L, ψ_f of the estimators' and controller's model
    [drive]      # DriveConfig fields: ts, duration, speed_profile = [[t, rpm], ...],
                 # load_profile = [[t, N·m], ...], current_controller = "pi"|"mpc", mpc_mode,
                 # noise_std, adc_lsb, delay, dead_time, v_dc, startup = "vf"|"none", switch_rpm, …
    [run]        # closing = "<estimator name>"|"true"; mode = "single"|"each"
                 #   ("each": one run per estimator, each closing the loop in turn)
    [metrics]    # window = [t0, t1] (s): the steady part the error statistics cover
    [[estimators]]   # name, kind = "mhe"|"ekf", and the kind's options:
                 # mhe: formulation, solver, horizon, backend = "python"|"c", discretisation,
                 #      speed_bandwidth_hz, angle_output (pll|mhe), float32 (C only),
                 #      [estimators.weights]
                 # ekf: q_diag, r_var, p0_diag, discretisation

The estimators are built by factories registered in :data:`ESTIMATOR_FACTORIES` under
``"<kind>/<backend>"`` (``"mhe/python"``, ``"mhe/c"``, ``"ekf/python"``), so a compiled backend
plugs in with :func:`register_estimator_factory`.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path

import numpy as np

from formulations import get_builder
from mhe_qp.drive.metrics import estimator_metrics, theta_error_deg
from mhe_qp.drive.sim import TRUE_ANGLE, DriveConfig, DriveResult, model_with_mismatch
from mhe_qp.drive.sim import simulate_drive as _simulate
from mhe_qp.ekf import DEFAULT_P0_DIAG, DEFAULT_Q_DIAG, DEFAULT_R_VAR, Ekf
from mhe_qp.errors import EstimatorBackendError, MheQpError, MotorFileError, ScenarioError
from mhe_qp.estimator import DEFAULT_ANGLE_OUTPUT, DEFAULT_SPEED_BANDWIDTH_HZ, MheEstimator
from mhe_qp.motor import MotorParams

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "ESTIMATOR_FACTORIES",
    "EstimatorSpec",
    "Scenario",
    "ScenarioOutcome",
    "available_scenarios",
    "build_estimator",
    "load_scenario",
    "parse_scenario",
    "plot_result",
    "register_estimator_factory",
    "result_figure",
    "run_scenario",
    "theta_error_limit",
    "write_outputs",
]

_TOP_KEYS = {"name", "description", "motor", "mismatch", "drive", "run", "metrics", "estimators"}
_DRIVE_KEYS = {f.name for f in fields(DriveConfig)} - {"motor", "model"}
_MHE_KEYS = {
    "name",
    "kind",
    "formulation",
    "solver",
    "horizon",
    "backend",
    "discretisation",
    "speed_bandwidth_hz",
    "angle_output",
    "weights",
    "float32",
}
_EKF_KEYS = {"name", "kind", "backend", "q_diag", "r_var", "p0_diag", "discretisation"}


@dataclass(frozen=True)
class EstimatorSpec:
    """One ``[[estimators]]`` entry.

    Attributes
    ----------
    name : str
        Unique name (used in traces, plots and the metrics JSON).
    kind : str
        ``"mhe"`` or ``"ekf"``.
    backend : str
        ``"python"`` or ``"c"``.
    options : dict
        The remaining keys of the entry.
    """

    name: str
    kind: str
    backend: str
    options: dict = field(default_factory=dict)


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


Factory = Callable[[EstimatorSpec, MotorParams, float], object]


def _mhe_python(spec: EstimatorSpec, model: MotorParams, ts: float) -> object:
    o = spec.options
    return MheEstimator(
        get_builder(o.get("formulation", "condensed")),
        o.get("solver", "condensed-chol"),
        o.get("horizon", 2),
        model,
        ts,
        dict(o.get("weights", {})),
        o.get("discretisation", "exact"),
        speed_bandwidth_hz=o.get("speed_bandwidth_hz", DEFAULT_SPEED_BANDWIDTH_HZ),
        angle_output=o.get("angle_output", DEFAULT_ANGLE_OUTPUT),
    )


def _mhe_c(spec: EstimatorSpec, model: MotorParams, ts: float) -> object:
    # the compiled estimator of issue 3 (mhe_qp.codegen.binding), imported lazily
    try:
        from mhe_qp.codegen.binding import make_c_estimator
    except ImportError as exc:
        raise EstimatorBackendError(
            f"estimator {spec.name!r}: the C MHE backend is not available ({exc}); "
            'use backend = "python"'
        ) from None
    o = spec.options
    return make_c_estimator(
        get_builder(o.get("formulation", "condensed")),
        o.get("horizon", 2),
        model,
        ts,
        dict(o.get("weights", {})),
        o.get("discretisation", "exact"),
        bool(o.get("float32", False)),
        speed_bandwidth_hz=o.get("speed_bandwidth_hz", DEFAULT_SPEED_BANDWIDTH_HZ),
        angle_output=o.get("angle_output", DEFAULT_ANGLE_OUTPUT),
    )


def _ekf_python(spec: EstimatorSpec, model: MotorParams, ts: float) -> object:
    o = spec.options
    return Ekf(
        model,
        ts,
        q_diag=o.get("q_diag", DEFAULT_Q_DIAG),
        r_var=o.get("r_var", DEFAULT_R_VAR),
        p0_diag=o.get("p0_diag", DEFAULT_P0_DIAG),
        discretisation=o.get("discretisation", "exact"),
    )


#: Estimator factories by ``"<kind>/<backend>"``.
ESTIMATOR_FACTORIES: dict[str, Factory] = {
    "mhe/python": _mhe_python,
    "mhe/c": _mhe_c,
    "ekf/python": _ekf_python,
}


def register_estimator_factory(key: str, factory: Factory) -> None:
    """Register (or replace) the factory of ``"<kind>/<backend>"``.

    Parameters
    ----------
    key : str
        E.g. ``"mhe/c"``.
    factory : callable
        ``factory(spec, model, ts) -> Estimator`` with ``model`` the estimator's motor model
        (mismatch applied) and ``ts`` the sample time (s).
    """
    ESTIMATOR_FACTORIES[key] = factory


def build_estimator(spec: EstimatorSpec, model: MotorParams, ts: float) -> object:
    """Build one estimator from its spec.

    Raises
    ------
    ScenarioError
        If no factory exists for the spec's kind and backend.
    EstimatorBackendError
        If the backend exists but cannot run here.
    """
    key = f"{spec.kind}/{spec.backend}"
    try:
        factory = ESTIMATOR_FACTORIES[key]
    except KeyError:
        raise ScenarioError(
            f"estimator {spec.name!r}: no {spec.backend!r} backend for kind {spec.kind!r}; "
            f"available: {', '.join(ESTIMATOR_FACTORIES)}"
        ) from None
    try:
        return factory(spec, model, ts)
    except TypeError as exc:
        raise ScenarioError(f"estimator {spec.name!r}: {exc}") from None


# ---------------------------------------------------------------------------- parsing
def _unknown(source: str, where: str, data: Mapping, known: set[str]) -> None:
    bad = sorted(set(data) - known)
    if bad:
        raise ScenarioError(
            f"{source}: unknown key(s) {', '.join(map(repr, bad))} in {where}; "
            f"known keys are {', '.join(sorted(known))}"
        )


def _table(source: str, data: Mapping, key: str) -> dict:
    v = data.get(key, {})
    if not isinstance(v, dict):
        raise ScenarioError(f"{source}: [{key}] must be a table, got {type(v).__name__}")
    return v


def _parse_estimator(source: str, i: int, e: object) -> EstimatorSpec:
    if not isinstance(e, dict):
        raise ScenarioError(f"{source}: [[estimators]] entry {i} must be a table")
    kind = e.get("kind")
    if kind not in ("mhe", "ekf"):
        raise ScenarioError(
            f"{source}: [[estimators]] entry {i}: kind must be 'mhe' or 'ekf', got {kind!r}"
        )
    name = e.get("name", f"{kind}{i}")
    if not isinstance(name, str) or not name or name == TRUE_ANGLE:
        raise ScenarioError(
            f"{source}: [[estimators]] entry {i}: name must be a non-empty string other than "
            f"{TRUE_ANGLE!r}, got {name!r}"
        )
    _unknown(source, f"estimator {name!r}", e, _MHE_KEYS if kind == "mhe" else _EKF_KEYS)
    backend = e.get("backend", "python")
    if backend not in ("python", "c"):
        raise ScenarioError(
            f"{source}: estimator {name!r}: backend must be 'python' or 'c', got {backend!r}"
        )
    opts = {k: v for k, v in e.items() if k not in ("name", "kind", "backend")}
    if "weights" in opts and not isinstance(opts["weights"], dict):
        raise ScenarioError(f"{source}: estimator {name!r}: weights must be a table")
    return EstimatorSpec(name, kind, backend, opts)


def parse_scenario(data: Mapping, source: str = "scenario") -> Scenario:
    """Build a :class:`Scenario` from a parsed TOML mapping.

    Raises
    ------
    ScenarioError
        On unknown keys, wrong types, duplicate estimator names, an unknown closing
        estimator, or invalid drive settings (the message names the file and the key).
    """
    _unknown(source, "the top level", data, _TOP_KEYS)
    try:
        motor = MotorParams.from_dict(_table(source, data, "motor"), source=f"{source} [motor]")
    except MotorFileError as exc:
        raise ScenarioError(str(exc)) from None
    mism = _table(source, data, "mismatch")
    _unknown(source, "[mismatch]", mism, {"r", "l", "psi_f"})
    drive = dict(_table(source, data, "drive"))
    _unknown(source, "[drive]", drive, _DRIVE_KEYS)
    try:
        factors = {k: float(v) for k, v in mism.items()}
        if any(not (math.isfinite(v) and v > 0) for v in factors.values()):
            raise ValueError("factors must be positive")
        model = model_with_mismatch(motor, **factors) if factors else None
        config = DriveConfig(motor=motor, model=model, **drive)
    except (MheQpError, TypeError, ValueError) as exc:
        raise ScenarioError(f"{source}: invalid [drive] or [mismatch]: {exc}") from None
    ests = tuple(_parse_estimator(source, i, e) for i, e in enumerate(data.get("estimators", [])))
    names = [e.name for e in ests]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ScenarioError(f"{source}: duplicate estimator name(s) {', '.join(dup)}")
    run = _table(source, data, "run")
    _unknown(source, "[run]", run, {"closing", "mode"})
    closing = run.get("closing", TRUE_ANGLE)
    mode = run.get("mode", "single")
    if mode not in ("single", "each"):
        raise ScenarioError(f"{source}: [run] mode must be 'single' or 'each', got {mode!r}")
    if mode == "single" and closing != TRUE_ANGLE and closing not in names:
        raise ScenarioError(
            f"{source}: [run] closing = {closing!r} is neither {TRUE_ANGLE!r} nor an estimator "
            f"({', '.join(names) or 'none defined'})"
        )
    met = _table(source, data, "metrics")
    _unknown(source, "[metrics]", met, {"window"})
    dur = config.duration
    win = met.get("window", [0.6 * dur, dur])
    try:
        t0, t1 = (float(v) for v in win)
    except (TypeError, ValueError):
        raise ScenarioError(
            f"{source}: [metrics] window must be [t0, t1] in s, got {win!r}"
        ) from None
    if not 0.0 <= t0 < t1:
        raise ScenarioError(f"{source}: [metrics] window needs 0 <= t0 < t1, got {win!r}")
    name = data.get("name", Path(source).stem)
    return Scenario(
        str(name),
        str(data.get("description", "")),
        config,
        ests,
        closing,
        mode,
        (t0, min(t1, dur)),
        source,
    )


def available_scenarios() -> list[str]:
    """Names of the scenario files shipped in the ``scenarios`` package."""
    return sorted(
        p.name[:-5] for p in resources.files("scenarios").iterdir() if p.name.endswith(".toml")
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
        p = Path(str(resources.files("scenarios") / f"{path_or_name}.toml"))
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
    for nm, e in result.estimates.items():
        arrays[f"{nm}__theta"] = e.theta
        arrays[f"{nm}__omega"] = e.omega
        arrays[f"{nm}__status"] = e.status
        arrays[f"{nm}__step_ns"] = e.step_ns
    np.savez_compressed(path, **arrays)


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
    fig.savefig(path, dpi=110)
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
        json_path.write_text(json.dumps(outcome.metrics, indent=2) + "\n", encoding="utf-8")
        written.append(json_path)
    return written
