"""``mhe-qp estimate``: θ and ω estimated offline from a recorded drive log.

Input: a CSV with a header naming ``t, u_alpha, u_beta, i_alpha, i_beta`` (s, V, A) in
any order (other columns ignored; ``theta_e, omega_e`` are the truth when present).
Output: ``t, theta_hat, omega_hat, status`` (electrical rad in (−π, π], electrical rad/s,
0 = valid), one row per input row, written atomically. Every problem with the input is
one line on stderr naming the file, line and column, and exit code 2.
"""

from __future__ import annotations

import inspect
import math
import sys
from pathlib import Path

import typer

from mhe_qp.errors import EstimatorBackendError, InvalidParameterError

__all__ = ["build_estimator", "parse_eta", "register"]

_NOT_WEIGHTS = {"horizon", "motor", "ts", "discretisation"}
_PRIMARY_ETA = ("eta", "eta_phi")


def _default_solver(formulation: str) -> str:
    return {"condensed": "condensed-chol", "bounded": "osqp"}.get(formulation, "kkt-ldl")


def parse_eta(values: list[str], builder) -> dict[str, float]:
    """Turn ``--eta`` values into builder weights.

    Parameters
    ----------
    values : list of str
        Each ``NAME=VALUE`` (a weight of the formulation's builder) or a bare number (the
        formulation's main arrival weight: ``eta`` for ``paper``, ``eta_phi`` for
        ``fullspace``/``condensed``).
    builder : callable
        The formulation builder (its keyword-only parameters are the weight names).

    Returns
    -------
    dict
        Weight name → value.

    Raises
    ------
    InvalidParameterError
        On an unknown name, a malformed value or a repeated weight.
    """
    names = [
        p.name
        for p in inspect.signature(builder).parameters.values()
        if p.kind is inspect.Parameter.KEYWORD_ONLY and p.name not in _NOT_WEIGHTS
    ]
    out: dict[str, float] = {}
    for raw in values:
        if "=" in raw:
            name, _, text = raw.partition("=")
            name = name.strip()
        else:
            name = next((n for n in _PRIMARY_ETA if n in names), "")
            text = raw
            if not name:
                raise InvalidParameterError(
                    f"--eta {raw}: this formulation has no single arrival weight; "
                    f"write NAME=VALUE with NAME one of {', '.join(names)}"
                )
        if name not in names:
            raise InvalidParameterError(
                f"--eta {raw}: unknown weight {name!r}; this formulation takes {', '.join(names)}"
            )
        try:
            value = float(text)
        except ValueError:
            raise InvalidParameterError(f"--eta {raw}: {text!r} is not a number") from None
        if not (math.isfinite(value) and value > 0):
            raise InvalidParameterError(f"--eta {raw}: weights must be positive")
        if name in out:
            raise InvalidParameterError(f"--eta: weight {name!r} given twice")
        out[name] = value
    return out


def build_estimator(
    *,
    estimator: str,
    backend: str,
    formulation: str | None,
    solver: str | None,
    horizon: int | None,
    motor,
    ts: float,
    eta: list[str],
    speed_bandwidth_hz: float | None,
):
    """Build the estimator the options describe.

    Returns
    -------
    tuple
        (estimator with ``reset``/``step`` (and ``run`` for C), description dict).

    Raises
    ------
    InvalidParameterError
        On options that do not apply to the chosen estimator or backend.
    EstimatorBackendError
        If the EKF or the C backend is not available in this installation.
    FormulationNotFoundError, SolverNotFoundError
        On unknown names.
    """
    from mhe_qp.estimator import DEFAULT_SPEED_BANDWIDTH_HZ

    if estimator == "ekf":
        given = {
            "--formulation": formulation,
            "--solver": solver,
            "--horizon": horizon,
            "--speed-bandwidth": speed_bandwidth_hz,
            "--eta": eta or None,
        }
        bad = [k for k, v in given.items() if v is not None]
        if bad:
            verb = "does" if len(bad) == 1 else "do"
            names = bad[0] if len(bad) == 1 else f"{', '.join(bad[:-1])} and {bad[-1]}"
            raise InvalidParameterError(f"{names} {verb} not apply to --estimator ekf")
        if backend != "python":
            raise InvalidParameterError("--estimator ekf has only the python backend")
        try:
            from mhe_qp.ekf import Ekf
        except ImportError:
            raise EstimatorBackendError(
                "--estimator ekf needs mhe_qp.ekf, which this installation does not have"
            ) from None
        return Ekf(motor, ts), {"estimator": "ekf", "backend": "python"}

    import formulations

    form_name = formulation or "condensed"
    builder = formulations.get_builder(form_name)
    weights = parse_eta(eta, builder)
    N = 2 if horizon is None else horizon
    bw = DEFAULT_SPEED_BANDWIDTH_HZ if speed_bandwidth_hz is None else speed_bandwidth_hz
    desc = {
        "estimator": "mhe",
        "backend": backend,
        "formulation": form_name,
        "horizon": N,
        "weights": weights or "defaults",
        "speed_bandwidth_hz": bw,
    }
    if backend == "c":
        if solver is not None:
            raise InvalidParameterError(
                "--solver does not apply to --backend c (the generated code has its own solver)"
            )
        try:
            from mhe_qp.codegen.binding import make_c_estimator
        except ImportError:
            raise EstimatorBackendError(
                "--backend c needs mhe_qp.codegen, which this installation does not have"
            ) from None
        est = make_c_estimator(
            builder, N, motor=motor, ts=ts, weights=weights, speed_bandwidth_hz=bw
        )
        return est, desc

    import numpy as np

    from mhe_qp.formulation import Window
    from mhe_qp.solvers import get_backend

    solver_name = solver or _default_solver(form_name)
    back = get_backend(solver_name)
    est = formulations.make_estimator(
        form_name, solver_name, N, motor=motor, ts=ts, weights=weights, speed_bandwidth_hz=bw
    )
    probe = Window(np.zeros((N + 1, 2)), np.zeros((N, 2)), 100.0, np.zeros(4))
    kind = est.formulation.qp(probe).kind
    if kind not in back.accepts:
        raise InvalidParameterError(
            f"solver {solver_name!r} does not accept the {kind.value} QPs of formulation "
            f"{form_name!r}"
        )
    desc["solver"] = solver_name
    return est, desc


def register(app: typer.Typer) -> None:
    """Add the ``estimate`` command to ``app``."""

    @app.command("estimate")
    def estimate(
        input: Path = typer.Option(
            ..., "--input", "-i", help="Drive log CSV (t, u_alpha, u_beta, i_alpha, i_beta)."
        ),
        output: Path = typer.Option(
            ..., "--output", "-o", help="Estimate CSV to write (t, theta_hat, omega_hat, status)."
        ),
        estimator: str = typer.Option("mhe", "--estimator", help="mhe or ekf."),
        formulation: str | None = typer.Option(
            None, "--formulation", help="MHE formulation (default condensed)."
        ),
        solver: str | None = typer.Option(
            None,
            "--solver",
            help="QP backend (python backend; default: condensed-chol, kkt-ldl or osqp "
            "as the formulation needs).",
        ),
        backend: str = typer.Option("python", "--backend", help="python or c (compiled)."),
        horizon: int | None = typer.Option(None, "--horizon", help="MHE horizon N (default 2)."),
        motor: Path | None = typer.Option(
            None,
            "--motor",
            help="Motor TOML: R, L, psi_f, pole_pairs required; J, rated_rpm optional "
            "(default: the paper's motor).",
        ),
        ts: float | None = typer.Option(
            None, "--ts", help="Sample time (s); default: the median step of t."
        ),
        eta: list[str] = typer.Option(
            [],
            "--eta",
            help="Weight NAME=VALUE (repeatable), or a number for the main arrival weight.",
        ),
        speed_bandwidth: float | None = typer.Option(
            None, "--speed-bandwidth", help="Speed PLL natural frequency (Hz)."
        ),
        skip: float = typer.Option(
            0.1, "--skip", help="Seconds at the start not scored against the truth."
        ),
        json_path: Path | None = typer.Option(
            None, "--json", help="Write the summary and truth metrics as JSON."
        ),
        on_bad_sample: str = typer.Option(
            "fail",
            "--on-bad-sample",
            help="NaN/Inf current or voltage: fail, or hold the last estimate (status -1); "
            "after held rows the estimator restarts at the angle and speed the last estimate "
            "predicts, and its window refills (status > 0 rows).",
        ),
        progress: bool = typer.Option(
            True, "--progress/--no-progress", help="Progress bar on stderr."
        ),
        block_bytes: int = typer.Option(
            4 << 20, "--block-bytes", hidden=True, help="Read block size (bytes)."
        ),
    ) -> None:
        """Estimate θ and ω from a recorded drive log, offline."""
        from rich.console import Console

        from mhe_qp.logs import LogStream
        from mhe_qp.motor import MotorParams
        from mhe_qp.offline import check_output, estimate_log

        if estimator not in ("mhe", "ekf"):
            raise InvalidParameterError(f"--estimator must be mhe or ekf, got {estimator!r}")
        if backend not in ("python", "c"):
            raise InvalidParameterError(f"--backend must be python or c, got {backend!r}")
        if on_bad_sample not in ("fail", "hold"):
            raise InvalidParameterError(
                f"--on-bad-sample must be fail or hold, got {on_bad_sample!r}"
            )
        if not (math.isfinite(skip) and skip >= 0):
            raise InvalidParameterError(f"--skip must be >= 0 seconds, got {skip!r}")
        # both outputs are checked before the motor, the log, the estimator or the compiler
        check_output(output, input_path=input)
        if json_path is not None:
            check_output(json_path, input_path=input)
            if json_path.resolve() == output.resolve():
                raise InvalidParameterError(f"{json_path}: --json and --output are the same file")
        if motor is not None:
            model = MotorParams.from_toml(motor, required=("R", "L", "psi_f", "pole_pairs"))
        else:
            model = MotorParams()
        fast = None
        if backend == "c":  # the compiler is needed anyway: compile the fast CSV path too
            from mhe_qp.fastcsv import load_fastcsv

            fast = load_fastcsv()
        with LogStream(
            input, ts=ts, on_bad_sample=on_bad_sample, block_bytes=block_bytes, fast=fast
        ) as stream:
            est, desc = build_estimator(
                estimator=estimator,
                backend=backend,
                formulation=formulation,
                solver=solver,
                horizon=horizon,
                motor=model,
                ts=stream.ts,
                eta=eta,
                speed_bandwidth_hz=speed_bandwidth,
            )
            err = Console(stderr=True)
            show = progress and err.is_terminal
            desc.update(input=str(input), output=str(output), on_bad_sample=on_bad_sample)
            if show:
                from rich.progress import (
                    BarColumn,
                    Progress,
                    TextColumn,
                    TimeRemainingColumn,
                    TransferSpeedColumn,
                )

                with Progress(
                    TextColumn(f"[bold]{input.name}"),
                    BarColumn(),
                    TextColumn("{task.percentage:>3.0f}%"),
                    TransferSpeedColumn(),
                    TimeRemainingColumn(),
                    console=err,
                    transient=True,
                ) as bar:
                    task = bar.add_task("estimate", total=max(stream.size, 1))
                    summary = estimate_log(
                        stream,
                        est,
                        output,
                        pole_pairs=model.pole_pairs,
                        skip_s=skip,
                        json_path=json_path,
                        on_chunk=lambda done, _rows: bar.update(task, completed=done),
                        extra=desc,
                        fast=fast,
                    )
            else:
                summary = estimate_log(
                    stream,
                    est,
                    output,
                    pole_pairs=model.pole_pairs,
                    skip_s=skip,
                    json_path=json_path,
                    extra=desc,
                    fast=fast,
                )
        _print_summary(summary, desc)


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
