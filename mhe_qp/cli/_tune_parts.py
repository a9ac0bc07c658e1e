"""The body of ``mhe-qp tune`` with the default, generalising objective (several parts).

Exit codes: 0 written; 2 (:class:`~mhe_qp.errors.WorseOnValidationError`, one line on
stderr, nothing written but the study file) when the tuned result is
worse than the start on the validation parts; 3 with ``--write-anyway``: written all the
same, with a warning line.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import typer

from mhe_qp.errors import InvalidParameterError, WorseOnValidationError

__all__ = ["PartsOptions", "run_parts"]

#: Exit code of a result written with ``--write-anyway`` although worse on validation.
WORSE_WRITTEN = 3


@dataclass(frozen=True)
class PartsOptions:
    """What the command line gave the robust tuning."""

    segments: int | None
    percentile: float
    prior: float
    lost_weight: float
    prune_ratio: float
    jobs: int
    batch: int
    trials: int
    seed: int
    storage: str | None
    study_name: str | None
    write_anyway: bool
    study_out: Path | None
    revert_tol: str = "0.005"
    stress: str = "all"
    span: float = 10.0


def _f(v: float, d: int = 4) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{d}f}"


def _table(res, objective, kind: str):
    from rich.markup import escape
    from rich.table import Table

    t = Table(title=f"mhe-qp tune ({kind}): {objective.describe()}", header_style="bold")
    for col in ("part", "θ rms ° start", "θ rms ° tuned", "θ max ° tuned", "J tuned / J start"):
        t.add_column(col, justify="left" if col == "part" else "right")
    for p, m0, m1 in zip(res.parts, res.start_metrics, res.best_metrics, strict=True):
        j0, j1 = objective.base.value(m0), objective.base.value(m1)
        lost = " (lost)" if m1.get("lost_angle") else ""
        t.add_row(
            escape(f"{p.role}: {p.name}"),  # "[stress: …]" is not markup
            _f(m0["theta_rms_deg"]),
            _f(m1["theta_rms_deg"]) + lost,
            _f(m1["theta_max_deg"], 3),
            _f(j1 / j0 if j0 > 0 else math.nan, 3),
        )
    return t


def _objective(opts: PartsOptions, base):
    """The :class:`~mhe_qp.studies.tune_parts.RobustObjective` of the command line.

    Raises
    ------
    InvalidParameterError
        On a bad ``--revert-tol`` (or another option the objective refuses).
    """
    from mhe_qp.studies.tune_parts import RobustObjective

    try:
        revert = None if opts.revert_tol.strip().lower() == "none" else float(opts.revert_tol)
    except ValueError:
        raise InvalidParameterError(
            f"--revert-tol must be a number >= 0 or none, got {opts.revert_tol!r}"
        ) from None
    if revert is not None and not (math.isfinite(revert) and revert >= 0):
        raise InvalidParameterError(f"--revert-tol must be a number >= 0 or none, got {revert}")
    obj = RobustObjective(
        revert_tol=revert,
        base=base,
        percentile=opts.percentile,
        lost_weight=opts.lost_weight,
        prior=opts.prior,
        prune_ratio=opts.prune_ratio,
        span=opts.span,
    )
    return obj


def run_parts(
    cfg, logs, vlogs, out: Path, objective_base, opts: PartsOptions, progress, motor_from: str
) -> int:
    """Tune, print the table and both roles' scores, write (or refuse); the exit code."""
    from rich.console import Console

    from mhe_qp.logio.atomic import write_text
    from mhe_qp.studies.tune_parts import make_parts, tune_parts
    from mhe_qp.studies.tune_study import study_document

    obj = _objective(opts, objective_base)
    for name, v in (("--trials", opts.trials), ("--jobs", opts.jobs), ("--batch", opts.batch)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise InvalidParameterError(f"{name} must be a positive integer, got {v!r}")
    from mhe_qp.studies.tune_stress import mechanical_model, parse_stress

    parts = make_parts(
        logs,
        vlogs,
        segments=opts.segments,
        skip_s=objective_base.skip_s,
        stress=parse_stress(opts.stress),
        mechanical=mechanical_model(cfg),
    )
    res = tune_parts(
        cfg,
        parts,
        trials=opts.trials,
        seed=opts.seed,
        objective=obj,
        jobs=opts.jobs,
        batch=opts.batch,
        storage=opts.storage,
        study_name=opts.study_name,
        on_trial=progress,
    )
    console = Console(width=120) if not Console().is_terminal else Console()
    console.print(_table(res, obj, cfg.kind))
    (t0, t1), (v0, v1) = res.scores["tuning"], res.scores["validation"]
    console.print(
        f"score (0 = the start, smaller is better)   tuning: start {_f(t0)}, tuned {_f(t1)}"
        f"   validation: start {_f(v0)}, tuned {_f(v1)}"
    )
    console.print(
        f"{len(res.trials)} trials in study {res.study_name} ({res.new_trials} new); best "
        + ", ".join(
            f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
            for k, v in sorted(res.params.items())
        )
    )
    worse = res.worse_on_validation
    write = not worse or opts.write_anyway
    if opts.study_out is not None:
        doc = study_document(res, obj, seed=opts.seed, estimator=cfg.kind, written=write)
        write_text(opts.study_out, json.dumps(doc, indent=1) + "\n")
        console.print(f"wrote {opts.study_out}")
    if not write:
        raise WorseOnValidationError(
            f"the tuned weights are worse than the start on the validation parts (score "
            f"{_f(v1)} > {_f(v0)}); {out} not written (--write-anyway writes it, exit 3)"
        )
    write_text(out, f"# motor: {motor_from}\n" + res.config.to_toml())
    console.print(f"wrote {out}")
    if worse:
        typer.echo(
            f"mhe-qp: warning: {out} is worse than the start on the validation parts "
            f"(score {_f(v1)} > {_f(v0)}); written because of --write-anyway",
            err=True,
        )
        return WORSE_WRITTEN
    return 0
