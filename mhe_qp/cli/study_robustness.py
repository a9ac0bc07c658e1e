"""``mhe-qp study robustness``: the Monte Carlo study of :mod:`mhe_qp.studies.robustness`."""

from __future__ import annotations

import os
from pathlib import Path

import typer

from mhe_qp.cli._folders import (
    PLOTS_OPTION,
    PROGRESS_OPTION,
    SCHEDULER_OPTION,
    SHOW_SPEC_OPTION,
    run_with_progress,
)

__all__ = ["register"]

_HELP = """Monte Carlo robustness study: randomised drive logs, every estimator on each.

Motors from 50 W servos to 5 kW machines (1-8 pole pairs), T_s 50-200 us, eight speed
profiles, any initial angle, sensor noise/offset/gain and ADC quantisation, dead time and its
compensation error (5 % of the runs on the switching-level inverter), +-20 % model error,
horizons 1-20, double and float C (mhe_qp/studies/robustness_draw.py states it all).
Without SPEC.toml the built-in spec (--show-spec): 2000 runs, the default estimator at N = 2
and at the drawn N, and the EKF. Runs go to Dask (--workers local processes or --scheduler);
every draw comes from the seed, so the results do not depend on the workers; each finished
run is one Parquet file in OUT/runs, a rerun resumes. Then a table per estimator (lost angle:
|e| > 5 deg for more than 10 ms after 0.1 s; persistent bias: |mean e| over the last 0.1 s >
0.5 deg; theta rms/max percentiles; the trust signal's calibration), OUT/robustness.json and
three PNG plots. --quick: 40 runs (CI)."""


def robustness(
    spec_path: Path | None = typer.Argument(None, metavar="[SPEC.toml]", help="Study spec."),
    out: Path = typer.Option(Path("robustness_study"), "--out", "-o", help="Results folder."),
    quick: bool = typer.Option(False, "--quick", help="40 short runs of one build (CI)."),
    workers: int = typer.Option(
        min(os.cpu_count() or 1, 2), "--workers", help="Local Dask workers (0: no Dask)."
    ),
    scheduler: str | None = SCHEDULER_OPTION,
    plots: bool = PLOTS_OPTION,
    show_spec: bool = SHOW_SPEC_OPTION,
    force: bool = typer.Option(
        False, "--force", help="Move a foreign OUT's contents aside instead of refusing."
    ),
    progress: bool = PROGRESS_OPTION,
    finished_only: bool = typer.Option(
        False,
        "--finished-only",
        help="Run nothing: the summary, plots and tables of the runs OUT holds (of the spec "
        "its spec.json records, SPEC and --quick ignored), with how many of that spec's "
        "runs they are.",
    ),
) -> None:
    import time

    from mhe_qp.studies.robustness import DEFAULT_SPEC, load_spec, run_study, spec_document
    from mhe_qp.studies.robustness_summary import plot_files, write_summary
    from mhe_qp.studies.robustness_table import print_tables
    from mhe_qp.studies.sweep import check_workers

    if show_spec:
        typer.echo(DEFAULT_SPEC, nl=False)
        return
    check_workers(workers)
    spec, ests = load_spec(spec_path, quick=quick)
    if finished_only:
        _finished_only(out, plots)
        return
    t0 = time.perf_counter()
    kwargs = {"workers": workers, "scheduler": scheduler, "force": force}
    res = run_with_progress(
        "robustness", lambda **kw: run_study(spec, ests, out, **kwargs, **kw), show=progress
    )
    wall = time.perf_counter() - t0
    rows = res.rows
    paths = [write_summary(rows, out, spec_document(spec, ests))]
    if plots:
        paths += plot_files(rows, out)
    print_tables(rows, title=f"mhe-qp study robustness: {res.tasks} runs (seed {spec.seed})")
    rate = f"{60 * res.ran / wall:.0f} runs/min" if res.ran and wall > 0 else "nothing to run"
    where = scheduler or (f"{workers} local workers" if workers else "in process")
    typer.echo(
        f"{res.ran} runs done now, {res.done_before} already finished; {wall:.1f} s "
        f"({rate}, {where}, compiling included)"
    )
    typer.echo(f"wrote {out / 'runs'}/ ({res.tasks} files), " + ", ".join(map(str, paths)))


def register(study: typer.Typer) -> None:
    """Add ``robustness`` to the ``study`` command group."""
    study.command("robustness", help=_HELP)(robustness)


def _finished_only(out: Path, plots: bool) -> None:
    """``--finished-only``: the outputs of the runs OUT holds, of the spec it records.

    The folder holds the runs of one spec only (a study refuses a folder of another), so its
    rows are that spec's, whatever the code's defaults are now.
    """
    import json

    from mhe_qp.errors import InvalidParameterError
    from mhe_qp.studies.robustness_summary import plot_files, write_summary
    from mhe_qp.studies.robustness_table import print_tables
    from mhe_qp.studies.sweep import read_results

    try:
        doc = json.loads((out / "spec.json").read_text(encoding="utf-8"))
        total = int(doc["spec"]["runs"])
    except (OSError, ValueError, KeyError, TypeError):
        raise InvalidParameterError(f"--out {out}: not a robustness study's folder") from None
    rows = read_results(out) if (out / "runs").is_dir() else []
    if not rows or doc.get("kind") != "mhe-qp robustness spec":
        raise InvalidParameterError(f"--out {out}: no finished run of a robustness study")
    paths = [write_summary(rows, out, doc)] + (plot_files(rows, out) if plots else [])
    runs = len({r["run"] for r in rows})
    print_tables(rows, title=f"mhe-qp study robustness: {runs} of {total} runs finished")
    typer.echo(f"{runs} of {total} runs finished; wrote " + ", ".join(map(str, paths)))
