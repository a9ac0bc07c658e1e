"""Drive logs with truth, made the way an inverter's data logger would record them.

An independent, deliberately small closed-loop simulation (sensored: the controllers use
the true angle) whose only purpose is to produce realistic test logs for
``mhe-qp estimate``; the study's sensorless drive lives in ``mhe_qp.drive``. What makes the
logs realistic:

- the paper's motor with rotor mechanics (J, viscous friction, a load torque) and a speed
  PI that holds the speed reference (mechanical rad/s in, i_q reference out);
- a dq current PI with decoupling at the true angle, **one-sample computational delay**:
  the voltage computed from i_k is applied over [t_{k+1}, t_{k+2}), rotated to the middle
  of that interval;
- a **switching** two-level inverter: centre-aligned SVPWM (min-max injection), switching
  frequency = sampling frequency, the currents sampled at the carrier valley (middle of
  the zero vector, the usual synchronous sampling). The phase currents carry the full
  switching ripple between samples; the electrical equations are integrated in closed
  form over each of the up to seven constant-voltage segments of a period (the speed is
  held at its mid-period value over the period);
- Gaussian current-sensor noise (seeded).

Frames and signs (DESIGN §2, §5): αβ with α on phase a, amplitude-invariant Clarke
transform, d axis on the PM flux, θ and ω electrical, rpm mechanical. The log row k holds
t_k, the currents sampled at t_k (with noise) and u_k, the average voltage the inverter
applied over [t_k, t_k + T_s) (the reference it realised; there is no dead time), so an
estimator called at t_k gets i_k and u_{k−1}.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.formulation import check_positive
from mhe_qp.model.angles import wrap_angle, wrap_angle_array
from mhe_qp.model.discrete import check_ts
from mhe_qp.model.motor import MotorParams

__all__ = ["DriveLog", "simulate_drive_log", "write_log_csv"]

_SQRT3 = math.sqrt(3.0)
_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class DriveLog:
    """A simulated drive log of n samples.

    Attributes
    ----------
    t : ndarray (n,)
        Sample times t_k (s).
    u : ndarray (n, 2)
        Average voltage u_α, u_β applied over [t_k, t_k + T_s) (V).
    i : ndarray (n, 2)
        Currents i_α, i_β sampled at t_k, with sensor noise (A).
    theta_e : ndarray (n,)
        True electrical angle at t_k, wrapped to (−π, π] (rad).
    omega_e : ndarray (n,)
        True electrical speed at t_k (rad/s).
    ts : float
        Sample time (s).
    """

    t: np.ndarray
    u: np.ndarray
    i: np.ndarray
    theta_e: np.ndarray
    omega_e: np.ndarray
    ts: float


def _profile(speed_rpm: float | Sequence[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(speed_rpm, (int, float)):
        return np.array([0.0]), np.array([float(speed_rpm)])
    pts = np.asarray(speed_rpm, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 1 or np.any(np.diff(pts[:, 0]) < 0):
        raise InvalidParameterError(
            "speed profile must be a number (rpm) or (time s, rpm) points in time order"
        )
    return pts[:, 0], pts[:, 1]


def _svpwm_segments(u_a: float, u_b: float, vdc: float, ts: float) -> list[tuple[float, complex]]:
    """Constant αβ voltages of one centre-aligned SVPWM period: [(duration s, u_αβ V)]."""
    va = u_a
    vb = -0.5 * u_a + 0.5 * _SQRT3 * u_b
    vc = -0.5 * u_a - 0.5 * _SQRT3 * u_b
    v0 = -0.5 * (max(va, vb, vc) + min(va, vb, vc))
    duty = [min(1.0, max(0.0, 0.5 + (v + v0) / vdc)) for v in (va, vb, vc)]
    # leg x is high over [(1 − d_x) T_s/2, (1 + d_x) T_s/2]
    events = sorted(
        [((1.0 - d) * 0.5 * ts, x, 1) for x, d in enumerate(duty)]
        + [((1.0 + d) * 0.5 * ts, x, 0) for x, d in enumerate(duty)]
    )
    state = [0, 0, 0]
    segs: list[tuple[float, complex]] = []
    t_prev = 0.0
    for t_ev, leg, s in [*events, (ts, -1, 0)]:
        h = t_ev - t_prev
        if h > 0.0:
            sa, sb, sc = state
            # αβ of the pole voltages (the common mode drops out of the Clarke transform)
            ua = vdc * (2.0 * sa - sb - sc) / 3.0
            ub = vdc * (sb - sc) / _SQRT3
            segs.append((h, complex(ua, ub)))
            t_prev = t_ev
        if leg >= 0:
            state[leg] = s
    return segs


def _steady_start(
    motor: MotorParams, w_m: float, torque: float, th: float, u_lim: float, ts: float
) -> tuple[complex, float, float, float, complex]:
    """The drive's steady state at mechanical speed ``w_m`` (rad/s) against ``torque`` (N·m).

    Returns the αβ current (A, complex), the speed and the d, q current integrators, and the
    αβ voltage applied over the first period (V, complex, within ``u_lim``).
    """
    R, L, psi, p = motor.R, motor.L, motor.psi_f, motor.pole_pairs
    kt = 1.5 * p * psi  # N·m/A
    w = p * w_m
    iq0 = torque / kt
    i_s = complex(0.0, iq0) * cmath.exp(1j * th)  # αβ current (complex)
    u_dq0 = complex(R * 0.0 - w * L * iq0, R * iq0 + w * psi)
    if abs(u_dq0) > u_lim:  # a speed the DC link cannot hold: the first rows at the limit too
        u_dq0 *= u_lim / abs(u_dq0)
    return i_s, iq0, 0.0, R * iq0, u_dq0 * cmath.exp(1j * (th + 0.5 * w * ts))


def _speed_pi(
    e_w: float, int_w: float, kp_w: float, ki_ts: float, i_max: float
) -> tuple[float, float]:
    """The speed PI's i_q reference (A) and its integrator, which stops at the i_q limit."""
    iq_ref = kp_w * e_w + int_w
    if abs(iq_ref) > i_max:
        return math.copysign(i_max, iq_ref), int_w
    return iq_ref, int_w + ki_ts * e_w


def _current_pi(
    y: complex,
    iq_ref: float,
    ints: tuple,
    th: float,
    w: float,
    lead: float,
    gains: tuple,
    motor: MotorParams,
    ts: float,
) -> tuple[complex, float, float]:
    """The dq current PI at the angle ``th``: the αβ voltage (V, complex) and the integrators.

    ``gains`` is (k_p, k_i, |u| limit); the voltage turns ``lead`` periods ahead and stops the
    integrators at the limit.
    """
    kp_i, ki_i, u_lim = gains
    int_d, int_q = ints
    L, psi = motor.L, motor.psi_f
    i_dq = y * cmath.exp(-1j * th)
    e_d, e_q = -i_dq.real, iq_ref - i_dq.imag
    v_d = kp_i * e_d + int_d - w * L * i_dq.imag
    v_q = kp_i * e_q + int_q + w * (L * i_dq.real + psi)
    v = complex(v_d, v_q) * cmath.exp(1j * (th + lead * w * ts))
    if abs(v) > u_lim:
        v *= u_lim / abs(v)
    else:
        int_d += ki_i * ts * e_d
        int_q += ki_i * ts * e_q
    return v, int_d, int_q


def _current_over_period(
    i_s: complex, segs, th: float, w_mid: float, a: float, R: float, L: float, psi: float
) -> complex:
    """The αβ current (A) after the voltage segments ``segs`` ((duration s, V), exact per segment).

    The back-EMF turns at ``w_mid`` (electrical rad/s) from the angle ``th`` (rad).
    """
    th_seg = th
    for h, v_seg in segs:
        e_ah = math.exp(-a * h)
        i_s = (
            e_ah * i_s
            + v_seg * (1.0 - e_ah) / R
            - 1j
            * psi
            * w_mid
            / L
            * cmath.exp(1j * th_seg)
            * (cmath.exp(1j * w_mid * h) - e_ah)
            / complex(a, w_mid)
        )
        th_seg += w_mid * h
    return i_s


def simulate_drive_log(
    motor: MotorParams,
    speed_rpm: float | Sequence[tuple[float, float]],
    duration: float,
    *,
    ts: float = 1e-4,
    load_nm: float = 1.0,
    friction: float = 1e-4,
    vdc: float = 311.0,
    pwm: bool = True,
    delay: bool = True,
    noise_std: float = 0.01,
    current_bandwidth_hz: float = 500.0,
    speed_bandwidth_hz: float = 20.0,
    i_max: float = 10.0,
    theta0: float = 0.0,
    seed: int = 0,
) -> DriveLog:
    """Simulate a speed-controlled drive and record its log.

    The run starts in the steady state of the initial reference (speed, load current,
    controller integrators preset), so the log has no start-up transient of its own.

    Parameters
    ----------
    motor : MotorParams
        The simulated (true) motor.
    speed_rpm : float or sequence of (t, rpm)
        Constant mechanical speed reference (rpm), or points (s, rpm) interpolated
        linearly (held after the last point).
    duration : float
        Length of the log (s).
    ts : float
        Sampling and switching period (s).
    load_nm : float
        Constant (active) load torque (N·m), opposing positive speed whatever the
        direction, so a reversal passes through zero speed without sticking.
    friction : float
        Viscous friction (N·m·s/rad, on the mechanical speed).
    vdc : float
        DC-link voltage (V).
    pwm : bool
        Simulate the switching (True) or apply the average voltage (False).
    delay : bool
        One-sample computational delay of the current controller.
    noise_std : float
        Standard deviation of the current-sensor noise (A).
    current_bandwidth_hz, speed_bandwidth_hz : float
        Bandwidths the current and speed PI are tuned for (Hz).
    i_max : float
        Limit of the i_q reference (A).
    theta0 : float
        Electrical angle at t = 0 (rad).
    seed : int
        Seed of the sensor noise.

    Returns
    -------
    DriveLog
        Every row's voltage within the linear range of SVPWM, |u| ≤ ``vdc``/√3 (V), also
        at a speed the DC link cannot hold (the speed then falls short of the reference).

    Raises
    ------
    InvalidParameterError
        On a non-positive duration, period, voltage or bandwidth, or a bad profile.
    """
    ts = check_ts(ts)
    check_positive("duration", duration)
    check_positive("vdc", vdc)
    wc = _TWO_PI * check_positive("current_bandwidth_hz", current_bandwidth_hz)
    ws = _TWO_PI * check_positive("speed_bandwidth_hz", speed_bandwidth_hz)
    tp, rp = _profile(speed_rpm)
    n = round(duration / ts)
    t = np.arange(n) * ts
    w_ref_m = np.interp(t, tp, rp) * _TWO_PI / 60.0  # mechanical rad/s
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, noise_std, size=(n, 2))

    R, L, psi, p, J = motor.R, motor.L, motor.psi_f, motor.pole_pairs, motor.J
    kt = 1.5 * p * psi  # N·m/A
    a = R / L
    gains = (L * wc, R * wc, vdc / _SQRT3)  # PI zero cancels the electrical pole; |u| limit
    kp_w = J * ws / kt
    ki_w = kp_w * ws / 4.0
    u_lim = vdc / _SQRT3  # linear range of SVPWM

    # steady state of the initial reference
    w_m = float(w_ref_m[0])
    w = p * w_m
    th = float(theta0)
    i_s, int_w, int_d, int_q, u_now = _steady_start(
        motor, w_m, load_nm + friction * w_m, th, u_lim, ts
    )
    u_next = u_now

    out_u = np.empty((n, 2))
    out_i = np.empty((n, 2))
    out_th = np.empty(n)
    out_w = np.empty(n)
    for k in range(n):
        out_th[k], out_w[k] = th, w
        y = i_s + complex(noise[k, 0], noise[k, 1])
        out_i[k] = y.real, y.imag
        # --- control at t_k with the sampled current and the true angle
        e_w = w_ref_m[k] - w_m
        iq_ref, int_w = _speed_pi(e_w, int_w, kp_w, ki_w * ts, i_max)
        lead = 1.5 if delay else 0.5
        v, int_d, int_q = _current_pi(y, iq_ref, (int_d, int_q), th, w, lead, gains, motor, ts)
        if delay:
            u_apply, u_next = u_next, v
        else:
            u_apply = v
        u_now = u_apply
        out_u[k] = u_now.real, u_now.imag
        # --- plant over [t_k, t_k + T_s)
        te = kt * (i_s * cmath.exp(-1j * th)).imag
        tl = load_nm + friction * w_m
        w_m_next = w_m + ts * (te - tl) / J
        w_mid = 0.5 * p * (w_m + w_m_next)
        segs = _svpwm_segments(u_now.real, u_now.imag, vdc, ts) if pwm else [(ts, u_now)]
        i_s = _current_over_period(i_s, segs, th, w_mid, a, R, L, psi)
        th = wrap_angle(th + w_mid * ts)
        w_m = w_m_next
        w = p * w_m
    wrapped = wrap_angle_array(out_th)
    return DriveLog(t, out_u, out_i, wrapped, out_w, ts)


def write_log_csv(path: str | Path, log: DriveLog, *, truth: bool = True) -> Path:
    """Write a log as CSV with the columns ``mhe-qp estimate`` reads.

    Parameters
    ----------
    path : str or Path
        Destination file.
    log : DriveLog
        The log.
    truth : bool
        Also write the true ``theta_e`` (rad) and ``omega_e`` (rad/s) columns.

    Returns
    -------
    Path
        The path written.
    """
    cols = [log.t, log.u[:, 0], log.u[:, 1], log.i[:, 0], log.i[:, 1]]
    names = ["t", "u_alpha", "u_beta", "i_alpha", "i_beta"]
    if truth:
        cols += [log.theta_e, log.omega_e]
        names += ["theta_e", "omega_e"]
    p = Path(path)
    np.savetxt(
        p, np.column_stack(cols), fmt="%.10g", delimiter=",", header=",".join(names), comments=""
    )
    return p
