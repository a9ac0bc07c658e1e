"""The voltage a two-level inverter applied over each PWM period, from its duties.

A drive's duty log says what the timer was loaded with; the motor received that minus the
dead time's and the devices' share, both of which depend on the phase current *at each
switching edge* (DESIGN §8). :func:`applied_voltage` predicts those edge currents from the
sampled currents and the PWM ripple — the ripple follows from the duties, V_dc and the
inductance alone, so no angle is needed — and returns the period's mean αβ voltage. It is the
estimator's counterpart of the switching-level simulator (:mod:`mhe_qp.drive.switching`),
with its floating-node details left out:

- centre-aligned PWM, the carrier at its peak at t_k (the sampling instant, in the middle of
  the zero vector 000), leg x commanded high over [(1 − d_x) T/2, (1 + d_x) T/2);
- the phase current over the period: i_x(t) = i_x,k + (i_x,k+1 − i_x,k) t / T + r_x(t), the
  ripple r_x(t) = (V_dc / L) [g_x(t) − ḡ(t) − (d_x − d̄) t] with g_y(t) the time leg y has
  been high since t_k and ḡ, d̄ the means over the legs (the pole voltage's deviation from
  its period mean, integrated; zero at both ends);
- at each edge the node moves when the switch turns on t_d later, unless the current drives
  it toward the new rail first: it then swings at |i| / C_node, a step at the instant with
  the same volt-seconds (:func:`edge_delay`, the simulator's
  :func:`~mhe_qp.drive.switching.dead_time_delay`); the period loses V_dc (δ_rise − δ_fall)
  / T;
- conduction drops v = rail − V_0 sgn i − r i through the switch that is on (forward) or its
  diode / the channel in reverse, weighted by the time each leg is high and by the share of
  the period its current is positive (the ripple's triangle around the mean current);
- a pulse shorter than the minimum pulse vanishes (the duty becomes 0 or 1).

Everything is vectorised over the periods (NumPy): a 1 M-row log takes about a second.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "PeriodInverter",
    "applied_voltage",
    "duties_from_commanded",
    "edge_currents",
    "edge_delay",
]

_SQRT3 = math.sqrt(3.0)


@dataclass(frozen=True)
class PeriodInverter:
    """What the per-period model knows of an inverter (SI units).

    Attributes
    ----------
    dead_time : float
        True (effective) dead time t_d (s).
    c_node : float
        Phase node capacitance (F); 0 makes every swing instantaneous.
    v0_fwd, r_fwd : float
        A conducting switch's drop for forward current: V_0 (V) and r (Ω) (MOSFET: 0, R_on;
        IGBT: V_ce0, r_ce).
    v0_rev, r_rev : float
        The drop for reverse current while the switch is on (MOSFET: 0, R_on; IGBT: its
        diode's V_F, r_F).
    t_min : float
        Minimum pulse (s): a shorter high or low time vanishes.
    """

    dead_time: float = 0.0
    c_node: float = 0.0
    v0_fwd: float = 0.0
    r_fwd: float = 0.0
    v0_rev: float = 0.0
    r_rev: float = 0.0
    t_min: float = 0.0


def edge_delay(j: np.ndarray, dead_time: float, c_node: float, v_dc: float) -> np.ndarray:
    """Delay (s) after a command edge of the node's volt-second-equivalent step.

    Parameters
    ----------
    j : ndarray
        Current driving the node toward its new rail (A): −i_x at a rising edge, +i_x at a
        falling one.
    dead_time, c_node, v_dc : float
        t_d (s), C_node (F), V_dc (V).

    Returns
    -------
    ndarray
        t_d where the current holds the node (j ≤ 0); τ/2 with τ = C_node V_dc / j where the
        swing ends within t_d; t_d − j t_d² / (2 C_node V_dc) where the switch ends it.
    """
    j = np.asarray(j, dtype=float)
    q = np.broadcast_to(c_node * np.asarray(v_dc, dtype=float), j.shape)
    td = dead_time
    out = np.full(j.shape, td)
    pos = j > 0.0
    jp = np.where(pos, j, 1.0)
    qs = np.where(q > 0.0, q, 1.0)
    fast = pos & (q <= jp * td)
    slow = pos & ~fast
    out[fast] = 0.5 * q[fast] / jp[fast]
    out[slow] = td - 0.5 * jp[slow] * td * td / qs[slow]
    return out


def _high_time(t: np.ndarray, d: np.ndarray, ts: float) -> np.ndarray:
    """Time (s) leg(s) with duty d have been commanded high over [0, t) of the period."""
    return np.clip(t - 0.5 * (1.0 - d) * ts, 0.0, d * ts)


def edge_currents(
    d_abc: np.ndarray,
    i_abc: np.ndarray,
    i_next: np.ndarray,
    v_dc: np.ndarray | float,
    ts: float,
    inductance: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Phase currents at each leg's rising and falling command edge (A).

    Parameters
    ----------
    d_abc : ndarray (n, 3)
        Duties applied over [t_k, t_{k+1}) (after the minimum pulse).
    i_abc, i_next : ndarray (n, 3)
        Phase currents sampled at t_k and at t_{k+1} (A).
    v_dc : float or ndarray (n,)
        DC-link voltage (V).
    ts : float
        PWM period T (s).
    inductance : float
        Phase inductance L (H).

    Returns
    -------
    (ndarray (n, 3), ndarray (n, 3))
        The current at the rising edge (1 − d) T/2 and at the falling edge (1 + d) T/2.
    """
    vdc = np.broadcast_to(np.asarray(v_dc, dtype=float), (d_abc.shape[0],))[:, None]
    slope = (i_next - i_abc) / ts
    # explicit sums, not reductions: the result of a row must not depend on the block it is in
    d_mean = ((d_abc[:, 0] + d_abc[:, 1] + d_abc[:, 2]) / 3.0)[:, None]
    out = []
    for sign in (-1.0, 1.0):
        t_e = 0.5 * (1.0 + sign * d_abc) * ts  # (n, 3): each leg's edge time
        cols = []
        for x in range(3):
            g = [_high_time(t_e[:, x], d_abc[:, y], ts) for y in range(3)]
            g_mean = (g[0] + g[1] + g[2]) / 3.0
            cols.append(g[x] - g_mean - (d_abc[:, x] - d_mean[:, 0]) * t_e[:, x])
        ripple = vdc / inductance * np.column_stack(cols)
        out.append(i_abc + slope * t_e + ripple)
    return out[0], out[1]


def applied_voltage(
    d_abc: np.ndarray,
    i_abc: np.ndarray,
    v_dc: np.ndarray | float,
    ts: float,
    inductance: float,
    inv: PeriodInverter,
    i_next: np.ndarray | None = None,
    i_prev: np.ndarray | None = None,
) -> np.ndarray:
    """Mean αβ voltage (V) the inverter applied over each period, from its duties.

    Parameters
    ----------
    d_abc : ndarray (n, 3)
        Duties as loaded into the timer, applied over [t_k, t_{k+1}).
    i_abc : ndarray (n, 3)
        Phase currents sampled at t_k (A).
    v_dc : float or ndarray (n,)
        DC-link voltage (V).
    ts : float
        PWM period T (s), the sample time.
    inductance : float
        Phase inductance L (H).
    inv : PeriodInverter
        Dead time, node capacitance, drops, minimum pulse.
    i_next : ndarray (n, 3), optional
        Phase currents at t_{k+1} (A), for the current's mean slope over the period.
        Default: extrapolated from the period before, 2 i_k − i_{k−1} (causal: the voltage
        of period k needs nothing sampled after t_k), with ``i_prev`` as i_{−1}.
    i_prev : ndarray (3,), optional
        The phase currents of the row before the first (A), for a log read in blocks;
        default the first row's (no slope in the first period).

    Returns
    -------
    ndarray (n, 2)
        u_α, u_β (V): the amplitude-invariant Clarke transform of the mean pole voltages.
    """
    d = np.array(d_abc, dtype=float)
    i0 = np.asarray(i_abc, dtype=float)
    if i_next is None:
        first = i0[:1] if i_prev is None else np.asarray(i_prev, dtype=float).reshape(1, 3)
        i_next = 2.0 * i0 - np.vstack([first, i0[:-1]])
    i_next = np.where(np.isfinite(i_next), i_next, i0)  # a bad row: no slope next to it
    n = d.shape[0]
    vdc = np.broadcast_to(np.asarray(v_dc, dtype=float), (n,))[:, None]
    if inv.t_min > 0.0:
        d_min = inv.t_min / ts
        d = np.where(d < d_min, 0.0, np.where(d > 1.0 - d_min, 1.0, d))
    i_rise, i_fall = edge_currents(d, i0, i_next, vdc[:, 0], ts, inductance)
    switching = (d > 0.0) & (d < 1.0)
    pole = vdc * d
    if inv.dead_time > 0.0:
        lost = np.zeros_like(d)
        for x in range(3):
            dr = edge_delay(-i_rise[:, x], inv.dead_time, inv.c_node, vdc[:, 0])
            df = edge_delay(i_fall[:, x], inv.dead_time, inv.c_node, vdc[:, 0])
            lost[:, x] = dr - df
        pole = pole - np.where(switching, vdc * lost / ts, 0.0)
    pole = pole - _drops(d, i0, i_next, i_rise, inv)
    va, vb, vc = pole[:, 0], pole[:, 1], pole[:, 2]
    return np.column_stack([(2.0 * va - vb - vc) / 3.0, (vb - vc) / _SQRT3])


def _drops(
    d: np.ndarray, i0: np.ndarray, i1: np.ndarray, i_rise: np.ndarray, inv: PeriodInverter
) -> np.ndarray:
    """Mean conduction drop (V) of each leg over the period, signed like the current."""
    i_m = 0.5 * (i0 + i1)
    # the ripple's half amplitude about the mean, from the rising edge's deviation
    amp = np.abs(i_rise - i0 - 0.5 * (i1 - i0) * (1.0 - d)) + 1e-12
    pos = np.clip(0.5 * (1.0 + i_m / amp), 0.0, 1.0)  # share of the period with i > 0
    drop_pos = d * (inv.v0_fwd + inv.r_fwd * i_m) + (1.0 - d) * (inv.v0_rev + inv.r_rev * i_m)
    drop_neg = d * (-inv.v0_rev + inv.r_rev * i_m) + (1.0 - d) * (-inv.v0_fwd + inv.r_fwd * i_m)
    return pos * drop_pos + (1.0 - pos) * drop_neg


def duties_from_commanded(
    u_ab: np.ndarray,
    i_abc: np.ndarray,
    v_dc: np.ndarray | float,
    ts: float,
    *,
    dead_time_nominal: float,
    threshold: float = 0.0,
    lag: int = 1,
    i_before: np.ndarray | None = None,
) -> np.ndarray:
    """The duties a compensating firmware loaded, from the voltage it logged as commanded.

    The firmware (DESIGN §8) turns its αβ command into duties by min-max zero-sequence
    injection, d_x = ½ + (v_x + v_0) / V_dc + c_x, adds the compensation
    c_x = sgn_th(i_x) t_d,nom / T_s of the phase current it sampled ``lag`` rows earlier
    (sgn_th(i) = clamp(i / threshold, −1, 1), the plain sign for threshold 0), and logs
    Clarke(V_dc (d_x − c_x)). This inverts that: exact up to the timer's rounding and the
    clamp at 0 and 1.

    Parameters
    ----------
    u_ab : ndarray (n, 2)
        The logged commanded αβ voltage (V).
    i_abc : ndarray (n, 3)
        Phase currents as sampled (A), row k at t_k.
    v_dc : float or ndarray (n,)
        DC-link voltage (V).
    ts : float
        PWM period (s).
    dead_time_nominal : float
        The firmware's compensated dead time t_d,nom (s); 0: no compensation.
    threshold : float
        The compensation's sign threshold (A).
    lag : int
        Rows between the current the compensation took and the duty's row (1 with the
        one-period computational delay).
    i_before : ndarray (lag, 3), optional
        The ``lag`` rows before the first, for a log read in blocks (default zero current).

    Returns
    -------
    ndarray (n, 3)
        Duties d_a, d_b, d_c in [0, 1].
    """
    u = np.asarray(u_ab, dtype=float)
    a, b = u[:, 0], u[:, 1]
    half = 0.5 * _SQRT3
    v = np.column_stack([a, -0.5 * a + half * b, -0.5 * a - half * b])
    v0 = -0.5 * (v.max(axis=1) + v.min(axis=1))
    n = u.shape[0]
    vdc = np.broadcast_to(np.asarray(v_dc, dtype=float), (n,))[:, None]
    d = 0.5 + (v + v0[:, None]) / vdc
    if dead_time_nominal > 0.0:
        i = np.asarray(i_abc, dtype=float)
        if lag:
            head = np.zeros((lag, 3)) if i_before is None else np.asarray(i_before, dtype=float)
            i = np.vstack([head, i])[:n]
        s = np.clip(i / threshold, -1.0, 1.0) if threshold > 0.0 else np.sign(i)
        d = d + dead_time_nominal / ts * s
    return np.clip(d, 0.0, 1.0)
