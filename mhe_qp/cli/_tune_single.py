"""The body of ``mhe-qp tune --objective single``: one log's study and its before/after table."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

__all__ = ["SingleOptions", "run_single"]


@dataclass(frozen=True)
class SingleOptions:
    """What the command line gave the single-log tuning.

    Attributes
    ----------
    trials
        Finished trials wanted in the study.
    timeout
        Stop after this many seconds (``None``: no limit).
    storage, study_name
        Optuna storage URL and study name (``None``: in memory, a name from the inputs).
    seed
        Seed of the TPE sampler.
    skip
        Convergence time not scored (s).
    progress
        ``--progress``: a bar with the best objective on a terminal's stderr.
    """

    trials: int
    timeout: float | None
    storage: str | None
    study_name: str | None
    seed: int
    skip: float
    progress: bool


def run_single(cfg, log, vlog, out: Path, objective, opts: SingleOptions, motor_from: str) -> None:
    """Tune ``cfg`` on ``log``, write the estimator file ``out`` and print the table.

    Parameters
    ----------
    cfg : EstimatorConfig
        The start configuration (trial 0).
    log, vlog : Log
        The tuning log and the validation log (``None``: none), with truth.
    out
        Estimator file (TOML) to write.
    objective : Objective
        The objective of :func:`mhe_qp.studies.tune.tune` (electrical degrees).
    opts
        The study's settings.
    motor_from
        Where the motor came from, written into the file's first line.
    """
    from rich.console import Console

    from mhe_qp.logio.atomic import write_text
    from mhe_qp.studies.tune import evaluate

    res = _study(cfg, log, objective, opts)
    write_text(out, f"# motor: {motor_from}\n" + res.config.to_toml())
    start = cfg.resolved() if cfg.kind == "mhe" else cfg
    rows = []
    for name, lg in (("tuning", log), ("validation", vlog)):
        if lg is None:
            continue
        for label, c in (("start", start), ("tuned", res.config)):
            m = evaluate(c, lg, skip_s=opts.skip)
            rows.append((f"{name}: {lg.path.name}", label, m, objective.value(m)))
    console = Console(width=120) if not Console().is_terminal else Console()
    console.print(_metrics_table(f"mhe-qp tune ({cfg.kind}), {objective.describe()}", rows))
    console.print(
        f"{res.trials} trials in study {res.study_name} ({res.new_trials} new); "
        "best " + ", ".join(f"{k} = {_fmt(v)}" for k, v in sorted(res.params.items()))
    )
    console.print(f"wrote {out}")


def _study(cfg, log, objective, opts: SingleOptions):
    """The Optuna study, under a bar with the best objective when stderr is a terminal."""
    from rich.console import Console

    from mhe_qp.studies.tune import tune

    def run(on_trial=None):
        return tune(
            cfg,
            log,
            trials=opts.trials,
            timeout=opts.timeout,
            storage=opts.storage,
            study_name=opts.study_name,
            seed=opts.seed,
            objective=objective,
            on_trial=on_trial,
        )

    err = Console(stderr=True)
    if not (opts.progress and err.is_terminal):
        return run()
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("[bold]tune"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("best {task.fields[best]}"),
        TimeElapsedColumn(),
        console=err,
        transient=True,
    ) as bar:
        task = bar.add_task("tune", total=opts.trials, best="-")
        return run(lambda n, _value, best: bar.update(task, completed=n + 1, best=f"{best:.4f}"))


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _metrics_table(title: str, rows: list[tuple[str, str, dict, float | None]]):
    """Start and tuned metrics per log: θ rms and max (electrical °), speed rms (rpm)."""
    from rich.table import Table

    t = Table(title=title, header_style="bold")
    for col in ("log", "estimator", "θ rms °", "θ max °", "speed rms rpm", "objective"):
        t.add_column(col, justify="left" if col in ("log", "estimator") else "right")
    for log_name, label, m, obj in rows:

        def f(v, d=3):
            return "-" if v is None or not math.isfinite(v) else f"{v:.{d}f}"

        t.add_row(
            log_name,
            label,
            f(m["theta_rms_deg"]),
            f(m["theta_max_deg"]),
            f(m["speed_rms_rpm"]),
            f(obj, 4),
        )
    return t
