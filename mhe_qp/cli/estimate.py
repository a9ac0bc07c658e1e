"""``mhe-qp estimate``: θ and ω estimated offline from a recorded drive log.

Input: a CSV with a header naming ``t, u_alpha, u_beta, i_alpha, i_beta`` (s, V, A) in
any order (other columns ignored; ``theta_e, omega_e`` are the truth when present).
Output: ``t, theta_hat, omega_hat, status`` (electrical rad in (−π, π], electrical rad/s,
0 = valid), one row per input row, written atomically in the format the name gives
(:mod:`mhe_qp.logio.estimate_formats`). Every problem with the input is
one line on stderr naming the file, line and column, and exit code 2.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import typer

from mhe_qp.cli._assumed import motor_record, warn_default_motor
from mhe_qp.cli._config import (
    CONFIG_OPTION,
    SET_OPTION,
    EstimatorFlags,
    estimator_options,
    resolve_config_sourced,
)
from mhe_qp.cli._folders import PROGRESS_OPTION
from mhe_qp.cli._inverter import ABC_OPTION, DEAD_TIME_OPTION, INVERTER_OPTION, VOLTAGE_OPTION
from mhe_qp.errors import InvalidParameterError

__all__ = ["register"]


_INPUT = typer.Option(
    ...,
    "--input",
    "-i",
    help="Drive log: CSV/TSV (.gz), Parquet or MATLAB .mat with t, u_alpha, u_beta, "
    "i_alpha, i_beta (and theta_e, omega_e as the truth).",
)
_COLUMNS = typer.Option(
    None,
    "--columns",
    help="The log's column names, NAME=FILE_COLUMN,... (NAME: t, u_alpha, u_beta, "
    "i_alpha, i_beta, theta_e, omega_e), e.g. t=time,i_alpha=ia.",
)
_OUT = typer.Option(
    ...,
    "--out",
    "-o",
    "--output",
    help="Estimate to write (t, theta_hat, omega_hat, status), in the format its name "
    "gives: .csv (or no suffix), .csv.gz, .parquet, .feather, .mat. --output: old name.",
)
_MOTOR = typer.Option(
    None,
    "--motor",
    help="Motor TOML: R, L, psi_f, pole_pairs required; J, rated_rpm optional "
    "(default: the paper's motor).",
)
_TS = typer.Option(None, "--ts", help="Sample time (s); default: the median step of t.")
_SKIP = typer.Option(0.1, "--skip", help="Seconds at the start not scored against the truth.")
_JSON = typer.Option(None, "--json", help="Write the summary and truth metrics as JSON.")
_PLOT = typer.Option(
    None,
    "--plot",
    help="Write a PNG: θ̂ against the log's θ, the error with its ±3σ band and the samples "
    "not tracking, ω̂ in rpm.",
)
_ON_BAD_SAMPLE = typer.Option(
    "fail",
    "--on-bad-sample",
    help="NaN/Inf or implausible (beyond --i-max/--u-max) current or voltage: fail, "
    "or hold the last estimate (status -1); "
    "after held rows the estimator restarts at the angle and speed the last estimate "
    "predicts, and its window refills (status > 0 rows).",
)
_NO_CHECK = typer.Option(
    False,
    "--no-check",
    help="Estimate even when the plausibility checks find an error (units, no "
    "excitation, a lagging voltage): the errors are printed and kept in the JSON.",
)
_VDC = typer.Option(None, "--vdc", help="DC-link voltage (V): |u| is checked against its 2/3.")
_BLOCK_BYTES = typer.Option(4 << 20, "--block-bytes", hidden=True, help="Read block size (bytes).")


def register(app: typer.Typer) -> None:
    """Add the ``estimate`` command to ``app``."""

    @app.command("estimate")
    @estimator_options()
    def estimate(
        input: Path = _INPUT,
        columns: str | None = _COLUMNS,
        output: Path = _OUT,
        config: Path | None = CONFIG_OPTION,
        sets: list[str] = SET_OPTION,
        motor: Path | None = _MOTOR,
        ts: float | None = _TS,
        skip: float = _SKIP,
        json_path: Path | None = _JSON,
        plot: Path | None = _PLOT,
        on_bad_sample: str = _ON_BAD_SAMPLE,
        progress: bool = PROGRESS_OPTION,
        no_check: bool = _NO_CHECK,
        vdc: float | None = _VDC,
        block_bytes: int = _BLOCK_BYTES,
        inverter: Path | None = INVERTER_OPTION,
        dead_time: float | None = DEAD_TIME_OPTION,
        abc: bool = ABC_OPTION,
        voltage_columns: str = VOLTAGE_OPTION,
        *,
        flags: EstimatorFlags,
    ) -> None:
        """Estimate θ and ω from a recorded drive log, offline."""
        from mhe_qp.cli._inverter import load_inverter, reader_options
        from mhe_qp.cli._plausible import run_gate
        from mhe_qp.logio.drivecheck import estimate_warnings
        from mhe_qp.logio.logs import parse_column_map

        colmap = parse_column_map(columns)
        inv = load_inverter(inverter, dead_time)
        drive = reader_options(inv, abc, voltage_columns)
        _check_options(flags, on_bad_sample, skip)
        # both outputs are checked before the motor, the log, the estimator or the compiler
        ins = {"--input": input, "--motor": motor, "--config": config, "--inverter": inverter}
        _check_outputs(input, output, json_path, ins, plot)
        cfg, motor_from, backend_note = _resolve(config, sets, motor, ts, flags)
        model = cfg.motor
        cfg_ts = None if cfg.ts == "auto" else float(cfg.ts)
        # units, excitation and alignment, before the estimator sees a sample (an error: rc 2)
        checks = run_gate(
            input,
            model,
            ts=cfg_ts,
            columns=colmap,
            vdc=vdc,
            on_error="warn" if no_check else "raise",
            reader=drive,
        )
        # checks of the log itself (shifted voltage, mA, swapped axes, pole pairs …): recorded
        # in the JSON, printed after a successful run (a refused log gets its error line only)
        setup = estimate_warnings(input, model, ts=cfg_ts, columns=colmap, **drive)
        checks["setup_warnings"] = setup
        run = _Run(input, output, json_path, skip, on_bad_sample, block_bytes, progress)
        summary, desc = _estimate(run, cfg, colmap, drive, inv, sets, checks, motor_from)
        _print_summary(summary, desc)
        if backend_note:
            typer.echo(f"mhe-qp: {backend_note}", err=True)
        for line in setup:
            typer.echo(f"mhe-qp: warning: {line}", err=True)
        if plot is not None:
            _plot(plot, run, colmap, drive, cfg_ts, model.pole_pairs, desc)
        warn_default_motor(motor_from, model)


@dataclass(frozen=True)
class _Run:
    """What ``estimate`` reads and writes, and how."""

    input: Path
    output: Path
    json_path: Path | None
    skip: float
    on_bad_sample: str
    block_bytes: int
    progress: bool


def _check_options(flags: EstimatorFlags, on_bad_sample: str, skip: float) -> None:
    if flags.estimator not in (None, "mhe", "ekf"):
        raise InvalidParameterError(f"--estimator must be mhe or ekf, got {flags.estimator!r}")
    if flags.backend not in (None, "python", "c"):
        raise InvalidParameterError(f"--backend must be python or c, got {flags.backend!r}")
    if on_bad_sample not in ("fail", "hold"):
        raise InvalidParameterError(f"--on-bad-sample must be fail or hold, got {on_bad_sample!r}")
    if not (math.isfinite(skip) and skip >= 0):
        raise InvalidParameterError(f"--skip must be >= 0 seconds, got {skip!r}")


def _check_outputs(
    input: Path, output: Path, json_path: Path | None, ins: dict, plot: Path | None = None
) -> None:
    from mhe_qp.estimators.offline import check_output
    from mhe_qp.logio.estimate_formats import estimate_format
    from mhe_qp.logio.outputs import check_distinct

    check_output(output, input_path=input)
    for extra in (json_path, plot):
        if extra is not None:
            check_output(extra, input_path=input)
    if plot is not None and (str(output).startswith("/dev/") or not _regular_or_new(output)):
        raise InvalidParameterError(
            f"--plot reads the estimate back from --out: {output} must be a regular file"
        )
    check_distinct({"--out": output, "--json": json_path, "--plot": plot}, ins)
    estimate_format(output)  # a suffix of no format it writes: refused with the list


def _resolve(config, sets, motor, ts, flags: EstimatorFlags):
    """The configuration, where its motor came from, and why the backend is what it is."""
    from mhe_qp.cli._backend import backend_named, compiled_by_default

    cfg, motor_from = resolve_config_sourced(
        config,
        sets,
        motor=motor,
        motor_required=("R", "L", "psi_f", "pole_pairs"),
        ts=ts,
        flags=flags,
    )
    # the compiled backend unless a backend is named (mhe_qp/cli/_backend.py); why not,
    # in one line after the run (a refused log gets its one error line only)
    cfg, backend_note = compiled_by_default(cfg, backend_named(flags.backend, sets, config))
    return cfg, motor_from, backend_note


def _estimate(run: _Run, cfg, colmap, drive, inv, sets, checks, motor_from):
    """Open the log, build the estimator for it and write the estimate: (summary, description)."""
    from mhe_qp.estimators.factory import build_estimator, describe
    from mhe_qp.estimators.inverter_config import configure_inverter
    from mhe_qp.logio.drivecheck import describe_stream
    from mhe_qp.logio.readers import open_log

    model = cfg.motor
    lim_i, lim_u = cfg.resolved_limits()
    fast = None
    if cfg.backend == "c":  # the compiler is needed anyway: compile the fast CSV path too
        from mhe_qp.logio.fastcsv import load_fastcsv

        fast = load_fastcsv()
    with open_log(
        run.input,
        columns=colmap,
        ts=None if cfg.ts == "auto" else float(cfg.ts),
        on_bad_sample=run.on_bad_sample,
        block_bytes=run.block_bytes,
        fast=fast,
        motor=model,
        i_max=lim_i,
        u_max=lim_u,
        **drive,
    ) as stream:
        # the inverter file's error voltage into [inverter_model]; the log's declared
        # voltage (commanded, measured, exact) switches the model's "auto" mode
        cfg = configure_inverter(
            cfg,
            inv,
            v_dc=getattr(stream, "v_dc_mean", None),
            ts=stream.ts,
            from_duties=getattr(stream, "voltage_source", "") == "duties",
            sets=sets,
        )
        kind = getattr(stream, "voltage_kind", None) or (inv.voltage if inv else None)
        est = build_estimator(
            cfg, ts=stream.ts, voltage=None if kind in (None, "unspecified") else kind
        )
        desc = describe(cfg)
        desc.update(input=str(run.input), output=str(run.output), on_bad_sample=run.on_bad_sample)
        # what the log's columns were taken for, and the inverter file (JSON summary)
        desc.update(log_columns=describe_stream(stream), log_voltage=kind)
        desc["inverter"] = inv.to_dict() if inv is not None else None
        desc["checks"] = checks
        desc["motor"] = motor_record(model, motor_from)
        summary = _write(run, stream, est, desc, model.pole_pairs, fast)
    return summary, desc


def _write(run: _Run, stream, est, desc: dict, pole_pairs: int, fast):
    """Run the estimator over the stream and write the estimate, with a progress bar on a tty."""
    from rich.console import Console

    from mhe_qp.estimators.offline import estimate_log

    common = {
        "pole_pairs": pole_pairs,
        "skip_s": run.skip,
        "json_path": run.json_path,
        "extra": desc,
        "fast": fast,
    }
    err = Console(stderr=True)
    if not (run.progress and err.is_terminal):
        return estimate_log(stream, est, run.output, **common)
    from rich.progress import (
        BarColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
        TransferSpeedColumn,
    )

    with Progress(
        TextColumn(f"[bold]{run.input.name}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TransferSpeedColumn(),
        TimeRemainingColumn(),
        console=err,
        transient=True,
    ) as bar:
        task = bar.add_task("estimate", total=max(stream.size, 1))
        return estimate_log(
            stream,
            est,
            run.output,
            on_chunk=lambda done, _rows: bar.update(task, completed=done),
            **common,
        )


def _print_summary(summary, desc: dict) -> None:
    label = desc["estimator"]
    if label == "mhe":
        label += f" {desc['formulation']} N={desc['horizon']} ({desc['backend']})"
    lines = [
        f"{desc['output']}: {summary.rows} rows, {summary.valid} valid, {summary.held} held, "
        f"{summary.failed} solver failures; T_s = {summary.ts:.6g} s; {label}",
        f"throughput: {summary.samples_per_s:,.0f} samples/s ({summary.seconds:.3f} s)",
    ]
    m = summary.metrics
    if m is not None:
        th = m["theta_err_deg"]
        if m["samples"]:
            lines.append(
                f"theta error (electrical deg, after {m['skip_s']:g} s, {m['samples']} samples):"
                f" mean {th['mean']:+.4f}  rms {th['rms']:.4f}  max {th['max']:.4f}"
            )
            lines.append(f"speed error (mechanical rpm): rms {m['speed_err_rpm']['rms']:.4f}")
        else:
            lines.append(f"truth: no valid rows after --skip {m['skip_s']:g} s to score")
    sys.stdout.write("\n".join(lines) + "\n")


def _regular_or_new(path: Path) -> bool:
    """A regular file, or a name that does not exist yet (not a FIFO or a device)."""
    return not path.exists() or path.is_file()


def _plot(plot: Path, run, colmap, drive, ts, pole_pairs: int, desc: dict) -> None:
    """``--plot``: the estimate read back from ``--out``, the truth from the log where it has it."""
    from mhe_qp.logio.estimate_formats import read_estimate
    from mhe_qp.logio.readers import read_log
    from mhe_qp.report.estimate_plot import write_estimate_plot

    est = read_estimate(run.output)
    log = read_log(run.input, columns=colmap, ts=ts, **drive)
    n = min(len(est["t"]), len(log.t))  # a drive log's delay shift drops its first rows
    truth = log.theta_e is not None and log.omega_e is not None
    label = desc["estimator"] + (f" {desc['formulation']} N={desc['horizon']}" if desc[
        "estimator"] == "mhe" else "")  # fmt: skip
    write_estimate_plot(
        plot,
        est["t"][:n],
        est["theta_hat"][:n],
        est["omega_hat"][:n],
        est["status"][:n],
        pole_pairs=pole_pairs,
        theta=log.theta_e[-n:] if truth else None,
        omega=log.omega_e[-n:] if truth else None,
        sigma_theta=est["sigma_theta"][:n] if "sigma_theta" in est else None,
        title=f"{run.input.name}: {label}",
    )
    typer.echo(f"wrote {plot}")
