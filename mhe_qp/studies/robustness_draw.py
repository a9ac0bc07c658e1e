"""The robustness study's distribution: motor designs, operating conditions, sensors, inverter.

Everything is drawn from explicit seeds (:func:`draw_build` from ``(seed, group)``,
:func:`draw_run` from ``(seed, run)``), so a run's log depends on nothing else.

A *build* (one per ``runs_per_build`` runs; one compiled estimator per estimator) draws what
a C build fixes: the motor design, its nominal data being the estimator's model (the
datasheet), the sample time and the horizon N and precision of the estimators that take
them. The motor design, consistent by construction:

=====================  ==========================================================  ==========
quantity               drawn / derived                                             unit
=====================  ==========================================================  ==========
rated power P_r        log-uniform 50 W … 5 kW                                      W
rated speed n_r        log-uniform 1000 … 6000 rpm                                  rpm
pole pairs p           integer 1 … 8                                                –
DC link V_dc           log-uniform over [max(24, P_r/20), min(560, 2 P_r/W)]        V
ψ_f                    back-EMF at n_r = 0.6 … 0.85 × V_dc/√3                       Wb
rated current I_r      P_r / (1.5 ψ_f ω_r) (ω_r electrical)                         A
L                      reactance ω_r L I_r = 0.1 … 0.5 × ψ_f ω_r (per unit)         H
R                      drop R I_r = 0.01 … 0.08 × ψ_f ω_r (log-uniform, per unit)   Ω
J                      time to n_r at rated torque 10 … 200 ms (log-uniform)        kg·m²
T_s                    log-uniform 50 … 200 µs, whole µs                            s
N                      1, 2, 3, 5, 8, 10, 15, 20 in turn (build g: N[g mod 8])      –
precision              double, float: builds 0–7 double, 8–15 float, …              –
=====================  ==========================================================  ==========

A *run* draws the rest, for the log of a sensored bench (the drive closed on the true angle,
dq PI current control with one sample of delay, :func:`mhe_qp.drive.simulate_drive`):

- the true motor: the datasheet's R, L, ψ_f, J each divided by a factor uniform in
  [1 − m, 1 + m] (m = ``mismatch``, default 0.2: the estimator's model is that factor times
  the truth, as ``r_error`` in :mod:`.sweep`);
- a speed profile (one of eight, equally likely; speeds as a share of n_r): steady low
  (1–10 %, log-uniform), steady high (10–90 %), a ramp (between two speeds of 5–90 %, either
  sign), a speed step (5–60 % to 10–90 % at half time), a slow reversal (±2–10 %, through
  zero in 0.1–0.3 s), a fast reversal (±10–50 % in 20–60 ms), a start from standstill (at
  rest for 20–50 ms, then a ramp to 5–50 % in 0.1–0.2 s) and a load step (steady 5–80 %,
  load 10 % → 50–100 % of the rated torque at half time); the other profiles carry a
  constant load of 0–30 % of the rated torque;
- the initial rotor angle, uniform in (−π, π] (every estimator starts at 0);
- the current sensors: noise 0.1–1 % of I_r (log-uniform), an ADC of 10, 12 or 14 bits over
  ±2.5 × the current limit (1.5 I_r), an offset of 0–4 counts per phase and a gain error
  within ±2 % per phase (phases a and b measured, c = −a − b);
- the inverter's dead time t_d, 0.2–3 µs (below T_s/10), compensated by the firmware:
  with the average inverter model (:class:`mhe_qp.drive.plant.Inverter`) what is left is
  the uncompensated share, 0 … 50 % of t_d (and all of it in a fifth of the runs); a share
  ``switching_share`` of the runs (default 5 %) runs the switching-level inverter and firmware
  (:mod:`mhe_qp.drive.switching_drive`: MOSFETs below 150 V, IGBTs above, device drops,
  node capacitance, the firmware compensating a nominal dead time 0.7–1.3 × t_d), whose own
  ADC model (bits, offsets, gains, noise) replaces the sensor model above;
- the log length, uniform in the spec's ``duration`` range.

If the sensored drive itself loses control, the run is drawn again from a derived seed (at
most :data:`REDRAWS` times; the run records how many redraws it took).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mhe_qp.drive.inverter_params import FirmwareParams, SwitchingParams
from mhe_qp.drive.sim import DriveConfig
from mhe_qp.model.motor import MotorParams

__all__ = [
    "HORIZONS",
    "PROFILES",
    "REDRAWS",
    "Build",
    "RunDraw",
    "draw_build",
    "draw_run",
    "measured_currents",
]

#: Horizons of the builds, in turn.
HORIZONS = (1, 2, 3, 5, 8, 10, 15, 20)
#: Speed profiles of the runs.
PROFILES = (
    "steady low",
    "steady high",
    "ramp",
    "speed step",
    "slow reversal",
    "fast reversal",
    "standstill start",
    "load step",
)
#: Redraws of a run whose sensored drive loses control.
REDRAWS = 5
_SQRT3 = math.sqrt(3.0)
_RPM = 60.0 / (2.0 * math.pi)


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


@dataclass(frozen=True)
class Build:
    """What one build fixes (see the module docstring).

    Attributes
    ----------
    group : int
    motor : MotorParams
        The datasheet motor: the estimators' model.
    power_w, v_dc, i_rated : float
        Rated power (W), DC link (V), rated current (A).
    ts : float
        Sample time (s).
    horizon : int
    float32 : bool
    """

    group: int
    motor: MotorParams
    power_w: float
    v_dc: float
    i_rated: float
    ts: float
    horizon: int
    float32: bool


def draw_build(seed: int, group: int) -> Build:
    """The motor design, T_s, N and precision of build ``group``."""
    rng = np.random.default_rng([seed, group, 0])
    power = _log_uniform(rng, 50.0, 5000.0)
    rated_rpm = _log_uniform(rng, 1000.0, 6000.0)
    p = int(rng.integers(1, 9))
    v_dc = _log_uniform(rng, max(24.0, power / 20.0), min(560.0, 2.0 * power))
    w_r = p * rated_rpm / _RPM
    e_r = float(rng.uniform(0.6, 0.85)) * v_dc / _SQRT3
    psi = e_r / w_r
    i_r = power / (1.5 * e_r)
    ell = float(rng.uniform(0.1, 0.5)) * e_r / (w_r * i_r)
    r = _log_uniform(rng, 0.01, 0.08) * e_r / i_r
    t_rated = 1.5 * p * psi * i_r
    j = _log_uniform(rng, 0.01, 0.2) * t_rated / (rated_rpm / _RPM)
    ts = round(_log_uniform(rng, 50e-6, 200e-6), 6)
    motor = MotorParams(R=r, L=ell, psi_f=psi, pole_pairs=p, J=j, rated_rpm=rated_rpm)
    horizon = HORIZONS[group % len(HORIZONS)]
    float32 = bool((group // len(HORIZONS)) % 2)
    return Build(group, motor, power, v_dc, i_r, ts, horizon, float32)


@dataclass(frozen=True)
class RunDraw:
    """One run's drive configuration and what the log's sensors add afterwards.

    Attributes
    ----------
    drive : DriveConfig
    profile : str
        One of :data:`PROFILES`.
    errors : dict
        ``r_error``, ``l_error``, ``psi_error``, ``j_error``: the estimator's model / truth.
    sensor : dict
        ``offset_a`` (a, b; A), ``gain`` (a, b), applied by :func:`measured_currents` (the
        average inverter only; the switching firmware has its own).
    info : dict
        Scalars for the results table (dead time, its residual, ADC step, noise, …).
    """

    drive: DriveConfig
    profile: str
    errors: dict
    sensor: dict
    info: dict


def _profile(rng: np.random.Generator, kind: str, n_r: float, t_r: float, d: float):
    """(speed profile, load profile) of ``kind`` for a log of d (s); rpm and N·m."""
    base = ((0.0, float(rng.uniform(0.0, 0.3)) * t_r),)
    sign = float(rng.choice([-1.0, 1.0]))
    half = 0.5 * d
    if kind == "steady low":
        return ((0.0, sign * _log_uniform(rng, 0.01, 0.1) * n_r),), base
    if kind == "steady high":
        return ((0.0, sign * float(rng.uniform(0.1, 0.9)) * n_r),), base
    if kind == "ramp":
        a, b = (float(rng.uniform(0.05, 0.9)) * n_r * float(rng.choice([-1.0, 1.0])) for _ in "ab")
        return ((0.0, a), (0.05, a), (d, b)), base
    if kind == "speed step":
        a, b = float(rng.uniform(0.05, 0.6)) * n_r, float(rng.uniform(0.1, 0.9)) * n_r
        return ((0.0, sign * a), (half, sign * a), (half, sign * b)), base
    if kind in ("slow reversal", "fast reversal"):
        slow = kind == "slow reversal"
        n = float(rng.uniform(0.02, 0.1) if slow else rng.uniform(0.1, 0.5)) * n_r
        span = float(rng.uniform(0.1, 0.3) if slow else rng.uniform(0.02, 0.06))
        t0 = min(0.15, 0.3 * d)
        return ((0.0, sign * n), (t0, sign * n), (t0 + span, -sign * n)), base
    if kind == "standstill start":
        rest = float(rng.uniform(0.02, 0.05))
        ramp = float(rng.uniform(0.1, 0.2))
        n = sign * float(rng.uniform(0.05, 0.5)) * n_r
        return ((0.0, 0.0), (rest, 0.0), (rest + ramp, n)), base
    n = sign * float(rng.uniform(0.05, 0.8)) * n_r  # load step
    lo, hi = 0.1 * t_r, float(rng.uniform(0.5, 1.0)) * t_r
    return ((0.0, n),), ((0.0, lo), (half, lo), (half, hi))


def _true_motor(
    rng: np.random.Generator, m: MotorParams, mismatch: float
) -> tuple[dict[str, float], MotorParams]:
    """The simulated motor: ``m`` with R, L, ψ_f and J divided by factors drawn in ±``mismatch``.

    Returns the factors (keys ``r``, ``l``, ``psi``, ``j``) and the motor.
    """
    f = {k: float(rng.uniform(1.0 - mismatch, 1.0 + mismatch)) for k in ("r", "l", "psi", "j")}
    true = MotorParams(
        R=m.R / f["r"],
        L=m.L / f["l"],
        psi_f=m.psi_f / f["psi"],
        pole_pairs=m.pole_pairs,
        J=m.J / f["j"],
        rated_rpm=m.rated_rpm,
    )
    return f, true


def _drive_and_sensor(
    rng: np.random.Generator, build: Build, common: dict, switching: bool, adc: tuple, inv: tuple
) -> tuple[DriveConfig, dict]:
    """The run's drive and the sensor errors the estimator's log sees.

    ``adc`` is (bits, range A, LSB A, offsets A, gains) of the three phases; ``inv`` is (dead
    time s, the firmware's nominal dead time s, the average inverter's uncompensated share,
    noise std A). On the switching inverter the firmware's ADC carries the offsets and gains;
    on the average one they are applied to the log's two currents.
    """
    bits, adc_range, lsb, offsets, gains = adc
    dead, nominal, residual, noise = inv
    if switching:
        fw = FirmwareParams(
            adc_bits=bits,
            adc_range_a=adc_range,
            adc_offset_a=tuple(float(x) for x in offsets),
            adc_gain=tuple(float(x) for x in gains),
            dead_time_nominal=min(nominal, 0.099 * build.ts),
            comp_threshold_a=0.02 * build.i_rated,
        )
        sw = _switching_params(rng, build)
        drive = DriveConfig(
            **common,
            dead_time=dead,
            noise_std=noise,
            inverter="switching",
            switching=sw,
            firmware=fw,
        )
        sensor = {"offset_a": (0.0, 0.0), "gain": (1.0, 1.0)}
    else:
        drive = DriveConfig(
            **common, dead_time=dead * residual, noise_std=noise, adc_lsb=lsb, inverter="average"
        )
        sensor = {"offset_a": tuple(offsets[:2]), "gain": tuple(gains[:2])}
    return drive, sensor


def draw_run(
    seed: int,
    run: int,
    build: Build,
    *,
    duration: tuple[float, float],
    mismatch: float,
    switching_share: float,
    redraw: int = 0,
) -> RunDraw:
    """Run ``run``'s drive configuration (``redraw`` > 0: the redraws' derived streams)."""
    rng = np.random.default_rng([seed, run, 1, redraw])
    m = build.motor
    f, true = _true_motor(rng, m, mismatch)
    d = float(rng.uniform(*duration))
    kind = PROFILES[int(rng.integers(len(PROFILES)))]
    t_r = 1.5 * m.pole_pairs * m.psi_f * build.i_rated
    speed, load = _profile(rng, kind, m.rated_rpm, t_r, d)
    i_max = 1.5 * build.i_rated
    bits = int(rng.choice([10, 12, 14]))
    adc_range = 2.5 * i_max
    lsb = 2.0 * adc_range / 2**bits
    noise = _log_uniform(rng, 0.001, 0.01) * build.i_rated
    offsets = rng.integers(0, 5, size=3) * rng.choice([-1.0, 1.0], size=3) * lsb
    gains = 1.0 + rng.uniform(-0.02, 0.02, size=3)
    dead = min(float(rng.uniform(0.2e-6, 3e-6)), 0.099 * build.ts)
    uncompensated = bool(rng.uniform() < 0.2)
    residual = 1.0 if uncompensated else float(rng.uniform(0.0, 0.5))
    switching = bool(rng.uniform() < switching_share)
    nominal = dead * float(rng.uniform(0.7, 1.3))
    theta0 = float(rng.uniform(-math.pi, math.pi))
    common = {
        "motor": true,
        "ts": build.ts,
        "duration": d,
        "speed_profile": speed,
        "load_profile": load,
        "startup": "none",
        "i_max": i_max,
        "v_dc": build.v_dc,
        "theta0": theta0,
        "seed": int(rng.integers(0, 2**31 - 1)),
    }
    adc = (bits, adc_range, lsb, offsets, gains)
    drive, sensor = _drive_and_sensor(
        rng, build, common, switching, adc, (dead, nominal, residual, noise)
    )
    info = {
        "duration_s": d,
        "theta0": theta0,
        "noise_std": noise,
        "adc_bits": bits,
        "adc_lsb": lsb,
        "offset_max_a": float(np.max(np.abs(offsets))),
        "gain_error_max": float(np.max(np.abs(gains - 1.0))),
        "dead_time_s": dead,
        "dead_time_residual_s": (dead - nominal) if switching else dead * residual,
        "switching": switching,
        "speed_max_rpm": float(max(abs(v) for _, v in speed)),
        "speed_min_rpm": float(min(abs(v) for _, v in speed)),
    }
    errors = {f"{k}_error": v for k, v in f.items()}
    return RunDraw(drive, kind, errors, sensor, info)


def _switching_params(rng: np.random.Generator, build: Build) -> SwitchingParams:
    """Devices by DC link (MOSFETs below 150 V, IGBTs above), drops scaled to the current."""
    device = "mosfet" if build.v_dc < 150.0 else "igbt"
    scale = 10.0 / build.i_rated
    return SwitchingParams(
        device=device,
        r_on=float(rng.uniform(0.01, 0.08)) * scale,
        v_ce0=float(rng.uniform(0.8, 1.5)),
        r_ce=float(rng.uniform(0.02, 0.1)) * scale,
        v_f=float(rng.uniform(0.7, 1.5)),
        r_f=float(rng.uniform(0.01, 0.05)) * scale,
        c_node=float(rng.uniform(0.3e-9, 3e-9)),
    )


def measured_currents(i_meas: np.ndarray, sensor: dict) -> np.ndarray:
    """The αβ currents after phase a and b sensors with offset (A) and gain (phase c = −a − b)."""
    i_a = i_meas[:, 0]
    i_b = -0.5 * i_meas[:, 0] + 0.5 * _SQRT3 * i_meas[:, 1]
    (o_a, o_b), (g_a, g_b) = sensor["offset_a"], sensor["gain"]
    a = g_a * i_a + o_a
    b = g_b * i_b + o_b
    return np.column_stack([a, (a + 2.0 * b) / _SQRT3])
