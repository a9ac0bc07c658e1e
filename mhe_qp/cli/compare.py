"""``mhe-qp compare``: every formulation × solver × horizon, timed and cross-checked.

Prints the study's summary by default (per formulation and horizon the fastest correct
solver, its time and its margin over the next; the solvers correct nowhere, with why);
``--all`` prints the full table. The JSON (``--json``) is the same either way.

The formulations are the QP ones and the nonlinear (speed-state) one, whose QPs are the
real-time iteration's, recorded from a run of the estimator
(:mod:`mhe_qp.solvers_compare.harness`). With ``--config`` an estimator file's weights (its
``[nonlinear]`` table, but ``iterations``, for ``mhe.formulation = "nonlinear"``) apply to its
formulation.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from mhe_qp.cli._lists import int_list
from mhe_qp.errors import InvalidParameterError
from mhe_qp.logio.atomic import check_output

__all__ = ["compare", "register"]


def _list_solvers(console: Console) -> None:
    """``--list``: one line per solver (name, family, QP kinds, description), the formulations."""
    from mhe_qp.solvers import SOLVERS
    from mhe_qp.solvers_compare.harness import compare_formulations

    for name, b in SOLVERS.items():
        kinds = ",".join(sorted(k.value for k in b.accepts))
        console.print(f"{name:24s} {b.family:15s} {kinds:35s} {b.description}")
    console.print("formulations: " + ", ".join(compare_formulations()))


def _check_outputs(json_path: Path | None, plot: Path | None) -> None:
    """Refuse a ``--plot`` that is not a PNG and outputs that cannot be written."""
    if plot is not None and plot.suffix.lower() != ".png":
        raise InvalidParameterError(f"--plot must name a .png file, got {str(plot)!r}")
    for opt, p in (("--json", json_path), ("--plot", plot)):
        if p is not None and not p.parent.resolve().is_dir():
            raise InvalidParameterError(f"{opt}: folder {str(p.parent)!r} does not exist")
        if p is not None:  # writable, not read-only, not a folder: before the sweep
            check_output(p, option=opt)


def _config_weights(est) -> dict[str, dict]:
    """``--config``: the weights of its formulation, keyed by the formulation's name."""
    from mhe_qp.estimators.registry import formulation_info

    if est.kind == "mhe" and formulation_info(est.mhe.formulation).kind == "nonlinear":
        return {est.mhe.formulation: est.nonlinear.model_dump(mode="json", exclude={"iterations"})}
    if est.mhe.weights:
        return {est.mhe.formulation: dict(est.mhe.weights)}
    return {}


def _run_with_bar(config):
    """:func:`~mhe_qp.solvers_compare.harness.run_compare` under a transient progress bar."""
    from mhe_qp.solvers_compare.harness import run_compare

    total = len(config.horizons) * len(config.formulations) * (len(config.solvers) + 1)
    with Progress(
        TextColumn("[progress.description]{task.description:<40}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=True,
    ) as bar:
        task = bar.add_task("compare", total=total)
        return run_compare(
            config, progress=lambda d, a: bar.update(task, description=d[:40], advance=a)
        )


_CMP_RPM = typer.Option(
    None, help="Speed of the simulated run (mechanical rpm); default half the rated speed."
)
_CMP_MOTOR = typer.Option(
    None, "--motor", help="Motor TOML: simulated motor and estimator model (default: paper's)."
)
_CMP_CONFIG_PATH = typer.Option(
    None,
    "--config",
    help="Estimator file: its motor, ts and the weights of its formulation are used.",
)
_CMP_BUDGET = typer.Option(0.4, help="Time budget of one (formulation, solver, horizon) sweep (s).")
_CMP_SHOW_ALL = typer.Option(
    False, "--all", help="The full table (every formulation × solver × horizon)."
)


def compare(
    horizons: str = typer.Option("1,2,5,10,20", help="Comma-separated horizons N (1 … 500)."),
    solvers: str = typer.Option("all", help="'all' or comma-separated solver names."),
    formulations: str = typer.Option("all", help="'all' or comma-separated formulations."),
    windows: int = typer.Option(200, help="Distinct windows per horizon."),
    rpm: float | None = _CMP_RPM,
    motor: Path | None = _CMP_MOTOR,
    ts: float | None = typer.Option(None, "--ts", help="Sample time (s); default 1e-4."),
    config_path: Path | None = _CMP_CONFIG_PATH,
    repeats: int = typer.Option(3, help="Timed solves per window."),
    seed: int = typer.Option(0, help="Seed of the simulation and the priors."),
    budget: float = _CMP_BUDGET,
    json_path: Path | None = typer.Option(None, "--json", help="Write the results as JSON."),
    plot: Path | None = typer.Option(None, help="Write solve time vs N as a PNG."),
    list_solvers: bool = typer.Option(False, "--list", help="List solvers and formulations."),
    show_all: bool = _CMP_SHOW_ALL,
) -> None:
    """Compare QP solvers on every MHE formulation at each horizon: time, success, agreement."""
    from mhe_qp.solvers import available_solvers
    from mhe_qp.solvers_compare.harness import CompareConfig, compare_formulations, parse_names
    from mhe_qp.solvers_compare.report import (
        make_summary_tables,
        make_table,
        write_json,
        write_plot,
    )

    console = Console()
    if not console.is_terminal:  # files and pipes get the whole table, not 80 columns
        console = Console(width=170)
    if list_solvers:
        _list_solvers(console)
        return
    _check_outputs(json_path, plot)
    from mhe_qp.cli._assumed import motor_record, warn_default_motor
    from mhe_qp.cli._config import resolve_config_sourced
    from mhe_qp.estimators.config import DEFAULT_TS
    from mhe_qp.logio.outputs import check_distinct

    check_distinct(
        {"--json": json_path, "--plot": plot}, {"--motor": motor, "--config": config_path}
    )
    est, motor_from = resolve_config_sourced(config_path, motor=motor, ts=ts)
    ts_used = est.resolved_ts(DEFAULT_TS)
    ts_source = "given" if ts is not None else ("estimator file" if est.ts != "auto" else "default")
    weights = _config_weights(est) if config_path is not None else {}
    rpm_used = 0.5 * est.motor.rated_rpm if rpm is None else rpm
    config = CompareConfig(
        horizons=int_list(horizons, "--horizons"),
        solvers=parse_names(solvers, available_solvers(), "solver"),
        formulations=parse_names(formulations, compare_formulations(), "formulation"),
        windows=windows,
        rpm=rpm_used,
        repeats=repeats,
        seed=seed,
        budget_s=budget,
        motor=est.motor,
        ts=ts_used,
        weights=weights,
    )
    result = _run_with_bar(config)
    if show_all:
        console.print(make_table(result))
    else:
        for table in make_summary_tables(result):
            console.print(table)
    m = est.motor
    console.print(
        f"{len(result.results)} combinations in {result.elapsed_s:.1f} s; "
        f"{len(result.skipped)} skipped (solver does not accept the QP kind); "
        f"T_s = {ts_used:g} s ({ts_source}), {rpm_used:g} rpm, motor R = {m.R:g} Ω, "
        f"L = {m.L:g} H, psi_f = {m.psi_f:g} Wb, p = {m.pole_pairs}"
    )
    if json_path is not None:
        write_json(result, json_path, extra={"motor": motor_record(est.motor, motor_from)})
        console.print(f"wrote {json_path}")
    if plot is not None:
        write_plot(result, plot)
        console.print(f"wrote {plot}")
    warn_default_motor(motor_from, est.motor)


def register(app: typer.Typer) -> None:
    """Add ``compare`` to the CLI."""
    app.command("compare")(compare)
