"""Tuning an estimator's weights on a log with truth, with Optuna.

What is tuned (each parameter drawn log-uniformly unless said otherwise):

==========  ===========================================  ==========================================
estimator   parameter                                    range
==========  ===========================================  ==========================================
speed MHE   ``nonlinear.q_diag[0..3]`` (i_α, i_β, θ, ω)  [q₀/1000, 1000·q₀] (q₀ = 0: [1e-9, 1])
speed MHE   ``nonlinear.r_var``                          [r₀/100, 100·r₀]
speed MHE   ``nonlinear.q_psi`` (with ``flux_state``)    [q₀/1000, 1000·q₀] (q₀ = 0: [1e-15, 1e-6])
speed MHE   ``nonlinear.q_load`` (with ``load_state``)   [q₀/1000, 1000·q₀] (q₀ = 0: [1e-9, 1])
φ-form MHE  ``mhe.weights.<name>``, every numeric        [w₀/100, 100·w₀] around the start
            weight of the formulation                    value w₀ (its default if not set)
φ-form MHE  ``pll.speed_bandwidth_hz``                   [5, 200] Hz (widened to hold the start)
φ-form MHE  ``pll.angle_output``                         categorical: ``pll``, ``mhe``
EKF         ``ekf.q_diag[0..3]`` (i_α, i_β, ω, θ)        [q₀/1000, 1000·q₀] (q₀ = 0: [1e-9, 1])
EKF         ``ekf.r_var``                                [r₀/100, 100·r₀]
==========  ===========================================  ==========================================

The MHE is the configuration's ``mhe.formulation``: by default the speed-state MHE
(``nonlinear``, its covariances are tuned, ψ_f and T_L noise only when those states are on),
any QP formulation (``condensed``, the paper's φ-form, …) tunes its weights and the PLL.

The objective (:class:`Objective`, smaller is better), scored after a convergence time
(0.1 s) on every sample: J = θ_rms + penalty · max(0, θ_max − bound), θ in electrical
degrees; default bound 10° and penalty 1 per degree, so a trial that loses the angle for a
moment is worse than any that does not. A trial whose estimator cannot be built or returns
non-finite values scores :data:`FAILED_VALUE`.

The sampler is Optuna's TPE, seeded; trial 0 is the start configuration itself, so the
result is never worse than the start on the tuning log. With a storage
(``sqlite:///tune.db``) the study is resumable: ``trials`` counts the finished trials of
the study, and a rerun adds only the missing ones. Results depend only on the log, the
start configuration, the seed and the number of trials — not on the machine — unless a
``timeout`` stops the study early, which makes the number of trials (and so the result)
depend on the machine's speed.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mhe_qp.errors import InvalidParameterError, MheQpError
from mhe_qp.estimators.config import EstimatorConfig, apply_overrides
from mhe_qp.estimators.registry import formulation_info
from mhe_qp.logio.readers import LogData
from mhe_qp.studies.stats import speed_error_rpm, theta_error_deg

__all__ = [
    "CONVERGENCE_S",
    "FAILED_VALUE",
    "Objective",
    "Param",
    "TuneResult",
    "evaluate",
    "run_estimator",
    "run_metrics",
    "search_space",
    "tune",
]

#: Metrics start this long after the start of the log (s).
CONVERGENCE_S = 0.1
#: Objective of a trial that failed (no estimator, non-finite estimates).
FAILED_VALUE = 1e6
#: |θ error| beyond this (electrical °) ...
LOST_ANGLE_DEG = 90.0
#: ... for longer than this (s) means the estimator lost the angle.
LOST_ANGLE_S = 0.010


@dataclass(frozen=True)
class Objective:
    """J = θ_rms + penalty · max(0, θ_max − bound) after ``skip_s`` (electrical °).

    Attributes
    ----------
    skip_s : float
        Convergence time not scored (s).
    theta_max_bound_deg : float
        θ max guard (electrical °).
    penalty_per_deg : float
        Added per degree of θ max over the bound.
    """

    skip_s: float = CONVERGENCE_S
    theta_max_bound_deg: float = 10.0
    penalty_per_deg: float = 1.0

    def __post_init__(self) -> None:
        for name in ("skip_s", "theta_max_bound_deg", "penalty_per_deg"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InvalidParameterError(f"{name} must be a number >= 0, got {v!r}")

    def value(self, m: dict) -> float:
        """The objective of metrics from :func:`run_metrics`."""
        rms, mx = m["theta_rms_deg"], m["theta_max_deg"]
        if not (math.isfinite(rms) and math.isfinite(mx)):
            return FAILED_VALUE
        return rms + self.penalty_per_deg * max(0.0, mx - self.theta_max_bound_deg)

    def describe(self) -> str:
        """One line for help texts and reports."""
        return (
            f"theta rms + {self.penalty_per_deg:g}/deg x max(0, theta max - "
            f"{self.theta_max_bound_deg:g} deg), electrical, after {self.skip_s:g} s"
        )


def run_estimator(est: Any, log: LogData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """θ̂, ω̂, status over the log from θ0 = 0, ω0 = 0 (step k gets i_k and u_{k−1})."""
    est.reset(0.0, 0.0)
    u_prev = np.empty_like(log.u)
    u_prev[0] = 0.0
    u_prev[1:] = log.u[:-1]
    run = getattr(est, "run", None)
    if callable(run):
        th, om, st = run(log.i, u_prev)
        return np.asarray(th, float), np.asarray(om, float), np.asarray(st, np.int64)
    n = log.t.shape[0]
    th, om = np.empty(n), np.empty(n)
    st = np.empty(n, dtype=np.int64)
    step = est.step
    il, ul = log.i.tolist(), u_prev.tolist()
    for k in range(n):
        th[k], om[k], st[k] = step(il[k], ul[k])
    return th, om, st


def run_metrics(
    theta_hat: np.ndarray,
    omega_hat: np.ndarray,
    theta_e: np.ndarray,
    omega_e: np.ndarray,
    ts: float,
    pole_pairs: int,
    skip_s: float = CONVERGENCE_S,
) -> dict:
    """θ rms / max (electrical °), speed rms (mechanical rpm) after ``skip_s``; lost angle.

    ``lost_angle`` is True when |θ error| exceeds :data:`LOST_ANGLE_DEG` for more than
    :data:`LOST_ANGLE_S` in a row (after the skip).
    """
    k0 = min(round(skip_s / ts), theta_hat.shape[0])
    e = theta_error_deg(theta_hat[k0:], theta_e[k0:])
    ew = speed_error_rpm(omega_hat[k0:], omega_e[k0:], pole_pairs)
    if e.size == 0:
        nan = math.nan
        return {
            "theta_rms_deg": nan,
            "theta_max_deg": nan,
            "speed_rms_rpm": nan,
            "lost_angle": False,
            "samples": 0,
        }
    with np.errstate(invalid="ignore"):
        big = ~(np.abs(e) <= LOST_ANGLE_DEG)  # NaN counts as lost
    longest = 0
    if big.any():  # the longest stretch of consecutive samples beyond the bound
        d = np.diff(np.concatenate([[0], big.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
        longest = int((ends - starts).max())
    finite = np.isfinite(e).all() and np.isfinite(ew).all()
    return {
        "theta_rms_deg": float(np.sqrt(np.mean(e**2))) if finite else math.nan,
        "theta_max_deg": float(np.abs(e).max()) if finite else math.nan,
        "speed_rms_rpm": float(np.sqrt(np.mean(ew**2))) if finite else math.nan,
        "lost_angle": bool(longest * ts > LOST_ANGLE_S),
        "samples": int(e.size),
    }


def evaluate(config: EstimatorConfig, log: LogData, *, skip_s: float = CONVERGENCE_S) -> dict:
    """Build ``config``'s estimator (``build_estimator``), run it, score it.

    Raises
    ------
    MheQpError
        If the estimator cannot be built.
    InvalidDataError
        If the log has no truth.
    """
    from mhe_qp.errors import InvalidDataError
    from mhe_qp.estimators.factory import build_estimator

    if not log.has_truth:
        raise InvalidDataError(f"{log.path}: no truth columns (theta_e, omega_e) to score")
    # the C speed-state MHE: one build for every weight (the constants' results, bit for bit)
    est = build_estimator(config, ts=log.ts, runtime_weights=True)
    with np.errstate(all="ignore"):
        th, om, _ = run_estimator(est, log)
    return run_metrics(th, om, log.theta_e, log.omega_e, log.ts, config.motor.pole_pairs, skip_s)


# ---------------------------------------------------------------------- search space
@dataclass(frozen=True)
class Param:
    """One tuned parameter.

    Attributes
    ----------
    name : str
        Optuna's name: the dotted configuration path, ``[j]`` for an array entry.
    low, high : float
        Log-uniform range (unused for a categorical).
    choices : tuple, optional
        Categorical choices.
    start : float or str
        The start configuration's value.
    """

    name: str
    low: float = 0.0
    high: float = 0.0
    choices: tuple = ()
    start: Any = None


def _around(name: str, v0: float, factor: float, floor=(1e-9, 1.0)) -> Param:
    if v0 > 0:
        return Param(name, v0 / factor, v0 * factor, start=v0)
    return Param(name, floor[0], floor[1], start=floor[0])


def search_space(config: EstimatorConfig) -> list[Param]:
    """The tuned parameters of ``config`` and their ranges (module docstring)."""
    if config.kind == "ekf":
        e = config.ekf
        space = [_around(f"ekf.q_diag[{j}]", float(q), 1000.0) for j, q in enumerate(e.q_diag)]
        space.append(_around("ekf.r_var", float(e.r_var), 100.0))
        return space
    cfg = config.resolved()
    if formulation_info(cfg.mhe.formulation).kind == "nonlinear":  # the speed-state MHE
        nl = cfg.nonlinear
        space = [
            _around(f"nonlinear.q_diag[{j}]", float(q), 1000.0) for j, q in enumerate(nl.q_diag)
        ]
        space.append(_around("nonlinear.r_var", float(nl.r_var), 100.0))
        if nl.flux_state:
            space.append(_around("nonlinear.q_psi", float(nl.q_psi), 1000.0, (1e-15, 1e-6)))
        if nl.load_state:
            space.append(_around("nonlinear.q_load", float(nl.q_load), 1000.0))
        return space
    space = []
    for name, w in sorted(cfg.mhe.weights.items()):
        if isinstance(w, (int, float)) and not isinstance(w, bool) and w > 0:
            space.append(_around(f"mhe.weights.{name}", float(w), 100.0))
    bw = float(cfg.pll.speed_bandwidth_hz)
    space.append(Param("pll.speed_bandwidth_hz", min(5.0, bw), max(200.0, bw), start=bw))
    space.append(Param("pll.angle_output", choices=("pll", "mhe"), start=cfg.pll.angle_output))
    return space


def config_of(start: EstimatorConfig, params: dict[str, Any]) -> EstimatorConfig:
    """``start`` with the tuned parameters ``params`` (Optuna's names) written in."""
    over: dict[str, Any] = {}
    diags = {t: list(getattr(start, t).q_diag) for t in ("ekf", "nonlinear")}
    touched: set[str] = set()
    for name, v in params.items():
        table, _, rest = name.partition(".")
        if table in diags and rest.startswith("q_diag["):
            diags[table][int(rest[len("q_diag[") : -1])] = float(v)
            touched.add(table)
        else:
            over[name] = v
    for table in touched:
        over[f"{table}.q_diag"] = diags[table]
    return apply_overrides(start, over, source="tune")


def _suggest(trial, space: list[Param]) -> dict[str, Any]:
    out = {}
    for p in space:
        if p.choices:
            out[p.name] = trial.suggest_categorical(p.name, list(p.choices))
        else:
            out[p.name] = trial.suggest_float(p.name, p.low, p.high, log=True)
    return out


@dataclass
class TuneResult:
    """What :func:`tune` found.

    Attributes
    ----------
    config : EstimatorConfig
        The start configuration with the best parameters.
    params : dict
        The best parameters (Optuna's names).
    value : float
        Their objective on the tuning log.
    trials : int
        Finished trials in the study (including earlier runs of a stored study).
    new_trials : int
        Trials run by this call.
    study_name : str
        The study (in the storage).
    """

    config: EstimatorConfig
    params: dict
    value: float
    trials: int
    new_trials: int
    study_name: str
    history: list[float] = field(default_factory=list)


def study_inputs_hash(start: EstimatorConfig, log: LogData, objective: Objective, seed: int) -> str:
    """A hash of everything a study's trials depend on: the start, the log's data, the objective."""
    h = hashlib.sha256()
    h.update(start.to_toml().encode())
    for x in (log.t, log.u, log.i, log.theta_e, log.omega_e):
        h.update(b"-" if x is None else np.ascontiguousarray(x, dtype=float).tobytes())
    h.update(repr((float(log.ts), objective, seed)).encode())
    return h.hexdigest()[:16]


def study_name_for(start: EstimatorConfig, log: LogData, objective: Objective, seed: int) -> str:
    """A name that changes with everything a study's trials depend on."""
    return f"mhe-qp-tune-{start.kind}-{study_inputs_hash(start, log, objective, seed)[:12]}"


def tune(
    start: EstimatorConfig,
    log: LogData,
    *,
    trials: int = 50,
    timeout: float | None = None,
    storage: str | None = None,
    study_name: str | None = None,
    seed: int = 0,
    objective: Objective | None = None,
    on_trial: Callable[[int, float, float], None] | None = None,
) -> TuneResult:
    """Tune ``start``'s weights on ``log`` (see the module docstring).

    Parameters
    ----------
    start : EstimatorConfig
        Start configuration (its values are trial 0 and centre the ranges).
    log : LogData
        Log with truth.
    trials : int
        Finished trials wanted in the study.
    timeout : float, optional
        Stop after this many seconds (results then depend on the machine's speed).
    storage : str, optional
        Optuna storage URL (``sqlite:///tune.db``) for a resumable study.
    study_name : str, optional
        Default: :func:`study_name_for`.
    seed : int
        Seed of the TPE sampler.
    objective : Objective, optional
        Default :class:`Objective`.
    on_trial : callable, optional
        Called after each trial with (trial number, value, best value).

    Raises
    ------
    InvalidParameterError
        On a bad trial count, timeout or storage.
    """
    import optuna

    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise InvalidParameterError(f"--trials must be a positive integer, got {trials!r}")
    if timeout is not None and not (math.isfinite(timeout) and timeout > 0):
        raise InvalidParameterError(f"--timeout must be positive (s), got {timeout!r}")
    objective = objective or Objective()
    if not log.has_truth:
        raise InvalidParameterError(f"{log.path}: tuning needs the truth columns")
    start = start.resolved() if start.kind == "mhe" else start
    space = search_space(start)
    name = study_name or study_name_for(start, log, objective, seed)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=seed)
    study = create_study(name, storage, sampler)
    # a stored study of other inputs (another log, start or objective under one name) is
    # refused: its trials would be scored on what this run does not tune
    inputs = study_inputs_hash(start, log, objective, seed)
    made_for = study.user_attrs.get("mhe_qp_inputs")
    if made_for is not None and made_for != inputs:
        raise InvalidParameterError(
            f"--storage {storage}: study {name!r} was made for another log, start configuration "
            "or objective; give another --study-name (or leave it out) or another storage"
        )
    if made_for is None:
        study.set_user_attr("mhe_qp_inputs", inputs)
    done_states = (optuna.trial.TrialState.COMPLETE,)
    done = len(study.get_trials(deepcopy=False, states=done_states))
    if done == 0 and not study.get_trials(deepcopy=False):
        study.enqueue_trial({p.name: p.start for p in space})

    def score(trial) -> float:
        params = _suggest(trial, space)
        try:
            cfg = config_of(start, params)
            m = evaluate(cfg, log, skip_s=objective.skip_s)
        except (MheQpError, np.linalg.LinAlgError, ArithmeticError) as exc:
            trial.set_user_attr("error", str(exc)[:200])
            return FAILED_VALUE
        for k, v in m.items():
            trial.set_user_attr(k, v)
        return objective.value(m)

    def callback(study, trial) -> None:
        if on_trial is not None and trial.value is not None:
            on_trial(trial.number, float(trial.value), float(study.best_value))

    remaining = max(0, trials - done)
    if remaining:
        study.optimize(score, n_trials=remaining, timeout=timeout, callbacks=[callback], catch=())
    completed = study.get_trials(deepcopy=False, states=done_states)
    best = study.best_trial
    return TuneResult(
        config=config_of(start, best.params),
        params=dict(best.params),
        value=float(best.value),
        trials=len(completed),
        new_trials=len(completed) - done,
        study_name=name,
        history=[float(t.value) for t in completed],
    )


def create_study(name: str, storage: str | None, sampler, pruner=None):
    """Create (or, with ``storage``, resume) the Optuna study ``name``.

    Raises
    ------
    InvalidParameterError
        One line naming ``--storage`` when Optuna or its database cannot open it.
    """
    import optuna

    try:
        study = optuna.create_study(
            study_name=name,
            storage=storage,
            sampler=sampler,
            pruner=pruner,
            direction="minimize",
            load_if_exists=True,
        )
    except (ValueError, ImportError, optuna.exceptions.OptunaError) as exc:
        raise InvalidParameterError(f"--storage {storage}: {exc}") from None
    except Exception as exc:  # sqlalchemy's errors (a folder that does not exist, …)
        if type(exc).__module__.startswith("sqlalchemy"):
            raise InvalidParameterError(
                f"--storage {storage}: cannot open ({str(exc).splitlines()[0]})"
            ) from None
        raise
    return study
