"""``mhe-qp tune``: tune an estimator's weights on a log with truth; ``--identify`` the motor."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import typer

from mhe_qp.cli._assumed import warn_default_motor
from mhe_qp.cli._config import (
    CONFIG_OPTION,
    SET_OPTION,
    EstimatorFlags,
    estimator_options,
    resolve_config_sourced,
)
from mhe_qp.errors import InvalidParameterError

__all__ = ["register"]

_HELP = """Tune an estimator's weights on a log with truth (theta_e, omega_e), with Optuna.

MHE, by default the speed-state MHE (--formulation nonlinear): nonlinear.q_diag,
nonlinear.q_psi and nonlinear.q_load (with the psi_f and load-torque states; each
log-uniform, start/1000 ... 1000*start) and nonlinear.r_var (start/100 ... 100*start).
A QP formulation (--formulation condensed, the paper's phi-form): its weights mhe.weights.*
(log-uniform, start/100 ... 100*start), pll.speed_bandwidth_hz (log-uniform 5 ... 200 Hz)
and pll.angle_output (pll | mhe).
EKF: ekf.q_diag (each log-uniform, start/1000 ... 1000*start) and ekf.r_var (start/100 ...
100*start). Objective (smaller is better), electrical degrees, after --skip (0.1 s):
theta rms + --penalty x max(0, theta max - --theta-max-bound). Seeded TPE sampler; trial 0
is the start configuration. Writes an estimator file (--config of estimate, codegen, run)
and prints the before/after table. --timeout makes the result depend on the machine's
speed (how many trials fit); without it the result depends only on the inputs and --seed.

Default objective (--objective robust): the -i logs (repeatable) and --validate logs, or
--segments of one log, are tuning and validation parts, each with its stressed copies
(--stress: the estimator's model off, J off, current glitches, an error voltage, sensor
offsets); the score is the --percentile (median) of ln(J/J_start) over them plus 10 x how far
the worst exceeds ln 1.03, plus the lost-angle share, with a prior --prior x sum (ln w -
ln w0)^2, ranges within 10x of the start and the unpaid weights set back (--revert-tol). A
result worse than the start on
validation is not written (exit 2; --write-anyway: written, exit 3). --jobs threads never
change the result; --study-out writes the study for mhe-qp report. See
mhe_qp/docs/tuning.md. --objective single: the objective above on one log.

With --identify: least-squares R, L, psi_f (with standard errors) from the sensored log,
written as a motor table (--motor of estimate; also an estimator file).
"""


def _metrics_table(title: str, rows: list[tuple[str, dict, float | None]]):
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


def register(app: typer.Typer) -> None:
    """Add the ``tune`` command to ``app``."""

    @app.command("tune", help=_HELP)
    @estimator_options(helps={"--backend": "python or c (compiles one library per trial)."})
    def tune_cmd(
        inputs: list[Path] = typer.Option(
            ...,
            "--input",
            "-i",
            help="Log with truth (CSV, .csv.gz, Parquet, .mat); repeat for several logs.",
        ),
        out: Path = typer.Option(
            ..., "--out", "-o", help="Estimator file to write (with --identify: motor table)."
        ),
        config: Path | None = CONFIG_OPTION,
        sets: list[str] = SET_OPTION,
        motor: Path | None = typer.Option(
            None,
            "--motor",
            help="Motor TOML: R, L, psi_f, pole_pairs (default: --config's [motor], else the "
            "paper's motor); written into the result.",
        ),
        trials: int = typer.Option(50, "--trials", help="Finished trials wanted in the study."),
        timeout: float | None = typer.Option(
            None, "--timeout", help="Stop after S seconds (result then depends on speed)."
        ),
        storage: str | None = typer.Option(
            None, "--storage", help="Optuna storage for a resumable study: sqlite:///tune.db."
        ),
        study_name: str | None = typer.Option(
            None, "--study-name", help="Study name in the storage (default: from the inputs)."
        ),
        validates: list[Path] = typer.Option(
            [], "--validate", help="Validation log with truth (repeatable); default: a split."
        ),
        objective_kind: str = typer.Option(
            "robust", "--objective", help="robust (parts, validation) or single (one log)."
        ),
        segments: int | None = typer.Option(
            None, "--segments", help="Parts per log (default 4 for one log, else 1)."
        ),
        percentile: float = typer.Option(
            50.0, "--percentile", help="Percentile over the parts (100: the worst part)."
        ),
        stress: str = typer.Option(
            "all",
            "--stress",
            help="Stressed copies of every part: model,inertia,glitches,voltage,offset, all "
            "or none.",
        ),
        span: float = typer.Option(
            10.0, "--span", help="Draw each weight within this factor of its start (> 1)."
        ),
        prior: float = typer.Option(
            0.005, "--prior", help="λ of the prior λ·Σ(ln w − ln w0)² (0: none)."
        ),
        lost_weight: float = typer.Option(
            1.0, "--lost-weight", help="Score added per share of parts with a lost angle."
        ),
        prune_ratio: float = typer.Option(
            2.0, "--prune-ratio", help="Prune a trial this many times worse on one part."
        ),
        revert_tol: str = typer.Option(
            "0.005",
            "--revert-tol",
            help="Set a tuned weight back to its start unless it pays this much score (none).",
        ),
        jobs: int = typer.Option(1, "--jobs", help="Worker threads (results do not depend)."),
        batch: int = typer.Option(2, "--batch", help="Trials asked per TPE round."),
        write_anyway: bool = typer.Option(
            False, "--write-anyway", help="Write a result worse on validation (exit 3)."
        ),
        study_out: Path | None = typer.Option(
            None, "--study-out", help="Study file (JSON) for mhe-qp report."
        ),
        seed: int = typer.Option(0, "--seed", help="Seed of the TPE sampler."),
        skip: float = typer.Option(0.1, "--skip", help="Convergence time not scored (s)."),
        bound: float = typer.Option(
            10.0, "--theta-max-bound", help="θ max guard of the objective (electrical °)."
        ),
        penalty: float = typer.Option(
            1.0, "--penalty", help="Objective added per degree of θ max over the bound."
        ),
        columns: str | None = typer.Option(
            None, "--columns", help="Column names of the log: t=time,i_alpha=ia,..."
        ),
        identify: bool = typer.Option(
            False, "--identify", help="Identify R, L, psi_f instead of tuning."
        ),
        window: int | None = typer.Option(
            None, "--window", help="--identify: samples per window (default: ~1/4 turn)."
        ),
        progress: bool = typer.Option(
            True, "--progress/--no-progress", help="Progress bar on stderr."
        ),
        no_check: bool = typer.Option(
            False,
            "--no-check",
            help="Tune even when the plausibility checks of a log find an error (units, zero "
            "excitation, a lagging voltage); they are then printed as warnings.",
        ),
        *,
        flags: EstimatorFlags,
    ) -> None:
        from mhe_qp.logio.atomic import check_output, write_text
        from mhe_qp.logio.logs import parse_column_map
        from mhe_qp.logio.readers import read_log
        from mhe_qp.studies.tune import Objective, evaluate, tune

        if flags.estimator not in (None, "mhe", "ekf"):
            raise InvalidParameterError(f"--estimator must be mhe or ekf, got {flags.estimator!r}")
        if objective_kind not in ("robust", "single"):
            raise InvalidParameterError(
                f"--objective must be robust or single, got {objective_kind!r}"
            )
        input = inputs[0]
        validate = validates[0] if validates else None
        for path in inputs:
            check_output(out, input_path=path, option="--out")
        from mhe_qp.logio.outputs import check_distinct

        db = storage[len("sqlite:///") :] if storage and storage.startswith("sqlite:///") else None
        ins = {"--config": config, "--motor": motor, "--storage": db}
        ins.update({f"--input {p}": p for p in inputs})
        ins.update({f"--validate {p}": p for p in validates})
        check_distinct({"--out": out, "--study-out": study_out}, ins)
        colmap = parse_column_map(columns)
        cfg, motor_from = resolve_config_sourced(
            config,
            sets,
            motor=motor,
            motor_required=("R", "L", "psi_f", "pole_pairs"),
            flags=flags,
        )
        i_max, u_max = cfg.resolved_limits()
        log_ts = None if cfg.ts == "auto" else float(cfg.ts)
        if not identify:  # units and alignment against the motor (identify is finding it)
            from mhe_qp.cli._plausible import run_gate

            for path in (*inputs, *validates):
                run_gate(
                    path, cfg.motor, ts=log_ts, columns=colmap,
                    on_error="warn" if no_check else "raise",
                )  # fmt: skip
        log = read_log(
            input, columns=colmap, require_truth=True, ts=log_ts, i_max=i_max, u_max=u_max
        )
        if identify:
            _identify(log, cfg, out, input, window, motor_from)
            warn_default_motor(motor_from, cfg.motor)
            return
        objective = Objective(skip_s=skip, theta_max_bound_deg=bound, penalty_per_deg=penalty)

        def read(path):
            return read_log(
                path, columns=colmap, require_truth=True, ts=log_ts, i_max=i_max, u_max=u_max
            )

        vlog = read(validate) if validate is not None else None
        from rich.console import Console

        err = Console(stderr=True)

        def run(on_trial=None):
            return tune(
                cfg,
                log,
                trials=trials,
                timeout=timeout,
                storage=storage,
                study_name=study_name,
                seed=seed,
                objective=objective,
                on_trial=on_trial,
            )

        short_note = None
        if objective_kind == "robust" and _too_short_to_split(
            log, inputs, validates, segments, skip
        ):
            objective_kind = "single"  # said after the work, so that an error stays one line
            short_note = (
                f"mhe-qp: warning: {input.name} is too short for a tuning/validation split "
                f"(two parts of {skip:g} s + 50 ms); tuned on the whole log, no validation"
            )
        if objective_kind == "robust" and timeout is not None:
            raise InvalidParameterError(
                "--timeout applies to --objective single; the default objective runs --trials "
                "trials (its result never depends on the machine's speed)"
            )
        if objective_kind == "robust":
            from mhe_qp.cli._tune_parts import PartsOptions, run_parts

            opts = PartsOptions(
                segments,
                percentile,
                prior,
                lost_weight,
                prune_ratio,
                jobs,
                batch,
                trials,
                seed,
                storage,
                study_name,
                write_anyway,
                study_out,
                revert_tol,
                stress,
                span,
            )
            logs = [log, *(read(p) for p in inputs[1:])]
            vlogs = [vlog, *(read(p) for p in validates[1:])] if vlog is not None else []
            code = run_parts(cfg, logs, vlogs, out, objective, opts, None, motor_from)
            warn_default_motor(motor_from, cfg.motor)
            if code:
                raise SystemExit(code)
            return
        if progress and err.is_terminal:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
            )

            with Progress(
                TextColumn("[bold]tune"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("best {task.fields[best]}"),
                TimeElapsedColumn(),
                console=err,
                transient=True,
            ) as bar:
                task = bar.add_task("tune", total=trials, best="-")
                res = run(
                    lambda n, _value, best: bar.update(task, completed=n + 1, best=f"{best:.4f}")
                )
        else:
            res = run()
        write_text(out, f"# motor: {motor_from}\n" + res.config.to_toml())
        start = cfg.resolved() if cfg.kind == "mhe" else cfg
        rows = []
        for name, lg in (("tuning", log), ("validation", vlog)):
            if lg is None:
                continue
            for label, c in (("start", start), ("tuned", res.config)):
                m = evaluate(c, lg, skip_s=skip)
                rows.append((f"{name}: {lg.path.name}", label, m, objective.value(m)))
        console = Console(width=120) if not Console().is_terminal else Console()
        console.print(_metrics_table(f"mhe-qp tune ({cfg.kind}), {objective.describe()}", rows))
        console.print(
            f"{res.trials} trials in study {res.study_name} ({res.new_trials} new); "
            "best " + ", ".join(f"{k} = {_fmt(v)}" for k, v in sorted(res.params.items()))
        )
        console.print(f"wrote {out}")
        if short_note:
            typer.echo(short_note, err=True)
        warn_default_motor(motor_from, cfg.motor)

    def _too_short_to_split(log, inputs, validates, segments, skip: float) -> bool:
        if len(inputs) + len(validates) > 1 or segments is not None:
            return False
        return log.t.shape[0] * log.ts < 2 * (skip + 0.05 + log.ts)

    def _fmt(v) -> str:
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    def _identify(log, cfg, out: Path, input: Path, window: int | None, motor_from: str) -> None:
        from rich.console import Console
        from rich.table import Table

        from mhe_qp.logio.atomic import write_text
        from mhe_qp.studies.identify import identify_motor, motor_toml

        assert log.theta_e is not None and log.omega_e is not None
        r = identify_motor(log.i, log.u, log.theta_e, log.omega_e, log.ts, window=window)
        text = motor_toml(r, cfg.motor, source=str(input))
        write_text(out, f"# motor: pole_pairs, J, rated_rpm from {motor_from}\n" + text)
        t = Table(title=f"mhe-qp tune --identify: {input.name}", header_style="bold")
        for col in ("parameter", "estimate", "std error", "relative", "start config"):
            t.add_column(col, justify="left" if col == "parameter" else "right")
        for name, unit, v, se, v0 in (
            ("R", "Ω", r.R, r.se_R, cfg.motor.R),
            ("L", "H", r.L, r.se_L, cfg.motor.L),
            ("psi_f", "Wb", r.psi_f, r.se_psi_f, cfg.motor.psi_f),
        ):
            t.add_row(f"{name} ({unit})", f"{v:.6g}", f"{se:.3g}", f"{se / abs(v):.2%}", f"{v0:g}")
        console = Console(width=120) if not Console().is_terminal else Console()
        console.print(t)
        console.print(
            f"{r.rows // 2} windows of {r.window} samples; residual rms {r.residual_rms_v:.4g} V;"
            f" condition {r.condition:.3g}"
        )
        from mhe_qp.studies.motor_changes import change_lines, with_identified

        new = with_identified(cfg.motor, {"R": r.R, "L": r.L, "psi_f": r.psi_f})
        how = dict.fromkeys(("R", "L", "psi_f"), "least squares on the sensored log")
        for line in change_lines(cfg.motor, new, how, source=motor_from):
            console.print(line, highlight=False)
        console.print(f"wrote {out}")
        sys.stdout.flush()
