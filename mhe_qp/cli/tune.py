"""``mhe-qp tune``: tune an estimator's weights on a log with truth; ``--identify`` the motor."""

from __future__ import annotations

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
from mhe_qp.cli._folders import PROGRESS_OPTION
from mhe_qp.errors import InvalidParameterError

__all__ = ["register", "tune_cmd"]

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


_INPUT = typer.Option(
    ...,
    "--input",
    "-i",
    help="Log with truth (CSV, .csv.gz, Parquet, .mat); repeat for several logs.",
)
_OUT = typer.Option(
    ..., "--out", "-o", help="Estimator file to write (with --identify: motor table)."
)
_MOTOR = typer.Option(
    None,
    "--motor",
    help="Motor TOML: R, L, psi_f, pole_pairs (default: --config's \\[motor], else the "
    "paper's motor); written into the result.",
)
_TRIALS = typer.Option(50, "--trials", help="Finished trials wanted in the study.")
_TIMEOUT = typer.Option(
    None, "--timeout", help="Stop after S seconds (result then depends on speed)."
)
_STORAGE = typer.Option(
    None, "--storage", help="Optuna storage for a resumable study: sqlite:///tune.db."
)
_STUDY_NAME = typer.Option(
    None, "--study-name", help="Study name in the storage (default: from the inputs)."
)
_VALIDATE = typer.Option(
    [], "--validate", help="Validation log with truth (repeatable); default: a split."
)
_OBJECTIVE = typer.Option(
    "robust", "--objective", help="robust (parts, validation) or single (one log)."
)
_SEGMENTS = typer.Option(None, "--segments", help="Parts per log (default 4 for one log, else 1).")
_PERCENTILE = typer.Option(
    50.0, "--percentile", help="Percentile over the parts (100: the worst part)."
)
_STRESS = typer.Option(
    "all",
    "--stress",
    help="Stressed copies of every part: model,inertia,glitches,voltage,offset, all or none.",
)
_SPAN = typer.Option(10.0, "--span", help="Draw each weight within this factor of its start (> 1).")
_PRIOR = typer.Option(0.005, "--prior", help="λ of the prior λ·Σ(ln w − ln w0)² (0: none).")
_LOST_WEIGHT = typer.Option(
    1.0, "--lost-weight", help="Score added per share of parts with a lost angle."
)
_PRUNE_RATIO = typer.Option(
    2.0, "--prune-ratio", help="Prune a trial this many times worse on one part."
)
_REVERT_TOL = typer.Option(
    "0.005",
    "--revert-tol",
    help="Set a tuned weight back to its start unless it pays this much score (none).",
)
_JOBS = typer.Option(1, "--jobs", help="Worker threads (results do not depend).")
_BATCH = typer.Option(2, "--batch", help="Trials asked per TPE round.")
_WRITE_ANYWAY = typer.Option(
    False, "--write-anyway", help="Write a result worse on validation (exit 3)."
)
_STUDY_OUT = typer.Option(None, "--study-out", help="Study file (JSON) for mhe-qp report.")
_SEED = typer.Option(0, "--seed", help="Seed of the TPE sampler.")
_SKIP = typer.Option(0.1, "--skip", help="Convergence time not scored (s).")
_BOUND = typer.Option(
    10.0, "--theta-max-bound", help="θ max guard of the objective (electrical °)."
)
_PENALTY = typer.Option(
    1.0, "--penalty", help="Objective added per degree of θ max over the bound."
)
_COLUMNS = typer.Option(None, "--columns", help="Column names of the log: t=time,i_alpha=ia,...")
_IDENTIFY = typer.Option(False, "--identify", help="Identify R, L, psi_f instead of tuning.")
_WINDOW = typer.Option(
    None, "--window", help="--identify: samples per window (default: ~1/4 turn)."
)
_NO_CHECK = typer.Option(
    False,
    "--no-check",
    help="Tune even when the plausibility checks of a log find an error (units, zero "
    "excitation, a lagging voltage); they are then printed as warnings.",
)


@estimator_options(helps={"--backend": "python or c (compiles one library per trial)."})
def tune_cmd(
    inputs: list[Path] = _INPUT,
    out: Path = _OUT,
    config: Path | None = CONFIG_OPTION,
    sets: list[str] = SET_OPTION,
    motor: Path | None = _MOTOR,
    trials: int = _TRIALS,
    timeout: float | None = _TIMEOUT,
    storage: str | None = _STORAGE,
    study_name: str | None = _STUDY_NAME,
    validates: list[Path] = _VALIDATE,
    objective_kind: str = _OBJECTIVE,
    segments: int | None = _SEGMENTS,
    percentile: float = _PERCENTILE,
    stress: str = _STRESS,
    span: float = _SPAN,
    prior: float = _PRIOR,
    lost_weight: float = _LOST_WEIGHT,
    prune_ratio: float = _PRUNE_RATIO,
    revert_tol: str = _REVERT_TOL,
    jobs: int = _JOBS,
    batch: int = _BATCH,
    write_anyway: bool = _WRITE_ANYWAY,
    study_out: Path | None = _STUDY_OUT,
    seed: int = _SEED,
    skip: float = _SKIP,
    bound: float = _BOUND,
    penalty: float = _PENALTY,
    columns: str | None = _COLUMNS,
    identify: bool = _IDENTIFY,
    window: int | None = _WINDOW,
    progress: bool = PROGRESS_OPTION,
    no_check: bool = _NO_CHECK,
    *,
    flags: EstimatorFlags,
) -> None:
    """Tune an estimator's weights on logs with truth, or identify the motor (``--identify``)."""
    from mhe_qp.cli._tune_parts import PartsOptions
    from mhe_qp.cli._tune_single import SingleOptions, run_single
    from mhe_qp.logio.logs import parse_column_map
    from mhe_qp.studies.tune import Objective

    _check_choices(flags.estimator, objective_kind)
    _check_paths(inputs, validates, out, study_out, config, motor, storage)
    colmap = parse_column_map(columns)
    cfg, motor_from = resolve_config_sourced(
        config, sets, motor=motor, motor_required=("R", "L", "psi_f", "pole_pairs"), flags=flags
    )
    read = _log_reader(cfg, colmap)
    if not identify:  # units and alignment against the motor (identify is finding it)
        _gate(cfg, [*inputs, *validates], colmap, warn_only=no_check)
    log = read(inputs[0])
    if identify:
        from mhe_qp.cli._tune_identify import identify_and_report

        identify_and_report(log, cfg, out, inputs[0], window, motor_from)
        warn_default_motor(motor_from, cfg.motor)
        return
    objective = Objective(skip_s=skip, theta_max_bound_deg=bound, penalty_per_deg=penalty)
    vlog = read(validates[0]) if validates else None
    robust = objective_kind == "robust"
    short_note = _short_note(log, inputs, validates, segments, skip) if robust else None
    if short_note:  # said after the work, so that an error stays one line
        objective_kind = "single"
    if objective_kind == "robust":
        opts = PartsOptions(
            segments, percentile, prior, lost_weight, prune_ratio, jobs, batch, trials, seed,
            storage, study_name, write_anyway, study_out, revert_tol, stress, span,
        )  # fmt: skip
        _robust(
            cfg, log, vlog, (inputs, validates), read, out, objective, opts, motor_from, timeout
        )
        return
    single = SingleOptions(trials, timeout, storage, study_name, seed, skip, progress)
    run_single(cfg, log, vlog, out, objective, single, motor_from)
    if short_note:
        typer.echo(short_note, err=True)
    warn_default_motor(motor_from, cfg.motor)


def _check_choices(estimator: str | None, objective_kind: str) -> None:
    """Refuse an ``--estimator`` other than mhe or ekf and an unknown ``--objective``."""
    if estimator not in (None, "mhe", "ekf"):
        raise InvalidParameterError(f"--estimator must be mhe or ekf, got {estimator!r}")
    if objective_kind not in ("robust", "single"):
        raise InvalidParameterError(f"--objective must be robust or single, got {objective_kind!r}")


def _check_paths(
    inputs: list[Path],
    validates: list[Path],
    out: Path,
    study_out: Path | None,
    config: Path | None,
    motor: Path | None,
    storage: str | None,
) -> None:
    """Refuse an ``--out`` that cannot be written or that is an input, before any work."""
    from mhe_qp.logio.atomic import check_output
    from mhe_qp.logio.outputs import check_distinct

    for path in inputs:
        check_output(out, input_path=path, option="--out")
    db = storage[len("sqlite:///") :] if storage and storage.startswith("sqlite:///") else None
    ins = {"--config": config, "--motor": motor, "--storage": db}
    ins.update({f"--input {p}": p for p in inputs})
    ins.update({f"--validate {p}": p for p in validates})
    check_distinct({"--out": out, "--study-out": study_out}, ins)


def _log_reader(cfg, colmap):
    """``read(path)``: a log with truth at ``cfg``'s sample time and limits."""
    from mhe_qp.logio.readers import read_log

    i_max, u_max = cfg.resolved_limits()
    log_ts = None if cfg.ts == "auto" else float(cfg.ts)

    def read(path: Path):
        return read_log(
            path, columns=colmap, require_truth=True, ts=log_ts, i_max=i_max, u_max=u_max
        )

    return read


def _gate(cfg, paths: list[Path], colmap, *, warn_only: bool) -> None:
    """The plausibility checks of every log against ``cfg``'s motor (errors raise unless warned)."""
    from mhe_qp.cli._plausible import run_gate

    log_ts = None if cfg.ts == "auto" else float(cfg.ts)
    for path in paths:
        run_gate(
            path, cfg.motor, ts=log_ts, columns=colmap, on_error="warn" if warn_only else "raise"
        )


def _robust(cfg, log, vlog, paths, read, out, objective, opts, motor_from, timeout) -> None:
    """The default objective over parts; exit 2 or 3 when the result is worse on validation.

    ``paths`` are the ``-i`` and ``--validate`` paths; ``log`` and ``vlog`` are the first of
    each, already read; ``read`` reads the others.
    """
    from mhe_qp.cli._tune_parts import run_parts

    if timeout is not None:
        raise InvalidParameterError(
            "--timeout applies to --objective single; the default objective runs --trials "
            "trials (its result never depends on the machine's speed)"
        )
    inputs, validates = paths
    logs = [log, *(read(p) for p in inputs[1:])]
    vlogs = [vlog, *(read(p) for p in validates[1:])] if vlog is not None else []
    code = run_parts(cfg, logs, vlogs, out, objective, opts, None, motor_from)
    warn_default_motor(motor_from, cfg.motor)
    if code:
        raise SystemExit(code)


def _short_note(log, inputs, validates, segments, skip: float) -> str | None:
    """The warning when one log, not split by ``--segments``, is too short for two parts."""
    if len(inputs) + len(validates) > 1 or segments is not None:
        return None
    if log.t.shape[0] * log.ts >= 2 * (skip + 0.05 + log.ts):
        return None
    return (
        f"mhe-qp: warning: {inputs[0].name} is too short for a tuning/validation split "
        f"(two parts of {skip:g} s + 50 ms); tuned on the whole log, no validation"
    )


def register(app: typer.Typer) -> None:
    """Add the ``tune`` command to ``app``."""
    app.command("tune", help=_HELP)(tune_cmd)
