"""``mhe-qp sweep``: drive conditions × estimators on Dask, results in a Parquet dataset."""

from __future__ import annotations

import math
import os
from pathlib import Path

import typer

from mhe_qp.cli._folders import (
    PLOTS_OPTION,
    PROGRESS_OPTION,
    SCHEDULER_OPTION,
    SHOW_SPEC_OPTION,
    claim_folder,
    run_with_progress,
)

__all__ = ["register"]

_HELP = """Robustness sweep: drive conditions x estimators on Dask, results as Parquet.

Conditions: speed, load, noise, dead time, R/L/psi_f errors and seeds, as a grid or Monte
Carlo (SPEC.toml; without it a built-in spec of 216 runs, about a minute on two cores;
--show-spec prints it). Each run simulates a sensored-bench log, runs every estimator on it
and scores it after 0.1 s (theta rms/max, speed rms, lost angle: |theta error| > 90 deg for
more than 10 ms). Runs go to Dask (a local cluster of --workers processes, or --scheduler);
every seed comes from the spec, so the results do not depend on the workers. Each finished
run is one Parquet file in OUT/runs, written atomically; a rerun of the same spec skips
finished runs, another spec (or a folder of other files) is refused unless --force. Then
a summary per estimator, OUT/summary.json and one PNG per swept condition."""


def sweep_cmd(
    ctx: typer.Context,
    spec_path: Path | None = typer.Argument(None, metavar="[SPEC.toml]", help="Sweep spec."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Results folder."),
    workers: int = typer.Option(
        min(os.cpu_count() or 1, 2),
        "--workers",
        help="Local Dask worker processes (0: no Dask, run in this process).",
    ),
    scheduler: str | None = SCHEDULER_OPTION,
    plots: bool = PLOTS_OPTION,
    show_spec: bool = SHOW_SPEC_OPTION,
    progress: bool = PROGRESS_OPTION,
    force: bool = typer.Option(
        False,
        "--force",
        help="OUT holds files of another spec or not a sweep's: move them aside into "
        "OUT.moved-<date> (nothing is deleted) instead of refusing.",
    ),
) -> None:
    import time

    from rich.console import Console

    from mhe_qp.errors import InvalidParameterError
    from mhe_qp.logio.outputs import check_distinct
    from mhe_qp.studies.sweep import (
        DEFAULT_SPEC,
        check_workers,
        load_spec,
        run_sweep,
        spec_document,
        write_plots,
        write_summary,
    )

    if show_spec:
        typer.echo(DEFAULT_SPEC, nl=False)
        return
    if out is None:
        raise InvalidParameterError("--out DIR is required")
    check_workers(workers)
    spec, ests = load_spec(spec_path)
    check_distinct({"--out": out}, {"SPEC": spec_path})
    # held until the command ends: a second sweep into OUT refuses; another spec's runs
    # (or the user's files) are never deleted
    claim_folder(ctx, out, command="sweep", spec=spec_document(spec, ests), force=force)
    t0 = time.perf_counter()
    res = run_with_progress(
        "sweep",
        lambda **kw: run_sweep(spec, ests, out, workers=workers, scheduler=scheduler, **kw),
        show=progress,
    )
    wall = time.perf_counter() - t0
    rows = res.rows
    write_summary(rows, out, spec)
    pngs = write_plots(rows, out) if plots else []
    console = Console(width=120) if not Console().is_terminal else Console()
    console.print(
        _summary_table(rows, f"mhe-qp sweep: {res.tasks} runs ({spec.mode}), θ after 0.1 s")
    )
    rate = f"{60 * res.ran / wall:.0f} runs/min" if res.ran and wall > 0 else "nothing to run"
    where = scheduler or (f"{workers} local workers" if workers else "in process")
    console.print(
        f"{res.ran} runs done now, {res.done_before} already finished; {wall:.1f} s "
        f"({rate}, {where})"
    )
    console.print(f"wrote {out / 'runs'}/ ({res.tasks} files), {out / 'summary.json'}")
    for p in pngs:
        console.print(f"wrote {p}")
    if not spec.motor:  # the simulated motor, which the estimators' models start from
        from mhe_qp.cli._assumed import DEFAULT_MOTOR_SOURCE, warn_default_motor

        how = "add a [motor] table to the sweep spec for yours"
        warn_default_motor(DEFAULT_MOTOR_SOURCE, how=how)


def _summary_table(rows: list[dict], title: str):
    """The sweep's table: one row per estimator (θ rms median and worst, lost angle, errors)."""
    from rich.table import Table

    from mhe_qp.studies.sweep import summarise

    t = Table(title=title, header_style="bold")
    for col in ("estimator", "runs", "θ rms median °", "θ rms worst °", "lost angle", "errors"):
        t.add_column(col, justify="left" if col == "estimator" else "right")

    def f(v):
        return "-" if v is None or not math.isfinite(v) else f"{v:.3f}"

    for s in summarise(rows):
        t.add_row(
            s["estimator"],
            str(s["runs"]),
            f(s["theta_rms_median_deg"]),
            f(s["theta_rms_worst_deg"])
            + (f" (run {s['worst_run']})" if s["worst_run"] is not None else ""),
            f"{100 * s['lost_share']:.0f} %",
            str(s["errors"]),
        )
    return t


def register(app: typer.Typer) -> None:
    """Add the ``sweep`` command to ``app``."""
    app.command("sweep", help=_HELP)(sweep_cmd)
