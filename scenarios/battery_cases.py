"""The battery's cases and logs: the sensored bench drives, their faults, the metrics, the bound.

See :mod:`mhe_qp.scenarios.battery` for what the cases are and how they are scored; that module
re-exports every public name here.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from mhe_qp.drive import DriveConfig
from mhe_qp.drive.salient_drive import simulate_any_drive
from mhe_qp.drive.sim import model_with_mismatch
from mhe_qp.estimators.config import EstimatorConfig
from mhe_qp.model.angles import wrap_angle_array
from mhe_qp.model.motor import MotorParams

__all__ = [
    "BAD_START_RAD",
    "CONVERGED_DEG",
    "CONVERGENCE_S",
    "EVENT_S",
    "EXACT",
    "GLITCHES",
    "LOAD_STEP",
    "LOW_SPEED",
    "LOW_SPEED_BAD_START",
    "REVERSAL",
    "SEED",
    "SEEDS",
    "SLOW_REVERSAL",
    "SLOW_REVERSAL_BAD_START",
    "SPEED_STEPS",
    "WRONG_MODEL",
    "ZERO_CROSSING_S",
    "Case",
    "Log",
    "bench_drive",
    "cases",
    "glitch",
    "make_log",
    "metrics",
    "run_estimator",
    "theta_bound",
    "with_inverter",
    "with_seed",
]

#: Metrics start here (s).
CONVERGENCE_S = 0.1
#: Length of the per-event window (s).
EVENT_S = 0.1
#: |θ error| below which an estimator counts as converged (electrical degrees).
CONVERGED_DEG = 2.0
#: Glitches: single-sample spikes (every, amplitude A), bursts (every, length), dropouts.
SPIKE_EVERY_S, SPIKE_A = 0.02, 3.0
BURST_EVERY_S, BURST_LEN = 0.05, 3
DROPOUT_EVERY_S, DROPOUT_LEN = 0.07, 5
#: Sensor offset (A) on (a, b) and gain of b.
SENSOR_OFFSET_A = (0.05, -0.03)
SENSOR_GAIN_B = 1.03
#: The second motor: 3 pole pairs, another R, L, ψ_f, J; sampled at 8 kHz.
MOTOR2 = MotorParams(R=0.9, L=2.0e-3, psi_f=0.075, pole_pairs=3, J=3.0e-4, rated_rpm=3000.0)
TS2 = 1.25e-4
#: The noise seeds of every case: the battery runs each case once per seed and pools the
#: metrics (a single noise draw hides start-up failures that another shows). The EKF is tuned
#: on the first seed alone, as the default MHE was, so the other seeds are held out for both.
SEEDS = (1, 2, 3, 4, 5, 6, 7, 8)
SEED = SEEDS[0]
#: The rotor's start (rad) in the bad-start cases: 143° from the estimators' θ0 = 0, beyond the
#: 90° within which an EKF settles into the near branch (every other case starts at 1 rad).
BAD_START_RAD = 2.5
_OFF = f"rotor {round(math.degrees(BAD_START_RAD))}° off"
#: The bad-start cases' names: the 70 rpm drive and the slow reversal from :data:`BAD_START_RAD`.
LOW_SPEED_BAD_START, SLOW_REVERSAL_BAD_START = f"70 rpm, {_OFF}", f"±60 rpm slow, {_OFF}"
_RPM = 60.0 / (2.0 * math.pi)
#: When the reversals cross zero speed (s; :func:`cases`).
ZERO_CROSSING_S = 0.25
#: Case names the targets refer to (see :func:`cases`).
LOAD_STEP, SPEED_STEPS = "1000 rpm, 0.5 N·m step", "500→700→500 rpm"
REVERSAL, SLOW_REVERSAL = "±300 rpm, 1500 rpm/s", "±60 rpm, 300 rpm/s (slow)"
WRONG_MODEL, LOW_SPEED = "1000 rpm step, wrong model", "70 rpm"
GLITCHES = "1000 rpm step, current glitches"


@dataclass(frozen=True)
class Case:
    """One battery case: the drive that makes the log, its faults and the estimators' model."""

    name: str
    config: DriveConfig
    events: tuple[float, ...]
    model: MotorParams | None = None  # estimators' model (None: the true motor)
    faults: tuple[str, ...] = ()  # "glitches", "sensor" (applied to the logged currents)
    nominal: bool = True  # used to tune the EKF


@dataclass(frozen=True)
class Log:
    """A sensored-bench log: measured i_k, applied u_k over [t_k, t_{k+1}), truth."""

    i: np.ndarray
    u: np.ndarray
    theta_e: np.ndarray
    omega_e: np.ndarray
    ts: float
    pole_pairs: int
    i_true: np.ndarray | None = None  # the plant's currents (A), for the bound
    t_load: np.ndarray | None = None  # the load torque (N·m), for the bound
    u_true: np.ndarray | None = None  # the switching inverter's exact voltage (V)


def bench_drive(
    duration: float,
    speed,
    load=((0.0, 0.1),),
    *,
    motor: MotorParams | None = None,
    ts: float = 1e-4,
    dead_time: float = 0.0,
    theta0: float = 1.0,
) -> DriveConfig:
    """The sensored bench drive of a battery case (closed on the true angle; DESIGN §5 timing).

    Parameters
    ----------
    duration : float
        Length of the log (s).
    speed, load : sequence of (t, value)
        Speed reference (mechanical rpm) and load torque (N·m) profiles.
    motor : MotorParams, optional
        The plant (default: the paper's motor).
    ts : float
        Sampling period T_s (s).
    dead_time : float
        Inverter dead time (s).
    theta0 : float
        The rotor's start (electrical rad).

    Returns
    -------
    DriveConfig
        Start-up ``"none"``, 0.02 A current noise, 5 mA ADC quantisation, seed :data:`SEED`.
    """
    return DriveConfig(
        motor=motor or MotorParams(),
        ts=ts,
        duration=duration,
        speed_profile=tuple(speed),
        load_profile=tuple(load),
        startup="none",
        noise_std=0.02,
        adc_lsb=0.005,
        theta0=theta0,
        seed=SEED,
        dead_time=dead_time,
    )


def cases(quick: bool = False, salient: bool = False) -> list[Case]:
    """The battery's cases; ``quick`` shortens the steady and step logs (events move with it).

    ``salient``: the salient set instead (:mod:`mhe_qp.scenarios.benchmarks.salient_cases`).
    """
    if salient:
        from mhe_qp.scenarios.benchmarks.salient_cases import salient_cases

        return salient_cases(quick)
    d = 0.3 if quick else 0.5
    t1 = 0.5 * d  # load / speed step time
    load_step = bench_drive(d, ((0.0, 1000.0),), ((0.0, 0.0), (t1, 0.0), (t1, 0.5)))
    wrong = model_with_mismatch(MotorParams(), r=1.2, l=0.9, psi_f=1.1)
    ts1, ts2 = (0.12, 0.2) if quick else (0.15, 0.3)
    # the reversals and the acceleration keep their length when quick
    z = ZERO_CROSSING_S  # the middle of both ramps
    rev = ((0.0, 300.0), (0.05, 300.0), (0.45, -300.0))  # 1500 rpm/s
    slow = ((0.0, 60.0), (0.05, 60.0), (0.45, -60.0))  # 300 rpm/s
    acc = ((0.0, 200.0), (0.12, 200.0), (0.32, 1500.0))  # 6500 rpm/s
    low_step = bench_drive(d, ((0.0, 150.0),), ((0.0, 0.05), (t1, 0.05), (t1, 0.4)))
    m2 = bench_drive(d, ((0.0, 800.0),), ((0.0, 0.05), (t1, 0.05), (t1, 0.3)), motor=MOTOR2, ts=TS2)
    return [
        Case("1000 rpm, 0.5 N·m step", load_step, (t1,)),
        Case(
            "500→700→500 rpm",
            bench_drive(d, ((0.0, 500.0), (ts1, 500.0), (ts1, 700.0), (ts2, 700.0), (ts2, 500.0))),
            (ts1, ts2),
        ),
        Case("170 rpm", bench_drive(d, ((0.0, 170.0),)), ()),
        Case("70 rpm", bench_drive(d, ((0.0, 70.0),)), ()),
        Case("±300 rpm, 1500 rpm/s", bench_drive(0.5, rev), (0.05, z)),
        Case("200→1500 rpm in 0.2 s", bench_drive(0.5, acc), (0.12, 0.32)),
        Case("150 rpm, 0.4 N·m step", low_step, (t1,)),
        Case("±60 rpm, 300 rpm/s (slow)", bench_drive(0.5, slow), (0.05, z)),
        Case("1000 rpm step, wrong model", load_step, (t1,), wrong, nominal=False),
        Case("70 rpm, wrong model", bench_drive(d, ((0.0, 70.0),)), (), wrong, nominal=False),
        Case("3 pole pairs, 8 kHz, 800 rpm step", m2, (t1,)),
        Case(
            "dead time 2 µs, 300 rpm",
            bench_drive(d, ((0.0, 300.0),), dead_time=2e-6),
            (),
            nominal=False,
        ),
        Case(
            "sensor offset + gain, 500 rpm",
            bench_drive(d, ((0.0, 500.0),)),
            (),
            faults=("sensor",),
            nominal=False,
        ),
        Case(
            "1000 rpm step, current glitches", load_step, (t1,), faults=("glitches",), nominal=False
        ),
        Case(
            LOW_SPEED_BAD_START,
            bench_drive(d, ((0.0, 70.0),), theta0=BAD_START_RAD),
            (),
            nominal=False,
        ),
        Case(
            SLOW_REVERSAL_BAD_START,
            bench_drive(0.5, slow, theta0=BAD_START_RAD),
            (0.05, z),
            nominal=False,
        ),
    ]


def glitch(i: np.ndarray, ts: float, seed: int = SEED) -> np.ndarray:
    """Spikes, bursts and dropouts (seeded) on a copy of the measured currents."""
    i = i.copy()
    rng = np.random.default_rng(seed)
    n = i.shape[0]
    every = round(SPIKE_EVERY_S / ts)
    for k in range(every // 2, n, every):
        i[k, rng.integers(2)] += SPIKE_A * rng.choice((-1.0, 1.0))
    every = round(BURST_EVERY_S / ts)
    for k in range(every // 3, n - BURST_LEN, every):
        c, s = rng.integers(2), rng.choice((-1.0, 1.0))
        i[k : k + BURST_LEN, c] += s * SPIKE_A * rng.uniform(0.5, 1.0, BURST_LEN)
    every = round(DROPOUT_EVERY_S / ts)
    for k in range(every // 4, n - DROPOUT_LEN, every):
        i[k : k + DROPOUT_LEN] = 0.0
    return i


def with_seed(case: Case, seed: int) -> Case:
    """The case with its drive's noise (and glitches) drawn from ``seed``."""
    return replace(case, config=replace(case.config, seed=int(seed)))


def make_log(case: Case) -> Log:
    """Run the drive closed on the true angle and record what a bench logger sees."""
    r = simulate_any_drive(case.config, {}, "true")  # a salient motor: its own drive
    if r.lost_control:
        raise RuntimeError(f"the sensored drive lost control in case {case.name!r}")
    i = r.i_meas
    if "sensor" in case.faults:
        i = i + np.asarray(SENSOR_OFFSET_A)
        i[:, 1] = SENSOR_GAIN_B * i[:, 1]
    if "glitches" in case.faults:
        i = glitch(i, case.config.ts, case.config.seed)
    return Log(
        i,
        r.u_ab,
        r.theta,
        r.omega,
        case.config.ts,
        case.config.motor.pole_pairs,
        np.asarray(r.i_ab, dtype=float),
        np.asarray(r.load, dtype=float),
        None if r.switching is None else r.switching.u_true,
    )


#: Suffix of an estimator's results on the switching inverter's exact voltage.
EXACT = ", exact voltage"


def with_inverter(case: Case, inverter: str) -> Case:
    """The case on the ``"average"`` inverter model (as made) or the ``"switching"`` one.

    The switching drive measures with its firmware's 12-bit phase ADC (the case's αβ
    ``adc_lsb`` is dropped) and leaves the dead time uncompensated unless the case sets one.
    """
    if inverter == "average":
        return case
    return replace(case, config=replace(case.config, inverter=inverter, adc_lsb=0.0))


#: Process noise of the bound's model per step, diag over [i_α, i_β, θ, ω, T_L]: the plant has
#: none; this only keeps the recursion regular (÷ 100 moves the battery's bounds by < 5 %).
BOUND_Q = (1e-12, 1e-12, 1e-16, 1e-10, 1e-12)


def theta_bound(case: Case, log: Log) -> dict | None:
    """The Cramér–Rao bound on θ along the log's true trajectory (None for a faulty log).

    The posterior Cramér–Rao bound of Tichavský, Muravchik & Nehorai (1998) for additive
    Gaussian noise, with the Jacobians taken along the logged (true) trajectory: the
    covariance recursion of an EKF that knows the exact plant — the true motor, the state
    [i_α, i_β, θ, ω, T_L] with the mechanical model and a constant unknown load, no process
    noise (:data:`BOUND_Q`), the true current noise (σ² + lsb²/12) — started from the default
    MHE's P₀. No estimator can expect a smaller θ error on this log: its mean-square error is
    at least the bound's variance. Only for logs whose plant and sensor are that model: not
    with dead time, sensor faults or glitches (the estimators' own motor model does not enter).

    Returns
    -------
    dict or None
        ``theta_rms`` (°, the root of the mean bound variance after :data:`CONVERGENCE_S`),
        ``events`` (the same over each event window, as :func:`metrics`) and
        ``event_theta_rms`` (the largest of those).
    """
    from mhe_qp.formulations.nonlinear import NonlinearModel

    cfg = case.config
    if case.faults or cfg.dead_time > 0.0 or log.i_true is None or log.t_load is None:
        return None
    if cfg.motor.salient:  # the bound's model is the surface machine
        return None
    if cfg.inverter != "average":  # the bound's plant applies the logged voltage exactly
        return None
    nl = EstimatorConfig().nonlinear
    p0 = np.array([*nl.p0_diag, nl.p0_load], dtype=float)
    r = cfg.noise_std**2 + cfg.adc_lsb**2 / 12.0
    model = NonlinearModel(1, cfg.motor, log.ts, "exact", False, BOUND_Q, r, p0, load_state=True)
    X = np.column_stack([log.i_true, log.theta_e, log.omega_e, log.t_load])
    _, A = model.step(X[:-1], log.u[:-1])  # x_k → x_{k+1} under u_k
    P, Q, R = np.diag(p0), np.diag(BOUND_Q), r * np.eye(2)
    var = np.empty(X.shape[0])
    for k in range(X.shape[0]):
        if k:
            P = A[k - 1] @ P @ A[k - 1].T + Q
        K = P[:, :2] @ np.linalg.inv(P[:2, :2] + R)
        P = P - K @ P[:2, :]
        P = 0.5 * (P + P.T)
        var[k] = P[2, 2]
    var = np.degrees(np.degrees(var))  # rad² → °²
    k0 = round(CONVERGENCE_S / log.ts)
    ev = []
    for t in case.events:
        s = slice(round(t / log.ts), round((t + EVENT_S) / log.ts))
        ev.append({"t": t, "theta_rms": float(np.sqrt(var[s].mean()))})
    return {
        "theta_rms": float(np.sqrt(var[k0:].mean())),
        "events": ev,
        "event_theta_rms": max((e["theta_rms"] for e in ev), default=math.nan),
    }


def run_estimator(est, log: Log) -> tuple[np.ndarray, np.ndarray, float]:
    """θ̂, ω̂ over the log from θ0 = 0, ω0 = 0, and the mean step time (µs, informative)."""
    est.reset(0.0, 0.0)
    n = log.i.shape[0]
    th, w = np.empty(n), np.empty(n)
    step, i, u = est.step, log.i.tolist(), log.u.tolist()
    t0 = time.perf_counter()
    for k in range(n):
        th[k], w[k], _ = step(i[k], u[k - 1] if k else u[0])
    return th, w, (time.perf_counter() - t0) / n * 1e6


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


def metrics(th: np.ndarray, w: np.ndarray, log: Log, events: Sequence[float]) -> dict:
    """The battery's metrics of one estimator on one log (see the module docstring)."""
    ts = log.ts
    k0 = round(CONVERGENCE_S / ts)
    e = np.degrees(wrap_angle_array(th - log.theta_e))
    e = np.where(np.isfinite(e), e, 180.0)
    ew = (w - log.omega_e) / log.pole_pairs * _RPM
    ew = np.where(np.isfinite(ew), ew, 1e6)
    ev = []
    for t in events:
        s = slice(round(t / ts), round((t + EVENT_S) / ts))
        ev.append(
            {
                "t": t,
                "theta_rms": _rms(e[s]),
                "theta_max": float(np.abs(e[s]).max()),
                "speed_rms": _rms(ew[s]),
            }
        )
    k_end = round(events[0] / ts) if events else e.size
    bad = np.flatnonzero(np.abs(e[:k_end]) >= CONVERGED_DEG)
    if bad.size == 0:
        conv = 0.0
    elif bad[-1] >= k_end - 1:
        conv = math.nan  # not converged before the first event
    else:
        conv = float((bad[-1] + 1) * ts)
    return {
        "theta_rms": _rms(e[k0:]),
        "theta_max": float(np.abs(e[k0:]).max()),
        "speed_rms": _rms(ew[k0:]),
        "event_theta_rms": max((x["theta_rms"] for x in ev), default=math.nan),
        "event_theta_max": max((x["theta_max"] for x in ev), default=math.nan),
        "event_speed_rms": max((x["speed_rms"] for x in ev), default=math.nan),
        "events": ev,
        "convergence_s": conv,
    }
