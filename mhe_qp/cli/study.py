"""``mhe-qp study``: the horizon study and the estimator battery.

``horizon``: MHE accuracy and step time against N at several speeds; ``estimators``: the
estimator battery (:mod:`scenarios.battery`); ``robustness``: the Monte Carlo robustness study
(:mod:`mhe_qp.cli.study_robustness`).
"""

from __future__ import annotations

from pathlib import Path

import typer

from mhe_qp.cli._config import (
    CONFIG_OPTION,
    SET_OPTION,
    EstimatorFlags,
    estimator_options,
    resolve_config_sourced,
)
from mhe_qp.cli._folders import check_folder_outputs, claim_folder
from mhe_qp.errors import InvalidParameterError

__all__ = ["register"]


def _numbers(text: str, kind: type, noun: str) -> list:
    """``"1,2,5"`` → a list of ``kind``; the refusal names the ``noun`` it expected."""
    try:
        return [kind(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InvalidParameterError(
            f"expected a comma-separated list of {noun}, got {text!r}"
        ) from None


def _ints(text: str) -> list[int]:
    return _numbers(text, int, "integers")


def _floats(text: str) -> list[float]:
    return _numbers(text, float, "numbers")


_FORCE = typer.Option(
    False,
    "--force",
    help="--out holds files it did not write (or another study's): move them aside "
    "into OUT.moved-<date> (nothing is deleted) instead of refusing.",
)


def horizon(
    ctx: typer.Context,
    horizons: str = typer.Option("1,2,3,5,10,20", "--horizons", help="Horizons N."),
    rpm: str = typer.Option("70,170,500,1000", "--rpm", help="Mechanical speeds (rpm)."),
    config: Path | None = CONFIG_OPTION,
    sets: list[str] = SET_OPTION,
    duration: float = typer.Option(0.6, "--duration", help="Simulated time per speed (s)."),
    load: float = typer.Option(0.2, "--load", help="Load torque (N·m)."),
    controller: str = typer.Option("pi", "--controller", help="pi or mpc."),
    out: Path = typer.Option(Path("horizon_study"), "--out", "-o", help="Output directory."),
    force: bool = _FORCE,
    *,
    flags: EstimatorFlags,
) -> None:
    """θ/ω error and step time against N at each speed: table, JSON and one PNG."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn

    from mhe_qp.scenarios.study import horizon_study, write_study

    # the outputs are checked before the study runs (as ``estimate`` does)
    check_folder_outputs(out, ("horizon_study.json", "horizon_study.png"))
    cfg, motor_from = resolve_config_sourced(config, sets, flags=flags)
    cfg = cfg.resolved()
    formulation, solver, backend = cfg.mhe.formulation, cfg.mhe.solver, cfg.backend
    spec = {
        "horizons": _ints(horizons),
        "rpm": _floats(rpm),
        "estimator": cfg.to_dict(),
        "duration": duration,
        "load": load,
        "controller": controller,
    }
    claim_folder(ctx, out, command="study horizon", spec=spec, force=force)
    console = Console(stderr=True)
    with Progress(TextColumn("horizon study"), BarColumn(), console=console) as bar:
        task = bar.add_task("study", total=1.0)
        res = horizon_study(
            _ints(horizons),
            _floats(rpm),
            estimator=cfg,
            duration=duration,
            load=load,
            current_controller=controller,
            progress=lambda f: bar.update(task, completed=f),
        )
    table = _horizon_table(res["rows"], f"horizon study ({formulation}/{solver}, {backend})")
    stdout = Console()
    if not stdout.is_terminal:  # files and pipes get the whole table, not 80 columns
        stdout = Console(width=160)
    stdout.print(table)
    write_study(res, out / "horizon_study.json", out / "horizon_study.png")
    console.print(f"wrote {out / 'horizon_study.json'} and {out / 'horizon_study.png'}")
    from mhe_qp.cli._assumed import warn_default_motor

    how = "no motor given: set [motor] in --config FILE or --set 'motor={R=…, L=…}'"
    warn_default_motor(motor_from, cfg.motor, how=how)


def _horizon_table(rows: list[dict], title: str):
    """``study horizon``'s table: per speed and N, θ mean and rms (°e), speed rms, step time."""
    from rich.table import Table

    table = Table(title=title)
    for col in ("rpm", "N", "θ mean (°e)", "θ rms (°e)", "speed rms (rpm)", "step (µs)"):
        table.add_column(col, justify="right")

    def f(v: float | None, fmt: str) -> str:
        return "—" if v is None else format(v, fmt)

    for r in rows:
        th = r["theta_err_deg"]
        table.add_row(
            f"{r['rpm']:g}",
            "EKF" if r["horizon"] is None else str(r["horizon"]),
            f(th["mean"], ".3f"),
            f(th["rms"], ".3f"),
            f(r["speed_err_rpm"]["rms"], ".2f"),
            f(r["step_us"]["median"], ".1f"),
        )
    return table


def estimators(
    ctx: typer.Context,
    quick: bool = typer.Option(
        False, "--quick", help="Shorter logs (0.3 s; reversals 0.5 s), 2-point EKF grid."
    ),
    out: Path = typer.Option(Path("estimator_battery"), "--out", "-o", help="Output directory."),
    force: bool = _FORCE,
    config: list[Path] = typer.Option(
        None, "--config", help="An estimator file to add to the battery (repeatable)."
    ),
    workers: int = typer.Option(2, "--workers", help="Processes (results do not depend)."),
    seeds: str = typer.Option(
        "1-8",
        "--seeds",
        help="Noise seeds of every case, pooled: a range 1-8 or a list 1,5,8; the EKF is "
        "tuned on the first.",
    ),
    salient: bool = typer.Option(
        False, "--salient", help="The salient set: interior PM motor cases (docs/salient.md)."
    ),
) -> None:
    """Every estimator on the battery's logs: table (best per case bold), JSON and PNG."""
    from rich.console import Console

    from mhe_qp.errors import MheQpError
    from mhe_qp.estimators.config import EstimatorConfig
    from mhe_qp.estimators.factory import build_estimator
    from mhe_qp.scenarios.battery import battery, report_lines, write_results

    check_folder_outputs(out, ("battery.json", "battery.md", "battery.png"))
    if workers < 1:
        raise InvalidParameterError(f"--workers must be >= 1, got {workers}")
    seed_list = _seeds(seeds)
    extra = {}
    for p in config or []:
        name = p.stem
        if name in extra:
            raise InvalidParameterError(f"--config: two estimator files named {name!r}")
        extra[name] = cfg = EstimatorConfig.from_toml(p)
        try:  # refuse a file the battery cannot build now, not after the logs are made
            build_estimator(cfg, ts=cfg.resolved_ts())
        except MheQpError as exc:
            raise InvalidParameterError(f"{p}: {exc}") from None
    spec = {
        "quick": quick,
        "salient": salient,
        "seeds": list(seed_list),
        "extra": {name: c.to_dict() for name, c in extra.items()},
    }
    claim_folder(ctx, out, command="study estimators", spec=spec, force=force)
    console = Console(stderr=True)
    res = battery(
        quick, extra=extra, workers=workers, progress=console.print, seeds=seed_list,
        salient=salient,
    )  # fmt: skip
    typer.echo("\n".join(report_lines(res)))
    paths = write_results(res, out)
    console.print(f"wrote {', '.join(str(p) for p in paths)} ({res['wall_s']:.0f} s)")


def register(app: typer.Typer) -> None:
    """Add the ``study`` command group (``study horizon``, ``study estimators``) to ``app``."""
    study = typer.Typer(help="Studies on the closed-loop drive.", no_args_is_help=True)
    app.add_typer(study, name="study")
    from mhe_qp.cli.study_robustness import register as register_robustness

    register_robustness(study)  # ``study robustness`` (mhe_qp/cli/study_robustness.py)

    study.command("horizon")(estimator_options("--formulation", "--solver", "--backend")(horizon))

    study.command("estimators")(estimators)


def _seeds(text: str) -> tuple[int, ...]:
    """``--seeds``: ``a-b`` (inclusive) or ``a,b,…``; non-negative integers, no repeats."""
    t = text.strip()
    try:
        if "-" in t and "," not in t:
            a, b = (int(v) for v in t.split("-", 1))
            out = tuple(range(a, b + 1))
        else:
            out = tuple(int(v) for v in t.split(","))
    except ValueError:
        out = ()
    if not out or min(out) < 0 or len(set(out)) != len(out):
        raise InvalidParameterError(
            f"--seeds must be a range like 1-8 or a list like 1,5,8 of distinct non-negative "
            f"integers, got {text!r}"
        )
    return out
