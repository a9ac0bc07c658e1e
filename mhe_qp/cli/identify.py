"""``mhe-qp identify``: identification at standstill (``identify inverter plan`` / ``fit``).

``identify inverter plan`` writes the standstill test plan a drive's firmware runs (a table of
current references with hold times, :func:`mhe_qp.studies.commissioning.make_plan`);
``identify inverter fit LOG --plan PLAN`` fits the inverter's V–I curve per phase and R from
the log the firmware recorded while running it (phase or αβ currents, duties or the
commanded voltage; no encoder) and writes the inverter file (and, with ``--motor-out``, the
motor file with the fitted R). The motor's R, L and ψ_f from a sensored running log are
``mhe-qp tune --identify``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import typer

from mhe_qp.cli._inverter import ABC_OPTION, DEAD_TIME_OPTION, VOLTAGE_OPTION, load_inverter
from mhe_qp.errors import InvalidParameterError

__all__ = ["register"]


def _levels(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise InvalidParameterError(
            f"--levels {text!r}: write fractions of --current, e.g. 0.05,0.2,1"
        ) from None


def _motor(path: Path | None):
    from mhe_qp.model.motor import MotorParams

    return MotorParams.from_toml(path) if path is not None else MotorParams()


def _read(log: Path, columns, ts, inverter, abc, voltage, motor):
    """t, u, i and the line of each row, through the readers' checks."""
    from mhe_qp.logio.logs import parse_column_map
    from mhe_qp.logio.readers import open_log

    parts = []
    with open_log(
        log,
        columns=parse_column_map(columns),
        ts=ts,
        motor=motor,
        inverter=inverter,
        abc=abc,
        voltage=voltage,
    ) as stream:
        for c in stream:
            parts.append((c.t, c.u, c.i, c.first_line + np.arange(len(c))))
    cat = np.concatenate
    return tuple(cat([p[j] for p in parts]) for j in range(4))


def _plan(out, motor, inverter, current, angles, levels, settle, measure, off) -> None:
    """The body of ``identify inverter plan``."""
    from mhe_qp.logio.atomic import check_output, write_text
    from mhe_qp.model.inverter import InverterParams
    from mhe_qp.studies.commissioning import DEFAULT_LEVELS, make_plan, plan_csv

    check_output(out, allow_stdout=True, option="--out")
    from mhe_qp.logio.outputs import check_distinct

    check_distinct({"--out": out}, {"--motor": motor, "--inverter": inverter})
    m = _motor(motor)
    inv = InverterParams.from_toml(inverter) if inverter is not None else None
    if current is None:
        if inv is None or inv.i_rated is None:
            raise InvalidParameterError(
                "--current is needed (the largest test current, A peak), or i_rated in "
                "the --inverter file"
            )
        current = 0.5 * inv.i_rated
    steps = make_plan(
        m,
        current,
        angles=angles,
        levels=_levels(levels) or DEFAULT_LEVELS,
        settle_s=settle,
        measure_s=measure,
        off_s=off,
    )
    text = plan_csv(steps)
    if str(out) == "-":
        sys.stdout.write(text)
    else:
        write_text(out, text)
        typer.echo(
            f"wrote {out}: {len(steps)} steps, {steps[-1].t_end:.3g} s, up to {current:g} A",
            err=True,
        )


def _fit(
    log, plan_path, out, inverter, dead_time, motor, motor_out, columns, ts, abc, voltage
) -> None:
    """The body of ``identify inverter fit``."""
    from mhe_qp.cli.motor import motor_toml
    from mhe_qp.logio.atomic import check_output, write_text
    from mhe_qp.logio.logs import parse_column_map
    from mhe_qp.model.inverter import InverterParams
    from mhe_qp.studies.commissioning import fit_standstill, read_plan
    from mhe_qp.studies.commissioning_period import add_period_model

    for path, opt in ((out, "--out"), (motor_out, "--motor-out")):
        if path is not None:
            check_output(path, input_path=log, option=opt)
    from mhe_qp.logio.outputs import check_distinct

    ins = {"LOG": log, "--plan": plan_path, "--inverter": inverter, "--motor": motor}
    check_distinct({"--out": out, "--motor-out": motor_out}, ins)
    base = load_inverter(inverter, dead_time) or InverterParams()
    m = _motor(motor)
    steps = read_plan(plan_path)
    t, u, i, lines = _read(log, columns, ts, base, abc, voltage, m)
    r = fit_standstill(t, u, i, lines, steps, base, log_path=log)
    fitted = r.inverter(base)
    fitted, period_note = add_period_model(
        fitted,
        log,
        parse_column_map(columns),
        steps,
        r,
        m,
        motor_given=motor is not None,
        motor_written=motor_out is not None,
    )
    zs = r.zero_slope
    notes = [
        f"commissioned by mhe-qp identify inverter fit from {log.name} (plan {plan_path.name})",
        f"{r.steps} dc steps; steady-state residual rms {r.residual_rms_v:.3g} V; "
        f"R = {r.R:.6g} ± {r.se_R:.2g} Ω",
        "v_err (V) ± "
        + ", ".join(f"{x:.2g}" for x in r.se_v_err)
        + "; zero-current slope (Ω) "
        + ", ".join(f"{x:.4g}" for x in zs),
        *period_note,
    ]
    texts = [(out, fitted.to_toml(notes))]
    if motor_out is not None:
        mm = m.__class__(**{**m.__dict__, "R": r.R})
        how = [f"R = {r.R:.6g} Ω fitted at standstill from {log.name}; the rest from the base"]
        texts.append((motor_out, motor_toml(mm, how)))
    for path, text in texts:
        write_text(path, text)
    lines_out = [
        f"R = {r.R:.6g} Ω (± {r.se_R:.2g})",
        "phase   v_err V   r_inv Ω   i_smooth A   slope at 0 Ω",
    ]
    for x in range(3):
        lines_out.append(
            f"{'abc'[x]:<7} {r.v_err[x]:8.4g}  {r.r_inv[x]:8.4g}  {r.i_smooth[x]:10.4g}"
            f"   {zs[x]:10.4g}"
        )
    lines_out += period_note
    sys.stdout.write("\n".join(lines_out) + "\n")
    for path, _ in texts:
        typer.echo(f"wrote {path}", err=True)


def register(app: typer.Typer) -> None:
    """Add the ``identify`` command group to ``app``."""
    group = typer.Typer(
        help="Identification without an encoder: the inverter's V–I curve and R, the motor's "
        "R, L, psi_f at standstill, psi_f and R from a running log.",
        no_args_is_help=True,
    )
    inverter_group = typer.Typer(
        help="Inverter self-commissioning: write the standstill test plan, fit its log.",
        no_args_is_help=True,
    )

    @inverter_group.command("plan")
    def plan(
        out: Path = typer.Option(..., "--out", "-o", help="Plan CSV to write (- for stdout)."),
        motor: Path | None = typer.Option(None, "--motor", help="Motor TOML (its L/R)."),
        inverter: Path | None = typer.Option(
            None, "--inverter", help="Inverter TOML (i_rated sets the default --current)."
        ),
        current: float | None = typer.Option(
            None, "--current", help="Largest test current (A peak); default i_rated / 2."
        ),
        angles: int = typer.Option(12, "--angles", help="Current directions over the turn."),
        levels: str | None = typer.Option(
            None,
            "--levels",
            help="Current levels as fractions of --current (default 0.03,0.06,0.12,0.25,0.5,1).",
        ),
        settle: float | None = typer.Option(
            None, "--settle", help="Settling time per step (s); default max(10 L/R, 5 ms)."
        ),
        measure: float = typer.Option(0.02, "--measure", help="Measuring time per step (s)."),
        off: float = typer.Option(
            0.05, "--off", help="First step with the PWM off, the sensors' zero (s); 0: none."
        ),
    ) -> None:
        """Write the standstill test plan: DC current steps along several angles, both signs.

        Columns: step, mode (off | dc), t_start, t_end, settle_s (s), angle_deg, i_ref (A
        peak), i_alpha_ref, i_beta_ref (A). The firmware holds each reference with its
        current controller and logs t (from the plan's start), the currents and its duties
        (or commanded voltage); the rotor must not turn (locked, or at rest).
        """
        _plan(out, motor, inverter, current, angles, levels, settle, measure, off)

    @inverter_group.command("fit")
    def fit(
        log: Path = typer.Argument(..., help="The log of the plan's run (CSV)."),
        plan_path: Path = typer.Option(..., "--plan", help="The plan the firmware ran."),
        out: Path = typer.Option(..., "--out", "-o", help="Inverter TOML to write."),
        inverter: Path | None = typer.Option(
            None, "--inverter", help="Nominal inverter TOML (device, drops, v_dc, delay)."
        ),
        dead_time: float | None = DEAD_TIME_OPTION,
        motor: Path | None = typer.Option(
            None, "--motor", help="Motor TOML (the base of --motor-out)."
        ),
        motor_out: Path | None = typer.Option(
            None, "--motor-out", help="Also write the motor TOML with the fitted R."
        ),
        columns: str | None = typer.Option(
            None, "--columns", help="The log's column names, NAME=FILE_COLUMN,..."
        ),
        ts: float | None = typer.Option(None, "--ts", help="Sample time (s); default the log's."),
        abc: bool = ABC_OPTION,
        voltage: str = VOLTAGE_OPTION,
    ) -> None:
        """Fit the inverter's V–I curve per phase (error voltage, zero-current slope) and R.

        Writes the inverter file (the nominal one with v_err, r_inv, i_smooth, i_offset) and,
        with --motor-out, the motor file with R. A log that does not follow the plan is
        refused with the plan line and the log line.
        """
        _fit(log, plan_path, out, inverter, dead_time, motor, motor_out, columns, ts, abc, voltage)

    group.add_typer(inverter_group, name="inverter")
    from mhe_qp.cli.identify_motor import register_motor

    register_motor(group)
    app.add_typer(group, name="identify")
