"""Tuning that generalises: several logs or segments, a tuning/validation split, a robust score.

The parts. Every ``-i`` log is cut into ``segments`` consecutive pieces of equal length (each
piece is run from θ0 = 0, ω0 = 0 and scored after the skip, as a whole log is). With
``--validate`` logs, all pieces of the ``-i`` logs tune and all pieces of the ``--validate``
logs validate; without, the pieces alternate in log order (piece 0 tunes, piece 1 validates,
piece 2 tunes, …). At least one part of each role is needed. With ``stress`` (``tune``'s
default: all), each part is followed by its stressed copies in the same role
(:mod:`mhe_qp.studies.tune_stress`: the estimator's model and J off, glitches, an error
voltage, sensor offsets), the conditions a drive meets and a short log lacks.

The score of a configuration on a set of parts (smaller is better), against the start
configuration (the defaults unless ``--config``)::

    S = P_q( ln(J_j / J0_j) ) + w_worse · max(0, max_j ln(J_j / J0_j) − ln(1 + τ))
        + w_lost · (share of parts where the angle is lost)

J_j the single-log objective of :class:`~mhe_qp.studies.tune.Objective` on part j, J0_j the
start's, P_q the q-th percentile over the parts (q = 50, the default: the median; 100 the
worst part), the worse-part term w_worse = 10 past τ = 3 % (:class:`RobustObjective`). The
ratio puts a 70 rpm part, whose θ error is large for every estimator, on the same footing as
a 1000 rpm part. The start scores S = w_lost · its own lost share. Tuning minimises
S_tuning + λ Σ_p (ln w_p − ln w_p,0)² over the numeric tuned parameters, each drawn within
``span`` (10×) of its start (the prior: a weight moves away from its start only where the
data pay for it; λ = ``prior``). The validation score is S on the validation parts (and their
stressed copies), without the prior; a result whose validation score is above the start's is
worse than the start on validation (``tune`` refuses to write it).

Pruning: the parts of a trial are run in a fixed order; after each, the running worst
ln(J_j / J0_j) is reported and a trial whose running worst exceeds ln(``prune_ratio``)
(default 2: twice the start's objective on one part) is pruned (Optuna's ThresholdPruner,
which depends on the trial alone).

Parallel trials without a dependence on ``jobs``: TPE asks ``batch`` trials (a fixed number,
default 2) from the same history, they run on ``jobs`` threads (the C backend's compiler and
library calls release the GIL; the Python backend gains little), and are told in trial order.
The sequence of samples therefore depends on ``batch`` and the seed, never on ``jobs``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mhe_qp.errors import InvalidParameterError, MheQpError
from mhe_qp.estimators.config import EstimatorConfig
from mhe_qp.logio.readers import LogData
from mhe_qp.studies.tune import (
    FAILED_VALUE,
    Objective,
    Param,
    config_of,
    run_estimator,
    run_metrics,
    search_space,
)

__all__ = [
    "Part",
    "PartsResult",
    "RobustObjective",
    "make_parts",
    "score_parts",
    "tune_parts",
]

#: The smallest start objective a ratio divides by (electrical °).
_J0_FLOOR = 1e-6


@dataclass(frozen=True)
class Part:
    """One tuning or validation part: a log or a segment of one.

    Attributes
    ----------
    name : str
        The log's file name, with ``[j/K]`` for a segment.
    log : LogData
        Its samples (with truth).
    role : {"tuning", "validation"}
        What it is used for.
    model_scale : 3 floats
        Factors on the estimator's R, L, ψ_f for this part (1: the given motor).
    inertia_scale : float
        Factor on the estimator's J (1: the given motor's).
    stressed : bool
        A stressed copy (:mod:`mhe_qp.studies.tune_stress`).
    """

    name: str
    log: LogData
    role: str
    model_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    inertia_scale: float = 1.0
    stressed: bool = False


def _segment(log: LogData, j: int, k: int) -> LogData:
    n = log.t.shape[0]
    a, b = (j * n) // k, ((j + 1) * n) // k
    return replace(
        log,
        t=log.t[a:b],
        u=log.u[a:b],
        i=log.i[a:b],
        theta_e=log.theta_e[a:b],
        omega_e=log.omega_e[a:b],
    )


def make_parts(
    logs: Sequence[LogData],
    validate: Sequence[LogData] = (),
    *,
    segments: int | None = None,
    skip_s: float = 0.1,
    model_margin: float = 0.0,
    stress: Sequence[str] = (),
    mechanical: bool = True,
    stress_seed: int = 0,
) -> list[Part]:
    """Cut the logs into parts and give each a role (module docstring).

    Parameters
    ----------
    logs : sequence of LogData
        Tuning logs (``-i``), with truth.
    validate : sequence of LogData
        Validation logs; empty: the pieces of ``logs`` alternate.
    segments : int, optional
        Pieces per log; default 1 when there are two logs or more, else 4 (fewer, down to
        2, when 4 pieces would be too short).
    skip_s : float
        The objective's convergence time (s): each piece must be longer by 50 ms.
    model_margin : float
        m > 0 adds, per tuning piece, two copies scored with the estimator's model off by
        (R, L, ψ_f) × (1 + 2m, 1 − m, 1 + m) and (1 − 2m, 1 + m, 1 − m): weights that only
        fit an exact model score badly there.
    stress : sequence of str
        Each part (tuning and validation) followed by its stressed copies in the same role
        (:func:`mhe_qp.studies.tune_stress.stress_parts`: ``model``, ``inertia``,
        ``glitches``, ``voltage``, ``offset``); empty: none.
    mechanical : bool
        The estimator has a mechanical model (J): the ``inertia`` stress applies.
    stress_seed : int
        Seed of the stressed copies' glitches.

    Raises
    ------
    InvalidParameterError
        On a bad segment count, pieces too short to score, or no part of one role.
    """
    total = len(logs) + len(validate)
    k = segments
    if k is None and total >= 2:
        k = 1
    elif k is None:  # one log: 4 pieces, fewer on a short log (2 at least)
        fit = int(logs[0].t.shape[0] * logs[0].ts / (skip_s + 0.05 + logs[0].ts))
        k = max(2, min(4, fit))
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise InvalidParameterError(f"--segments must be a positive integer, got {k!r}")
    parts: list[Part] = []
    for group, fixed in ((logs, None if not validate else "tuning"), (validate, "validation")):
        for log in group:
            n = log.t.shape[0]
            seg_s = (n // k) * log.ts
            if seg_s < skip_s + 0.05:
                raise InvalidParameterError(
                    f"--segments {k} cuts {log.path.name} into parts of {seg_s:.3g} s, shorter "
                    f"than the skip ({skip_s:g} s) plus 50 ms; use fewer segments"
                )
            for j in range(k):
                name = log.path.name if k == 1 else f"{log.path.name} [{j + 1}/{k}]"
                role = fixed or ("validation" if len(parts) % 2 else "tuning")
                parts.append(Part(name, _segment(log, j, k) if k > 1 else log, role))
    if model_margin > 0:
        m = float(model_margin)
        for p in [p for p in parts if p.role == "tuning"]:
            for sc in ((1 + 2 * m, 1 - m, 1 + m), (1 - 2 * m, 1 + m, 1 - m)):
                tag = f"{p.name} [model R×{sc[0]:g}, L×{sc[1]:g}, ψ_f×{sc[2]:g}]"
                parts.append(Part(tag, p.log, "tuning", sc))
    if stress:
        from mhe_qp.studies.tune_stress import stress_parts

        parts = stress_parts(parts, stress, seed=stress_seed, mechanical=mechanical)
    if not {"tuning", "validation"} <= {p.role for p in parts}:
        raise InvalidParameterError(
            "tuning needs a validation part: give --validate LOG, a second -i LOG, or "
            "--segments 2 or more"
        )
    return parts


@dataclass(frozen=True)
class RobustObjective:
    """The score over parts (module docstring).

    Attributes
    ----------
    base : Objective
        The single-part objective J (electrical °).
    percentile : float
        q of the percentile over the parts (100: the worst part; the default 50, the median,
        with the worse-part term below keeping the worst in check).
    lost_weight : float
        Added per unit share of parts where the angle is lost.
    prior : float
        λ of the prior λ Σ (ln w − ln w₀)² (0: none).
    prune_ratio : float
        A trial whose J on one part exceeds this many times the start's is pruned (> 1).
    revert_tol : float or None
        After the search, each numeric parameter of the best trial (the farthest from its
        start first) goes back to its start value when that raises the tuning score, prior
        included, by at most this much (None: no reverting). A parameter the tuning parts
        do not inform (the load-torque noise on a log without a load step) thus keeps its
        start value, whatever the search drew for it.
    worse_weight, worse_tol : float
        The worse-part term: ``worse_weight`` · max(0, max_j ln(J_j/J0_j) − ln(1 +
        ``worse_tol``)) is added to the score: a part (a stressed copy among them) more than
        ``worse_tol`` worse than the start costs ``worse_weight`` times the excess, more than
        the median can win back (0: no term).
    span : float or None
        Each numeric range of the search space within [w₀/span, w₀·span] of the start
        (None: the ranges of :func:`~mhe_qp.studies.tune.search_space`, up to 1000×).
    """

    base: Objective = field(default_factory=Objective)
    percentile: float = 50.0
    lost_weight: float = 1.0
    prior: float = 0.005
    prune_ratio: float = 2.0
    revert_tol: float | None = 0.005
    worse_weight: float = 10.0
    worse_tol: float = 0.03
    span: float | None = 10.0

    def __post_init__(self) -> None:
        checks = (
            ("--percentile", self.percentile, 0.0 < self.percentile <= 100.0, "in (0, 100]"),
            ("--lost-weight", self.lost_weight, self.lost_weight >= 0, ">= 0"),
            ("--prior", self.prior, self.prior >= 0, ">= 0"),
            ("--prune-ratio", self.prune_ratio, self.prune_ratio > 1, "> 1"),
            ("worse_weight", self.worse_weight, self.worse_weight >= 0, ">= 0"),
            ("worse_tol", self.worse_tol, self.worse_tol >= 0, ">= 0"),
            ("--span", 2.0 if self.span is None else self.span, self.span is None or self.span > 1,
             "> 1"),
        )  # fmt: skip
        for name, v, ok, what in checks:
            if not (math.isfinite(v) and ok):
                raise InvalidParameterError(f"{name} must be a number {what}, got {v!r}")

    def describe(self) -> str:
        """One line for tables and the study file."""
        q = "worst part" if self.percentile == 100 else f"P{self.percentile:g} over the parts"
        worse = (
            f" + {self.worse_weight:g} x max(0, worst - ln {1 + self.worse_tol:g})"
            if self.worse_weight
            else ""
        )
        return (
            f"{q} of ln(J/J_start){worse} + {self.lost_weight:g} x lost share; prior "
            f"{self.prior:g} x sum (ln w - ln w0)^2; J = {self.base.describe()}"
        )


def narrowed(space: Sequence[Param], span: float | None) -> list[Param]:
    """``space`` with every numeric range within [w₀/span, w₀·span] (None: as it is)."""
    if span is None:
        return list(space)
    out = []
    for p in space:
        if p.choices or not (p.start and p.start > 0):
            out.append(p)
            continue
        lo, hi = max(p.low, p.start / span), min(p.high, p.start * span)
        out.append(replace(p, low=lo, high=hi))
    return out


def prior_penalty(params: dict[str, Any], space: Sequence[Param], lam: float) -> float:
    """λ Σ (ln w − ln w₀)² over the numeric parameters of ``space``."""
    s = 0.0
    for p in space:
        v = params.get(p.name)
        if p.choices or v is None or not (p.start and p.start > 0):
            continue
        s += (math.log(float(v)) - math.log(float(p.start))) ** 2
    return lam * s


def score_parts(values: Sequence[dict], starts: Sequence[float], obj: RobustObjective) -> float:
    """S of part metrics ``values`` (:func:`run_metrics` dicts) against start objectives.

    S = P_q(ln(J_j/J0_j)) + w_worse · max(0, max_j ln(J_j/J0_j) − ln(1 + tol)) + w_lost ·
    (share of parts with the angle lost), over every part, the stressed copies among them (a
    percentile over the clean parts alone tunes to what the log has: the EKF tuned on a steady
    170 rpm log was then 17× worse on a slow reversal); the start scores w_lost · its lost
    share.
    """
    if not values:
        return math.nan
    logs = [
        math.log(max(obj.base.value(m), _J0_FLOOR) / max(j0, _J0_FLOOR))
        for m, j0 in zip(values, starts, strict=True)
    ]
    lost = sum(bool(m.get("lost_angle")) for m in values) / len(values)
    worse = obj.worse_weight * max(0.0, max(logs) - math.log1p(obj.worse_tol))
    return float(np.percentile(logs, obj.percentile)) + worse + obj.lost_weight * lost


def _failed() -> dict:
    nan = math.nan
    return {
        "theta_rms_deg": nan,
        "theta_max_deg": nan,
        "speed_rms_rpm": nan,
        "lost_angle": True,
        "samples": 0,
    }


def evaluate_part(config: EstimatorConfig, part: Part, skip_s: float) -> dict:
    """Metrics of ``config`` on one part; a failure is a lost angle with NaN figures."""
    from mhe_qp.estimators.factory import build_estimator

    lg = part.log
    if part.model_scale != (1.0, 1.0, 1.0) or part.inertia_scale != 1.0:
        m, (a, b, c), j = config.motor, part.model_scale, part.inertia_scale
        config = config.model_copy(
            update={"motor": replace(m, R=m.R * a, L=m.L * b, psi_f=m.psi_f * c, J=m.J * j)}
        )
    try:
        # the C speed-state MHE: one build for every weight (the constants' results, bit
        # for bit; tests/test_codegen_speed_runtime.py)
        est = build_estimator(config, ts=lg.ts, runtime_weights=True)
        with np.errstate(all="ignore"):
            th, om, _ = run_estimator(est, lg)
    except (MheQpError, np.linalg.LinAlgError, ArithmeticError):
        return _failed()
    return run_metrics(th, om, lg.theta_e, lg.omega_e, lg.ts, config.motor.pole_pairs, skip_s)


@dataclass
class PartsResult:
    """What :func:`tune_parts` found.

    Attributes
    ----------
    config : EstimatorConfig
        The best configuration (on the tuning parts, with the prior).
    params : dict
        Its parameters (Optuna's names).
    parts : list of Part
        The parts, in order.
    start_metrics, best_metrics : list of dict
        Metrics per part of the start and of the best configuration.
    scores : dict
        ``{"tuning": (start, best), "validation": (start, best)}`` robust scores (no prior).
    trials : list of dict
        Every trial: number, state, value, params, per-part objective.
    study_name : str
        The study's name (in the storage, if any).
    """

    config: EstimatorConfig
    params: dict
    parts: list[Part]
    start_metrics: list[dict]
    best_metrics: list[dict]
    scores: dict
    trials: list[dict]
    study_name: str
    new_trials: int = 0

    @property
    def worse_on_validation(self) -> bool:
        """Whether the best is worse than the start on the validation parts."""
        start, best = self.scores["validation"]
        return not best <= start + 1e-12


def revert_unpaid(start, params, space, parts, j0, obj, pool, value: float) -> dict:
    """The best parameters with every one the data do not pay for set back to its start."""
    tune_idx = [j for j, p in enumerate(parts) if p.role == "tuning"]
    skip = obj.base.skip_s

    def total(ps: dict) -> float:
        cfg = config_of(start, ps)
        ms = list(pool.map(lambda j: evaluate_part(cfg, parts[j], skip), tune_idx))
        data = score_parts(ms, [j0[j] for j in tune_idx], obj)
        return data + prior_penalty(ps, space, obj.prior)

    def distance(p: Param) -> float:
        return abs(math.log(float(params[p.name])) - math.log(float(p.start)))

    numeric = [p for p in space if not p.choices and p.start and p.start > 0]
    out, best = dict(params), value
    for p in sorted(numeric, key=distance, reverse=True):
        if out[p.name] == p.start:
            continue
        trial = {**out, p.name: p.start}
        v = total(trial)
        if v <= best + obj.revert_tol:
            out, best = trial, min(v, best)
    return out


def _role_score(metrics, starts, parts, role, obj) -> float:
    sel = [j for j, p in enumerate(parts) if p.role == role]
    return score_parts([metrics[j] for j in sel], [starts[j] for j in sel], obj)


def _trial_fn(start, space, parts, j0, obj, skip_s):
    """The evaluation of one trial (runs in a worker thread; reports for pruning)."""
    import optuna

    from mhe_qp.studies.tune import _suggest

    tune_idx = [j for j, p in enumerate(parts) if p.role == "tuning"]

    def suggest(trial) -> dict:
        return _suggest(trial, space)

    def run(job) -> tuple[str, float | None, list]:
        trial, params = job
        try:
            cfg = config_of(start, params)
        except MheQpError:
            return "fail", FAILED_VALUE, []
        values, worst = [], -math.inf
        for step, j in enumerate(tune_idx):
            m = evaluate_part(cfg, parts[j], skip_s)
            values.append(m)
            worst = max(worst, math.log(max(obj.base.value(m), _J0_FLOOR) / max(j0[j], _J0_FLOOR)))
            trial.report(worst, step)
            if trial.should_prune():
                return "pruned", None, values
        s = score_parts(values, [j0[j] for j in tune_idx], obj)
        return "ok", s + prior_penalty(params, space, obj.prior), values

    return suggest, run, optuna


def tune_parts(
    start: EstimatorConfig,
    parts: Sequence[Part],
    *,
    trials: int = 50,
    seed: int = 0,
    objective: RobustObjective | None = None,
    jobs: int = 1,
    batch: int = 2,
    storage: str | None = None,
    study_name: str | None = None,
    on_trial: Callable[[int, float, float], None] | None = None,
) -> PartsResult:
    """Tune ``start`` on the tuning parts with the robust score; score both roles.

    Parameters
    ----------
    start : EstimatorConfig
        The start (trial 0, the centre of the ranges and of the prior).
    parts : sequence of Part
        From :func:`make_parts`.
    trials : int
        Finished trials wanted (complete or pruned).
    seed : int
        Seed of the TPE sampler.
    objective : RobustObjective, optional
        Default :class:`RobustObjective`.
    jobs : int
        Worker threads (the result does not depend on it).
    batch : int
        Trials asked from one history (the result depends on it).
    storage, study_name : str, optional
        Optuna storage and study name, as :func:`mhe_qp.studies.tune.tune`.
    on_trial : callable, optional
        Called with (trial number, value, best value) after each told trial.

    Raises
    ------
    InvalidParameterError
        On a bad trial count, jobs, batch or storage, or a stored study of other inputs.
    """
    from mhe_qp.studies.tune_study import open_study

    for name, v in (("--trials", trials), ("--jobs", jobs), ("--batch", batch)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise InvalidParameterError(f"{name} must be a positive integer, got {v!r}")
    obj = objective or RobustObjective()
    start = start.resolved() if start.kind == "mhe" else start
    space = narrowed(search_space(start), obj.span)
    parts = list(parts)
    skip = obj.base.skip_s
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        start_m = list(pool.map(lambda p: evaluate_part(start, p, skip), parts))
        j0 = [obj.base.value(m) for m in start_m]
        study, name = open_study(start, parts, obj, seed, storage, study_name)
        suggest, run, optuna = _trial_fn(start, space, parts, j0, obj, skip)
        done = _finished(study, optuna)
        if not study.get_trials(deepcopy=False):
            study.enqueue_trial({p.name: p.start for p in space})
        first = done
        while done < trials:
            asked = [study.ask() for _ in range(min(batch, trials - done))]
            # the sampler draws here, in trial order, never in the worker threads
            jobs_ = [(t, suggest(t)) for t in asked]
            for trial, (state, value, _values) in zip(asked, pool.map(run, jobs_), strict=True):
                if state == "pruned":
                    study.tell(trial, state=optuna.trial.TrialState.PRUNED)
                else:
                    study.tell(trial, value)
                if on_trial is not None:
                    best = study.best_value if _has_complete(study, optuna) else math.nan
                    on_trial(trial.number, math.nan if value is None else value, best)
            done = _finished(study, optuna)
        best = study.best_trial
        params = dict(best.params)
        if obj.revert_tol is not None:
            params = revert_unpaid(start, params, space, parts, j0, obj, pool, float(best.value))
        cfg = config_of(start, params)
        best_m = list(pool.map(lambda p: evaluate_part(cfg, p, skip), parts))
    scores = {
        r: (_role_score(start_m, j0, parts, r, obj), _role_score(best_m, j0, parts, r, obj))
        for r in ("tuning", "validation")
    }
    history = [
        {
            "number": t.number,
            "state": t.state.name.lower(),
            "value": t.value,
            "params": dict(t.params),
            "intermediate": [t.intermediate_values[s] for s in sorted(t.intermediate_values)],
        }
        for t in study.get_trials(deepcopy=False)
        if t.state.is_finished()
    ]
    return PartsResult(cfg, params, parts, start_m, best_m, scores, history, name, done - first)


def _finished(study, optuna) -> int:
    states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    return len(study.get_trials(deepcopy=False, states=states))


def _has_complete(study, optuna) -> bool:
    return bool(study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)))
