"""``mhe-qp run``: simulate a drive scenario (TOML) and write traces, plots and metrics."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from mhe_qp.cli._assumed import DEFAULT_MOTOR_SOURCE, motor_record, warn_default_motor

__all__ = ["register", "run_line"]

#: Console width when stdout/stderr is a file or a pipe (rich would use 80 columns).
_PIPE_WIDTH = 160

_COLUMNS = (
    "estimator",
    "closing",
    "θ mean",
    "θ rms",
    "θ max",
    "speed rms (rpm)",
    "lost",
    "lowest rpm",
    "step (µs)",
)


def _seconds(v: float | None) -> str:
    return "—" if v is None else f"{v:.4g} s"


def run_line(r: dict) -> str:
    """One line per run of the scenario: closing estimator, switch and loss times, speed."""
    switch = (
        "no switch" if r["switch_time_s"] is None else f"switch at {_seconds(r['switch_time_s'])}"
    )
    lost = "not lost" if r["lost_time_s"] is None else f"lost at {_seconds(r['lost_time_s'])}"
    return (
        f"run closed by {r['closing']}: {switch}, {lost}, "
        f"real-time factor {r['real_time_factor']:.3f}"
    )


def _metrics_table(name: str, m: dict):
    """``run``'s table: per estimator the θ errors (electrical °), speed rms, loss, step time."""
    from rich.table import Table

    table = Table(
        title=f"{name}: errors over t = {m['window_s'][0]:g} … {m['window_s'][1]:g} s "
        "(θ in electrical degrees)"
    )
    for col in _COLUMNS:
        table.add_column(col, justify="left" if col in ("estimator", "closing") else "right")

    def f(v: float | None, fmt: str = ".3f") -> str:
        return "—" if v is None else format(v, fmt)

    for nm, e in m["estimators"].items():
        th = e["theta_err_deg"]
        table.add_row(
            nm,
            e["closing"],
            f(th["mean"]),
            f(th["rms"]),
            f(th["max"]),
            f(e["speed_err_rpm"]["rms"], ".2f"),
            "yes" if e["lost_control"] else "no",
            f(e["lowest_stable_rpm"], ".0f"),
            f(e["step_us"]["median"], ".1f"),
        )
    return table


def run(
    scenario: str = typer.Argument(
        ..., help="Scenario TOML file, or a shipped scenario name (fig3 … fig9)."
    ),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="Directory for traces (NPZ), plots (PNG) and metrics JSON."
    ),
    json_path: Path | None = typer.Option(None, "--json", help="Write the metrics JSON here."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
) -> None:
    """Run a closed-loop drive scenario: MHE vs EKF, PI or FCS-MPC, V/f start-up."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from mhe_qp.logio.atomic import check_output, check_output_dir
    from mhe_qp.scenarios.runner import load_scenario, run_scenario, write_outputs

    # outputs are checked before the scenario runs (as ``estimate`` does)
    if out is not None:
        check_output_dir(out, option="--out")
    if json_path is not None:
        check_output(json_path, option="--json")
    sc = load_scenario(scenario)
    if out is not None and json_path is None and out.is_dir():
        check_output(out / f"{sc.name}_metrics.json", option="--out")
    from mhe_qp.logio.outputs import check_distinct

    metrics_in_out = None if out is None else out / f"{sc.name}_metrics.json"
    check_distinct({"--json": json_path, "--out": metrics_in_out}, {"scenario": sc.source})
    console = Console(stderr=True)
    if not console.is_terminal:  # files and pipes get whole lines, not 80 columns
        console = Console(stderr=True, width=_PIPE_WIDTH)
    if quiet:
        outcome = run_scenario(sc)
    else:
        with Progress(
            TextColumn(f"[bold]{sc.name}"),
            BarColumn(),
            TextColumn("{task.percentage:>3.0f}%"),
            TimeElapsedColumn(),
            console=console,
        ) as bar:
            task = bar.add_task("run", total=1.0)
            outcome = run_scenario(sc, progress=lambda f: bar.update(task, completed=f))
    motor_from = _scenario_motor_source(sc.source)
    outcome.metrics["motor"] = motor_record(sc.config.motor, motor_from)
    written = write_outputs(outcome, out, json_path)
    m = outcome.metrics
    table = _metrics_table(sc.name, m)
    stdout = Console()
    if not stdout.is_terminal:
        stdout = Console(width=_PIPE_WIDTH)
    stdout.print(table)
    for r in m["runs"]:
        console.print(run_line(r))
    for p in written:
        console.print(f"wrote {p}")
    if out is None and json_path is None:
        typer.echo(json.dumps(m, indent=2))
    warn_default_motor(motor_from, sc.config.motor, how="add a [motor] table to the scenario")


def register(app: typer.Typer) -> None:
    """Add the ``run`` command to ``app``."""
    app.command("run")(run)


def _scenario_motor_source(path: str) -> str:
    """``"FILE [motor]"`` when the scenario file has a motor table, else the built-in default."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    try:
        has = "motor" in tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        has = False
    return f"{path} [motor]" if has else DEFAULT_MOTOR_SOURCE
