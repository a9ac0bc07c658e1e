"""``mhe-qp log``: check a drive log, simulate one, or write the shipped sample.

``log check LOG`` runs :mod:`mhe_qp.logio.logcheck` (exit 0 nothing found, 1 warnings, 2 a log
``estimate`` would refuse); ``log simulate`` runs :func:`mhe_qp.logio.logsim.simulate_drive_log`
and writes a CSV with truth; ``log sample`` writes the sample log shipped in ``mhe_qp/data``.
"""

from __future__ import annotations

import io
import itertools
import math
import sys
from importlib import resources
from pathlib import Path

import typer

from mhe_qp.cli._inverter import ABC_OPTION, DEAD_TIME_OPTION, INVERTER_OPTION, VOLTAGE_OPTION
from mhe_qp.errors import InvalidParameterError

__all__ = ["parse_profile", "register"]

_SAMPLE_LOG = "sample_log.csv"
_SAMPLE_FIRMWARE = "sample_firmware_log.csv"
_SAMPLE_INVERTER = "sample_inverter.toml"


def parse_profile(spec: str) -> float | list[tuple[float, float]]:
    """``"1000"`` → 1000 rpm; ``"0:500,0.1:500,0.1001:1000"`` → (t s, rpm) points.

    Raises
    ------
    InvalidParameterError
        On a malformed value or points out of time order.
    """
    text = spec.strip()
    try:
        if ":" not in text:
            value = float(text)
            if not math.isfinite(value):
                raise ValueError
            return value
        points = []
        for item in text.split(","):
            t_s, _, rpm = item.partition(":")
            points.append((float(t_s), float(rpm)))
    except ValueError:
        raise InvalidParameterError(
            f"--speed {spec!r}: write a speed in rpm (1000) or time:rpm points "
            "(0:500,0.1:500,0.1001:1000)"
        ) from None
    if any(not (math.isfinite(t) and math.isfinite(r)) for t, r in points):
        raise InvalidParameterError(f"--speed {spec!r}: times and speeds must be finite")
    if any(b[0] < a[0] for a, b in itertools.pairwise(points)):
        raise InvalidParameterError(f"--speed {spec!r}: the times must not decrease")
    return points


def _log_csv(log, truth: bool) -> bytes:
    import numpy as np

    cols = [log.t, log.u[:, 0], log.u[:, 1], log.i[:, 0], log.i[:, 1]]
    names = ["t", "u_alpha", "u_beta", "i_alpha", "i_beta"]
    if truth:
        cols += [log.theta_e, log.omega_e]
        names += ["theta_e", "omega_e"]
    buf = io.BytesIO()
    np.savetxt(
        buf,
        np.column_stack(cols),
        fmt="%.10g",
        delimiter=",",
        header=",".join(names),
        comments="",
    )
    return buf.getvalue()


def sample_log_bytes() -> bytes:
    """The sample log shipped with mhe-qp (``mhe_qp/data/sample_log.csv``)."""
    return resources.files("mhe_qp").joinpath("data", _SAMPLE_LOG).read_bytes()


def check(
    log: Path = typer.Argument(..., help="Drive log CSV (t, u_alpha, u_beta, i_alpha, i_beta)."),
    motor: Path | None = typer.Option(
        None, "--motor", help="Motor TOML (default: the paper's motor)."
    ),
    ts: float | None = typer.Option(
        None, "--ts", help="Sample time (s); default: the median step of t."
    ),
    rows: int = typer.Option(200_000, "--rows", help="Rows checked, from the top."),
    columns: str | None = typer.Option(
        None, "--columns", help="The log's column names, NAME=FILE_COLUMN,..."
    ),
    inverter: Path | None = INVERTER_OPTION,
    dead_time: float | None = DEAD_TIME_OPTION,
    abc: bool = ABC_OPTION,
    voltage: str = VOLTAGE_OPTION,
) -> None:
    """Look for set-up mistakes: voltage one row off, mA, swapped α/β, jitter, pole pairs.

    Also reads drive logs (phase currents i_a, i_b[, i_c], duties d_a, d_b, d_c + v_dc,
    u_d, u_q + theta_fw, measured voltages) and looks for an unmodelled inverter (the
    voltage residual regressed on the current signs), a current sign and the sum of
    three phase currents. Prints one line per finding with what to do; exit code 0 when
    nothing was found, 1 with warnings, 2 when ``estimate`` would refuse the log (the
    error line).
    """
    from mhe_qp.cli._inverter import load_inverter, reader_options
    from mhe_qp.logio.drivecheck import check_drive_log, describe_stream
    from mhe_qp.logio.logs import parse_column_map
    from mhe_qp.logio.readers import open_log
    from mhe_qp.model.motor import MotorParams

    if rows < 16:
        raise InvalidParameterError(f"--rows must be at least 16, got {rows}")
    model = (
        MotorParams.from_toml(motor, required=("R", "L", "psi_f", "pole_pairs"))
        if motor is not None
        else MotorParams()
    )
    colmap = parse_column_map(columns)
    drive = reader_options(load_inverter(inverter, dead_time), abc, voltage)
    from mhe_qp.cli._plausible import log_check_gate  # units first: an error is rc 2

    log_check_gate(log, model, ts=ts, columns=colmap, reader=drive)
    res = check_drive_log(log, model, ts=ts, max_rows=rows, columns=colmap, **drive)
    findings = res.findings
    for f in findings:
        typer.echo(f"mhe-qp: warning: {f}", err=True)
    for note in res.notes:
        typer.echo(f"mhe-qp: note: {note}", err=True)
    # the whole file through the reader estimate uses: its refusal is exit code 2
    with open_log(log, columns=colmap, ts=ts, motor=model, **drive) as stream:
        n = 0
        for chunk in stream:
            n += len(chunk)
        truth = "with truth" if stream.has_truth else "no truth columns"
        summary = f"{log}: {n} rows, T_s = {stream.ts:.6g} s, {truth}; {describe_stream(stream)}"
    verdict = f"{len(findings)} warning(s)" if findings else "no problems found"
    sys.stdout.write(f"{summary}; {verdict}\n")
    from mhe_qp.cli._assumed import motor_source, warn_default_motor

    warn_default_motor(motor_source(motor_path=motor), model)
    if findings:
        raise typer.Exit(1)


def _check_simulate(
    ts: float, duration: float, load: float, noise: float, vdc: float, theta0: float, seed: int
) -> None:
    """Refuse the numeric options of ``log simulate`` that are out of range (one line each)."""
    from mhe_qp.model.bounds import MAX_LOAD_NM, MAX_SAMPLES, MAX_TS_S, MAX_VOLTAGE_V, MIN_TS_S

    if not (math.isfinite(ts) and MIN_TS_S <= ts <= MAX_TS_S):
        raise InvalidParameterError(f"--ts must be {MIN_TS_S:g} … {MAX_TS_S:g} s, got {ts!r}")
    if not (math.isfinite(duration) and duration > 0):
        raise InvalidParameterError(f"--duration must be positive (s), got {duration!r}")
    if duration / ts > MAX_SAMPLES:
        raise InvalidParameterError(
            f"--duration {duration:g} s at T_s = {ts:g} s is more than {MAX_SAMPLES} samples"
        )
    if not (math.isfinite(load) and abs(load) <= MAX_LOAD_NM):
        raise InvalidParameterError(f"--load must be within ±{MAX_LOAD_NM:g} N·m")
    if not (math.isfinite(noise) and noise >= 0):
        raise InvalidParameterError(f"--noise must be >= 0 (A), got {noise!r}")
    if not (math.isfinite(vdc) and 0 < vdc <= MAX_VOLTAGE_V):
        raise InvalidParameterError(
            f"--vdc must be the DC-link voltage, above 0 and at most {MAX_VOLTAGE_V:g} V, "
            f"got {vdc!r}"
        )
    if not math.isfinite(theta0):
        raise InvalidParameterError(f"--theta0 must be finite, got {theta0!r}")
    if seed < 0:
        raise InvalidParameterError(f"--seed must be >= 0, got {seed}")


def _simulate_switching(
    out: Path, m, profile, duration: float, kw: dict, params: tuple, cols: tuple
) -> None:
    """``log simulate --switching``: the switching-level drive's log, written to ``out``."""
    from mhe_qp.logio import switchlog
    from mhe_qp.logio.atomic import write_bytes

    switching_params, dead_time_nominal, device, plan = params
    truth, exact = cols
    over_sw = {"device": device} if device is not None else {}
    over_fw = {} if dead_time_nominal is None else {"dead_time_nominal": dead_time_nominal}
    sw, fw = switchlog.load_switching_params(switching_params, over_sw, over_fw)
    if plan is not None:  # the commissioning run of the plan, rotor locked
        from mhe_qp.logio.commissioning_log import commissioning_log_csv

        text, rows = commissioning_log_csv(
            plan, m, sw, fw, v_dc=kw["vdc"], ts=kw["ts"], dead_time=kw["dead_time"],
            noise_std=kw["noise_std"], seed=kw["seed"],
        )  # fmt: skip
        write_bytes(out, text, allow_stdout=True)
        if str(out) != "-":
            typer.echo(f"wrote {out}: {rows} rows of the plan at standstill", err=True)
        return
    r = switchlog.simulate_switching_log(m, profile, duration, **kw, switching=sw, firmware=fw)
    write_bytes(out, switchlog.switching_log_csv(r, truth, exact), allow_stdout=True)
    if str(out) != "-":
        typer.echo(f"wrote {out}: {r.t.size} rows, T_s = {kw['ts']:g} s", err=True)


_SIM_SPEED = typer.Option(
    "1000",
    "--speed",
    help="Mechanical speed reference: rpm, or time:rpm points interpolated linearly "
    "(0:500,0.1:500,0.1001:1000).",
)
_SIM_MOTOR = typer.Option(
    None, "--motor", help="Motor TOML of the simulated motor (default: the paper's)."
)
_SIM_PWM = typer.Option(
    True, "--pwm/--average", help="Switching SVPWM inverter, or the average voltage."
)
_SIM_DELAY = typer.Option(
    True, "--delay/--no-delay", help="One-sample computational delay of the control."
)
_SIM_TRUTH = typer.Option(
    True, "--truth/--no-truth", help="Write the true theta_e, omega_e columns."
)
_SIM_SWITCHING = typer.Option(
    False,
    "--switching",
    help="The switching-level inverter and firmware (mhe_qp.drive): dead time, device "
    "drops, 12-bit phase ADC; the log adds d_a, d_b, d_c, v_dc, i_a, i_b, i_c.",
)
_SIM_SWITCHING_PARAMS = typer.Option(
    None, "--switching-params", help="TOML with \\[switching] and \\[firmware] (--switching)."
)
_SIM_PLAN = typer.Option(
    None,
    "--plan",
    help="With --switching: the commissioning run of this plan (mhe-qp identify inverter "
    "plan) at standstill, the log identify inverter fit reads; --speed, --load ignored.",
)
_SIM_DEAD_TIME_NOMINAL = typer.Option(
    None, "--dead-time-nominal", help="Dead time the firmware compensates (s, --switching)."
)
_SIM_EXACT = typer.Option(
    False,
    "--exact-voltage",
    help="Also write u_alpha_true, u_beta_true, i_alpha_true, i_beta_true (--switching).",
)


def simulate(
    out: Path = typer.Option(..., "--out", "-o", help="CSV to write (- for stdout)."),
    speed: str = _SIM_SPEED,
    duration: float = typer.Option(0.25, "--duration", help="Length of the log (s)."),
    load: float = typer.Option(1.0, "--load", help="Constant load torque (N·m)."),
    noise: float = typer.Option(0.01, "--noise", help="Current-sensor noise, std (A)."),
    motor: Path | None = _SIM_MOTOR,
    ts: float = typer.Option(1e-4, "--ts", help="Sampling = switching period (s)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the sensor noise."),
    vdc: float = typer.Option(311.0, "--vdc", help="DC-link voltage (V)."),
    pwm: bool = _SIM_PWM,
    delay: bool = _SIM_DELAY,
    truth: bool = _SIM_TRUTH,
    theta0: float = typer.Option(0.0, "--theta0", help="Electrical angle at t = 0 (rad)."),
    switching: bool = _SIM_SWITCHING,
    switching_params: Path | None = _SIM_SWITCHING_PARAMS,
    dead_time: float = typer.Option(0.0, "--dead-time", help="Dead time (s; --switching)."),
    dead_time_nominal: float | None = _SIM_DEAD_TIME_NOMINAL,
    device: str | None = typer.Option(None, "--device", help="mosfet or igbt (--switching)."),
    exact: bool = _SIM_EXACT,
    plan: Path | None = _SIM_PLAN,
) -> None:
    """Simulate a speed-controlled drive and write its log (CSV, truth columns included).

    Sensored closed loop (speed PI, dq current PI at the true angle), switching SVPWM
    inverter, currents sampled at the carrier valley with Gaussian noise. Row k: t_k,
    u (average over [t_k, t_k + T_s)), i sampled at t_k, θ_e, ω_e (electrical rad, rad/s).
    With --switching the drive of ``mhe-qp run`` on the switching-level inverter closed on
    its encoder from standstill: u is the firmware's commanded voltage
    (mhe_qp/docs/inverter.md).
    """
    from mhe_qp.logio.atomic import check_output, write_bytes
    from mhe_qp.logio.logsim import simulate_drive_log
    from mhe_qp.model.motor import MotorParams

    check_output(out, allow_stdout=True, option="--out")
    from mhe_qp.logio.outputs import check_distinct

    check_distinct({"--out": out}, {"--motor": motor, "--plan": plan})
    _check_simulate(ts, duration, load, noise, vdc, theta0, seed)
    profile = parse_profile(speed)
    m = MotorParams.from_toml(motor) if motor is not None else MotorParams()
    only = {"--switching-params": switching_params, "--dead-time": dead_time or None}
    only.update({"--dead-time-nominal": dead_time_nominal, "--device": device, "--plan": plan})
    given = [k for k, v in only.items() if v is not None] + (["--exact-voltage"] * exact)
    if given and not switching:
        raise InvalidParameterError(f"{given[0]} applies to --switching only; add --switching")
    if switching:
        kw = {"load_nm": load, "vdc": vdc, "delay": delay, "noise_std": noise, "seed": seed}
        kw.update(ts=ts, theta0=theta0, dead_time=dead_time)
        _simulate_switching(
            out,
            m,
            profile,
            duration,
            kw,
            (switching_params, dead_time_nominal, device, plan),
            (truth, exact),
        )
        return
    log = simulate_drive_log(
        m,
        profile,
        duration,
        ts=ts,
        load_nm=load,
        vdc=vdc,
        pwm=pwm,
        delay=delay,
        noise_std=noise,
        theta0=theta0,
        seed=seed,
    )
    write_bytes(out, _log_csv(log, truth), allow_stdout=True)
    if str(out) != "-":
        import numpy as np

        u_lim = vdc / math.sqrt(3.0)  # the linear range of SVPWM, every row within it
        held = int(np.count_nonzero(np.hypot(log.u[:, 0], log.u[:, 1]) >= u_lim * (1 - 1e-9)))
        typer.echo(
            f"wrote {out}: {log.t.size} rows, T_s = {ts:g} s; |u| <= V_dc/√3 = {u_lim:.1f} V"
            + (f" ({held} rows at the limit)" if held else ""),
            err=True,
        )
    from mhe_qp.cli._assumed import motor_source, warn_default_motor

    warn_default_motor(motor_source(motor_path=motor), m)


def sample(
    out: Path = typer.Option(..., "--out", "-o", help="CSV to write (- for stdout)."),
    firmware: bool = typer.Option(
        False,
        "--firmware",
        help="The sample firmware log instead: duties d_a, d_b, d_c, v_dc and phase "
        "currents i_a, i_b (2 µs of dead time not compensated).",
    ),
    inverter_out: Path | None = typer.Option(
        None, "--inverter-out", help="With --firmware: also write its inverter TOML."
    ),
) -> None:
    """Write the sample log shipped with mhe-qp (paper's motor, 0.25 s, with truth).

    Made by ``mhe-qp log simulate --speed 0:500,0.1:500,0.1001:1000 --duration 0.25``
    (1 N·m load, 0.01 A noise, T_s = 100 µs, seed 0). ``--firmware``: the same run as a
    drive's firmware logs it (``python -m mhe_qp.logio.firmware_sample`` makes it).
    """
    from mhe_qp.logio.atomic import check_output, write_bytes

    if inverter_out is not None and not firmware:
        raise InvalidParameterError("--inverter-out goes with --firmware")
    check_output(out, allow_stdout=True, option="--out")
    if inverter_out is not None:
        check_output(inverter_out, option="--inverter-out")
    name = _SAMPLE_FIRMWARE if firmware else _SAMPLE_LOG
    data = resources.files("mhe_qp").joinpath("data", name).read_bytes()
    write_bytes(out, data, allow_stdout=True)
    if inverter_out is not None:
        inv = resources.files("mhe_qp").joinpath("data", _SAMPLE_INVERTER).read_bytes()
        write_bytes(inverter_out, inv)
        typer.echo(f"wrote {inverter_out}", err=True)
    if str(out) != "-":
        typer.echo(f"wrote {out}", err=True)


def register(app: typer.Typer) -> None:
    """Add the ``log`` command group to ``app``."""
    group = typer.Typer(
        help="Drive logs: check one for set-up mistakes, simulate one, write the sample.",
        no_args_is_help=True,
    )

    group.command("check")(check)

    group.command("simulate")(simulate)

    group.command("sample")(sample)

    app.add_typer(group, name="log")
