"""Drive logs from the switching-level inverter: ``mhe-qp log simulate --switching``.

The drive of :mod:`mhe_qp.drive` with ``inverter = "switching"``
(:mod:`mhe_qp.drive.switching_drive`), closed on its encoder from standstill (speed PI,
dq current PI, one-period delay), with the power stage's dead time and device drops and the
firmware's ADC and dead-time compensation; the log is what the firmware records. Columns
(DESIGN §5, §8), row k at t_k:

================================  ===========================================================
``t``                             sample time (s)
``u_alpha, u_beta``               the firmware's commanded voltage for [t_k, t_{k+1}): the
                                  Clarke transform of V_dc (d_x − c_x), c_x its compensation (V)
``i_alpha, i_beta``               the Clarke transform of the measured phase currents (A)
``theta_e, omega_e``              truth: electrical angle (rad), speed (rad/s) (``truth``)
``d_a, d_b, d_c``                 duties as loaded into the timer, compensation included (-)
``v_dc``                          DC-link voltage (V)
``i_a, i_b, i_c``                 phase currents as the ADC measured them (A)
``u_alpha_true, u_beta_true``     the exact average voltage over [t_k, t_{k+1}) (V) (``exact``)
``i_alpha_true, i_beta_true``     the plant's currents at t_k (A) (``exact``)
================================  ===========================================================

A reader that looks for ``u_alpha, u_beta`` first (``mhe-qp estimate``) takes the commanded
voltage; the duties are there for the readers of duty logs.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from mhe_qp.drive.inverter_params import FirmwareParams, SwitchingParams
from mhe_qp.drive.sim import DriveConfig, DriveResult, simulate_drive
from mhe_qp.errors import InvalidParameterError
from mhe_qp.logio.firmware_sample import firmware_log_csv
from mhe_qp.model.motor import MotorParams

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "load_switching_params",
    "simulate_switching_log",
    "switching_columns",
    "switching_log_csv",
]


def load_switching_params(
    path: str | Path | None,
    switching: Mapping[str, object] | None = None,
    firmware: Mapping[str, object] | None = None,
) -> tuple[SwitchingParams, FirmwareParams]:
    """The power stage and firmware from a TOML file's ``[switching]`` and ``[firmware]``.

    Parameters
    ----------
    path : str or Path or None
        A TOML file with the tables ``[switching]`` and ``[firmware]`` (the keys of
        :class:`SwitchingParams` and :class:`FirmwareParams`), or None for the defaults.
    switching, firmware : mapping, optional
        Keys that override the file's (command-line flags).

    Raises
    ------
    InvalidParameterError
        A missing or unreadable file, an unknown table or key, a bad value (one line naming
        the file, table and key).
    """
    data: dict = {}
    where = "switching parameters"
    if path is not None:
        where = str(path)
        try:
            data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:
            raise InvalidParameterError(f"{path}: cannot read ({exc})") from None
        except tomllib.TOMLDecodeError as exc:
            raise InvalidParameterError(f"{path}: not valid TOML ({exc})") from None
        bad = sorted(set(data) - {"switching", "firmware"})
        if bad:
            raise InvalidParameterError(
                f"{path}: unknown table(s) {', '.join(bad)}; the file has [switching] and "
                "[firmware]"
            )
    out = []
    for name, cls, extra in (
        ("switching", SwitchingParams, switching),
        ("firmware", FirmwareParams, firmware),
    ):
        table = {**data.get(name, {}), **(extra or {})}
        table = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
        try:
            out.append(cls(**table))
        except ValidationError as exc:
            err = exc.errors(include_url=False)[0]
            loc = ".".join(str(p) for p in err["loc"])
            msg = str(err["msg"]).removeprefix("Value error, ")
            msg = msg[:1].lower() + msg[1:]
            got = f", got {err['input']!r}" if loc else ""
            raise InvalidParameterError(f"{where}: {name}.{loc}: {msg}{got}") from None
    return out[0], out[1]


def simulate_switching_log(
    motor: MotorParams,
    speed_rpm: float | Sequence[tuple[float, float]],
    duration: float,
    *,
    ts: float = 1e-4,
    load_nm: float = 1.0,
    vdc: float = 311.0,
    delay: bool = True,
    noise_std: float = 0.01,
    theta0: float = 0.0,
    seed: int = 0,
    dead_time: float = 0.0,
    switching: SwitchingParams | None = None,
    firmware: FirmwareParams | None = None,
) -> DriveResult:
    """Run the sensored switching drive and return its traces.

    Parameters
    ----------
    motor : MotorParams
        The simulated motor.
    speed_rpm : float or sequence of (t, rpm)
        Mechanical speed reference (rpm), or points (s, rpm) interpolated linearly.
    duration : float
        Length of the log (s).
    ts : float
        Sampling = PWM period (s).
    load_nm : float
        Constant load torque (N·m).
    vdc : float
        DC-link voltage (V).
    delay : bool
        One-period computational delay.
    noise_std : float
        Noise on each phase current, standard deviation (A).
    theta0 : float
        Rotor electrical angle at t = 0 (rad).
    seed : int
        Seed of the noise.
    dead_time : float
        True dead time (s).
    switching, firmware : SwitchingParams, FirmwareParams, optional
        The power stage and the firmware (defaults: their defaults).

    Returns
    -------
    DriveResult
        With its ``switching`` trace (duties, phase currents, exact voltage).

    Raises
    ------
    InvalidParameterError
        On a bad value (one line naming the field), or if the drive lost control.
    """
    profile = ((0.0, float(speed_rpm)),) if isinstance(speed_rpm, (int, float)) else speed_rpm
    cfg = DriveConfig(
        motor=motor,
        ts=ts,
        duration=duration,
        speed_profile=tuple(tuple(p) for p in profile),
        load_profile=((0.0, float(load_nm)),),
        current_pi_bandwidth_hz=500.0,
        speed_pi_bandwidth_hz=20.0,
        friction=1e-4,
        v_dc=vdc,
        dead_time=dead_time,
        delay=delay,
        noise_std=noise_std,
        seed=seed,
        theta0=theta0,
        startup="none",
        inverter="switching",
        switching=switching or SwitchingParams(),
        firmware=firmware or FirmwareParams(),
    )
    r = simulate_drive(cfg)
    if r.lost_control:
        raise InvalidParameterError(
            f"the simulated drive lost control at t = {r.lost_time:.4g} s; lower the speed, the "
            "load or the dead time, or raise --vdc"
        )
    return r


def switching_columns(r: DriveResult, truth: bool = True, exact: bool = False) -> dict:
    """The log's columns (module docstring) of a switching-drive result, by name."""
    sw = r.switching
    cols = {
        "t": r.t,
        "u_alpha": r.u_ab[:, 0],
        "u_beta": r.u_ab[:, 1],
        "i_alpha": r.i_meas[:, 0],
        "i_beta": r.i_meas[:, 1],
    }
    if truth:
        cols.update(theta_e=r.theta, omega_e=r.omega)
    cols.update(d_a=sw.d_abc[:, 0], d_b=sw.d_abc[:, 1], d_c=sw.d_abc[:, 2])
    cols.update(v_dc=np.full(r.t.size, sw.v_dc))
    cols.update(i_a=sw.i_abc[:, 0], i_b=sw.i_abc[:, 1], i_c=sw.i_abc[:, 2])
    if exact:
        cols.update(u_alpha_true=sw.u_true[:, 0], u_beta_true=sw.u_true[:, 1])
        cols.update(i_alpha_true=r.i_ab[:, 0], i_beta_true=r.i_ab[:, 1])
    return cols


def switching_log_csv(r: DriveResult, truth: bool = True, exact: bool = False) -> bytes:
    """The log as CSV bytes (a header line, ``%.10g`` numbers)."""
    return firmware_log_csv(switching_columns(r, truth, exact))
