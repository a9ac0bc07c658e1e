"""A two-level inverter at switching level, and the plant integrated between its edges.

Frames and signs (DESIGN §2, §5, §8): phase currents i_x (x = a, b, c) positive out of the
inverter into the motor; pole voltages v_x referred to the negative rail; the motor sees
the Clarke transform of (v_a, v_b, v_c) with the mean removed (amplitude-invariant, α on
phase a).

One PWM period [t_k, t_k + T_s) (T_pwm = T_s), for each leg with duty d (after the minimum
pulse):

- centre-aligned: the carrier is at its peak at t_k (where the currents are sampled, in the
  middle of the zero vector) and the upper switch is *commanded* on while the carrier is
  below the compare value, over [(1 − d) T_s/2, (1 + d) T_s/2); d = 0 or 1 has no edge;
- at a command edge the conducting switch turns off at once and the other turns on t_d
  later (the dead time). In between no switch conducts: the current decides the node. A
  current that drives the node toward its new rail (i < 0 at a rising edge, i > 0 at a
  falling one) swings it at |i| / C_node until the diode of that rail clamps it; a current
  of the other sign holds the node on its rail (diode) until the switch turns on;
- a fast swing (τ = C_node V_dc / |i| ≤ t_d / 8) enters as a step at τ/2 after the edge,
  the instant with the same volt-seconds; a holding current waits for the switch at t_d;
- near zero current (a slower swing, or a holding current that reverses within t_d) the node
  floats (:func:`edge_events`): the LC swing of the phase inductance against C_node between
  the two diode clamps, from the edge's current and slope, kept as levels (segments of their
  own, so the volt-seconds keep their timing); where the current's slope changes sign
  between the rails the node holds the level that keeps the phase current at zero (the
  zero-current clamp) until the switch turns on;
- conduction drops, v = rail − (V_0 sgn i + r i): a MOSFET's channel (0, R_on) while its gate
  is on, either current sign; an IGBT (V_ce0, r_ce) for forward current only; a diode
  (V_F, r_F) for the IGBT's reverse current and for every device in the dead time. The
  legs' mean r acts as stator resistance inside the closed form; the thresholds and the
  legs' differences from the mean r are taken at each segment's first current;
- a command pulse shorter than its own dead-time delay vanishes (the node never leaves
  its rail); a node transition that falls after the end of the period is carried into
  the next one.

The plant. Between consecutive events (command edges, node steps, gates turning on) the
three pole voltages are constant, so the αβ current has the closed form of the exact
zero-order-hold discretisation (DESIGN §2; :meth:`mhe_qp.drive.plant.Pmsm._step_exact`)
over each segment of length h, at the speed frozen at ω = ω_k + ½ T_s dω/dt(t_k)::

    i(t + h) = e^{−ah} i(t) + (1 − e^{−ah}) u / R' − j b ω e^{jθ(t)} (e^{jωh} − e^{−ah}) / (a + jω)

with R' = R + the legs' mean r, a = R'/L, b = ψ_f/L, θ advancing by ω h. The mechanics take
one step over the period on the mean torque, its ripple integrated segment by segment
(trapezoidal within each), the friction by the trapezoidal rule. The method's errors (the
frozen speed, the ramps as steps, the zero-current clamp from the edge's current and slope)
are measured against a fine RK4 integration of the same switching by
:func:`mhe_qp.drive.switching_check.rk4_reference_error`.
Everything is plain Python floats: :meth:`SwitchingInverter.period` runs once per sample.
"""

from __future__ import annotations

import cmath
import heapq
import math

from mhe_qp.drive.inverter_params import SwitchingParams
from mhe_qp.drive.plant import Pmsm
from mhe_qp.model.angles import wrap_angle

__all__ = ["SwitchingInverter", "dead_time_delay", "edge_events"]

_SQRT3 = math.sqrt(3.0)
_HALF_SQRT3 = 0.5 * _SQRT3
# event kinds, in the order they are taken at one instant
_NODE, _GATE, _CMD = 0, 1, 2


def dead_time_delay(j: float, dead_time: float, c_node: float, v_dc: float) -> float:
    """Delay (s) after a command edge of the node's volt-second-equivalent step.

    Parameters
    ----------
    j : float
        Current driving the node toward its new rail (A): −i_x at a rising edge, +i_x at a
        falling one.
    dead_time : float
        Dead time t_d (s).
    c_node : float
        Node capacitance (F).
    v_dc : float
        DC-link voltage (V).

    Returns
    -------
    float
        t_d when the current holds the node (j ≤ 0); τ/2 with τ = C_node V_dc / j when the
        swing ends within t_d; t_d − j t_d² / (2 C_node V_dc) when the switch ends it.
    """
    if j <= 0.0:
        return dead_time
    q = c_node * v_dc
    if q <= j * dead_time:  # the swing is over before the switch turns on
        return 0.5 * q / j
    return dead_time - 0.5 * j * dead_time * dead_time / q


def edge_events(
    j0: float, slope: float, dead_time: float, c_node: float, v_dc: float, inductance: float
) -> list[tuple[float, float]]:
    """The node's levels after a command edge, with the current's slope over the dead time.

    The current toward the new rail is j(s) = j0 + slope·s (slope taken with the node on its
    old rail). A holding current (j0 ≤ 0) that reaches zero at s0 < t_d lets the node swing
    from s0 on; a swing ends at the new rail, where the current may fall to zero again. Where
    the current is zero and its slope changes sign between the rails, the node settles at the
    share x* = slope / (slope − slope_new) of the swing that keeps the phase current at zero
    (the zero-current clamp), slope_new = slope − 2 V_dc / (3 L) being the slope with the node
    on the new rail; the switch ends it at t_d. A ramp (the swing at j / C_node) enters as a
    step at the instant with its volt-seconds; a level held between two instants stays a
    level, so that the volt-seconds also keep their timing.

    Parameters
    ----------
    j0 : float
        Current toward the new rail at the edge (A).
    slope : float
        dj/dt at the edge with the node on its old rail (A/s).
    dead_time, c_node, v_dc : float
        t_d (s), C_node (F), V_dc (V).
    inductance : float
        Phase inductance L (H).

    Returns
    -------
    list of (float, float)
        (delay after the edge (s), share of the swing toward the new rail from then on),
        in time order; the last share is 1.
    """
    td = dead_time
    slope_new = slope - 2.0 * v_dc / (3.0 * inductance)
    x_star = 0.0 if slope <= 0.0 else (1.0 if slope_new >= 0.0 else slope / (slope - slope_new))
    q = c_node * v_dc
    if j0 <= 0.0 and (slope <= 0.0 or -j0 >= slope * td):
        return [(td, 1.0)]  # held on the old rail for the whole dead time
    if q > 0.0 and (j0 <= 0.0 or q > _FAST_SWING * j0 * td):
        return _floating_node(j0, slope, slope - slope_new, q, td)
    if j0 <= 0.0:  # no capacitance: the node swings when the current reverses
        s0 = -j0 / slope
        return [(s0, x_star), (td, 1.0)] if x_star < 1.0 else [(s0, 1.0)]
    s_end = q / j0  # a fast swing's end (0 without capacitance)
    events = [(0.5 * s_end, 1.0)]
    if slope_new < 0.0:
        s1 = s_end + j0 / -slope_new  # the current reaches zero on the new rail
        if s1 < td and x_star < 1.0:
            events += [(s1, x_star), (td, 1.0)]
    return events


#: Shortest piece (share of T_s) a segment is cut into at a phase current's zero crossing.
_MIN_SPLIT = 1e-6


def inverse_clarke_floats(x_a: float, x_b: float) -> tuple[float, float, float]:
    """Phase quantities (a, b, c) of an αβ vector (no zero sequence)."""
    return x_a, -0.5 * x_a + _HALF_SQRT3 * x_b, -0.5 * x_a - _HALF_SQRT3 * x_b


#: A swing faster than this share of t_d is a step at its half time.
_FAST_SWING = 0.125
#: Steps of the floating node's integration over t_d, and the levels it is averaged into.
_NODE_STEPS, _NODE_LEVELS = 32, 8


def _floating_node(
    j0: float, slope: float, k: float, q: float, td: float
) -> list[tuple[float, float]]:
    """Levels of a floating node over the dead time: the LC swing between two diode clamps.

    x is the node's share of the swing toward the new rail, j the current toward it:
    q dx/ds = j and dj/ds = slope − k x while 0 < x < 1 (the phase inductance against the
    node capacitance), the diodes clamping x at 0 and 1 while the current pushes into them.
    Integrated in :data:`_NODE_STEPS` symplectic steps, averaged into :data:`_NODE_LEVELS`
    equal parts of t_d (each level keeps its part's volt-seconds), then the switch at t_d.
    """
    h = td / _NODE_STEPS
    per = _NODE_STEPS // _NODE_LEVELS
    x, j, total, prev = 0.0, j0, 0.0, 0.0
    events = []
    for n in range(_NODE_STEPS):
        x_old = x
        if x >= 1.0 and j >= 0.0:  # clamped on the new rail
            j += (slope - k) * h
        elif x <= 0.0 and j <= 0.0:  # held on the old rail
            j += slope * h
        else:
            j += (slope - k * x) * h
            x = min(1.0, max(0.0, x + j * h / q))
        total += 0.5 * (x_old + x)  # the step's mean level (trapezoidal)
        if (n + 1) % per == 0:
            level = total / per
            if level != prev:
                events.append(((n + 1 - per) * h, level))
                prev = level
            total = 0.0
    events.append((td, 1.0))
    return events


class SwitchingInverter:
    """Two-level, three-leg inverter that advances a :class:`Pmsm` over one PWM period.

    Parameters
    ----------
    plant : Pmsm
        The motor it drives (its state is advanced by :meth:`period`).
    params : SwitchingParams
        Devices, node capacitance, minimum pulse.
    v_dc : float
        DC-link voltage (V).
    ts : float
        PWM period = sample time T_s (s).
    dead_time : float
        True dead time t_d (s).
    """

    def __init__(
        self, plant: Pmsm, params: SwitchingParams, v_dc: float, ts: float, dead_time: float
    ) -> None:
        self.plant = plant
        self.v_dc, self.ts, self.td = float(v_dc), float(ts), float(dead_time)
        self.c_node = params.c_node
        self.d_min = params.t_min / self.ts
        self.mosfet = params.device == "mosfet"
        # (V_0, r) of: a conducting switch for forward current, for reverse current, a diode
        diode = (params.v_f, params.r_f)
        if self.mosfet:
            self.fwd = self.rev = (0.0, params.r_on)
        else:
            self.fwd, self.rev = (params.v_ce0, params.r_ce), diode
        self.diode = diode
        self.thresholds = any(v > 0.0 for v in (*self.fwd[:1], *self.rev[:1], diode[0]))
        self.reset()

    def reset(self) -> None:
        """All legs low with the lower switches on (the state before the first period)."""
        self.cmd = [0, 0, 0]  # commanded state at the end of the last period
        self.node = [0.0, 0.0, 0.0]  # node voltage as a share of V_dc: 1 upper rail, 0 lower
        self.gate = [-1, -1, -1]  # +1 upper switch on, −1 lower on, 0 dead time
        self.gen = [0, 0, 0]  # command-edge count per leg: older events are stale
        self.carry: list[tuple[float, int, int, int, int, int]] = []

    def effective_duties(self, duties: tuple[float, float, float]) -> list[float]:
        """Duties after the minimum pulse (a pulse shorter than t_min is dropped)."""
        lo, out = self.d_min, []
        for d in duties:
            if d < lo:
                d = 0.0
            elif d > 1.0 - lo:
                d = 1.0
            out.append(d)
        return out

    def _leg(self, x: int, i: float) -> tuple[float, float]:
        """(rail − V_0 sgn i, r) of leg x at phase current i (A): its pole voltage is v − r i."""
        level = self.node[x]
        rail = self.v_dc * level
        g = self.gate[x]
        if g == 0:
            if 0.0 < level < 1.0:  # swinging between the rails: no device conducts
                return rail, 0.0
            v0, r = self.diode
        elif (i > 0.0) == (g > 0):  # forward through the switch that is on
            v0, r = self.fwd
        else:
            v0, r = self.rev
        if i > 0.0:
            return rail - v0, r
        return (rail + v0, r) if i < 0.0 else (rail, r)

    def _leg_voltage(self, x: int, i: float) -> float:
        """Pole voltage (V) of leg x at phase current i (A) in its present state."""
        v, r = self._leg(x, i)
        return v - r * i

    def period(self, duties: tuple[float, float, float], t_load: float) -> tuple[float, ...]:
        """Apply the duties over one period, advance the plant, return the mean pole voltages.

        Parameters
        ----------
        duties : (float, float, float)
            Duties d_a, d_b, d_c in [0, 1] as loaded into the timer.
        t_load : float
            Load torque over the period (N·m).

        Returns
        -------
        (float, float, float)
            The average pole voltages v_a, v_b, v_c over the period (V, to the negative rail).
        """
        p, ts = self.plant, self.ts
        th0, w0 = p.theta, p.omega
        dw0 = p._domega(p.i_a, p.i_b, th0, w0, t_load)
        w = w0 + 0.5 * ts * dw0
        r_mean = -1.0  # the legs' mean slope resistance, taken into the closed form
        eth = cmath.exp(1j * th0)
        cur = complex(p.i_a, p.i_b)
        events = self._schedule(duties)
        gen = self.gen
        acc = [0.0, 0.0, 0.0]
        iq_int = 0.0  # ∫ i_q dt over the period (A·s), segment by segment
        t = 0.0
        seq = len(events)
        hint = None  # the phase currents' signs after a zero crossing inside a segment
        while True:
            t_ev = events[0][0] if events else ts
            if t_ev > ts:
                t_ev = ts
            h = t_ev - t
            ia = cur.real
            ib = -0.5 * ia + _HALF_SQRT3 * cur.imag
            if h > 0.0:
                ic = -ia - ib
                sa, sb, sc = hint or (ia, ib, ic)
                hint = None
                (va, ra), (vb, rb), (vc, rc) = self._leg(0, sa), self._leg(1, sb), self._leg(2, sc)
                rm = (ra + rb + rc) / 3.0
                if rm != r_mean:  # the drops' common resistance acts as stator resistance
                    r_mean, r_tot = rm, p.R + rm
                    a, inv_r = r_tot / p.L, 1.0 / r_tot
                    kemf = -1j * p.b * w / complex(a, w)
                va -= (ra - rm) * ia  # what differs between the legs stays explicit
                vb -= (rb - rm) * ib
                vc -= (rc - rm) * ic
                u = complex((2.0 * va - vb - vc) / 3.0, (vb - vc) / _SQRT3)
                e = math.exp(-a * h)
                rot = cmath.exp(1j * w * h)
                new = e * cur + (1.0 - e) * inv_r * u + kemf * eth * (rot - e)
                if self.thresholds:  # a drop's sign flips where its current crosses zero
                    cut = self._crossing(h, (sa, sb, sc), new)
                    if cut is not None:
                        h, hint = cut
                        e = math.exp(-a * h)
                        rot = cmath.exp(1j * w * h)
                        new = e * cur + (1.0 - e) * inv_r * u + kemf * eth * (rot - e)
                # mean pole voltages: the common resistive drop at the segment's mean current
                ja = 0.5 * (ia + new.real)
                jb = 0.5 * (ib - 0.5 * new.real + _HALF_SQRT3 * new.imag)
                acc[0] += h * (va - rm * ja)
                acc[1] += h * (vb - rm * jb)
                acc[2] += h * (vc + rm * (ja + jb))
                iq0 = (cur * eth.conjugate()).imag
                eth *= rot
                iq_int += 0.5 * h * (iq0 + (new * eth.conjugate()).imag)
                cur = new
                if hint is not None:  # the segment ends at the crossing, not at an event
                    t += h
                    continue
                t = t_ev
            if not events or events[0][0] > ts:
                break
            seq = self._next_event(events, seq, t, (cur, eth, w))
        # events beyond the period carry over into the next one
        self.carry = [(e[0] - ts, *e[1:]) for e in events if e[1] != _CMD and e[5] == gen[e[3]]]
        p.i_a, p.i_b = cur.real, cur.imag
        self._mechanics(th0, w0, w, iq_int, t_load)
        inv_ts = 1.0 / ts
        return acc[0] * inv_ts, acc[1] * inv_ts, acc[2] * inv_ts

    def _next_event(self, events: list, seq: int, t: float, state: tuple) -> int:
        """Apply the earliest event at time t (s); ``state`` (i_αβ, e^{jθ}, ω) for a command.

        Returns the next sequence number (a command edge schedules new events).
        """
        _, kind, _, x, value, g = heapq.heappop(events)
        if kind != _CMD and g != self.gen[x]:
            return seq  # superseded by a later command edge of the same leg
        if kind == _NODE:
            self.node[x] = value
        elif kind == _GATE:
            self.gate[x] = value
        else:
            seq = self._command(events, seq, t, x, value, state)
        return seq

    def _mechanics(self, th0: float, w0: float, w: float, iq_int: float, t_load: float) -> None:
        """The plant's speed and angle after the period, from ∫ i_q dt (A·s) over it.

        The mechanics on the period's mean torque (the ripple inside the period included),
        viscous friction by the trapezoid rule; θ advances at the period's frozen speed w.
        """
        p, ts = self.plant, self.ts
        kt = 1.5 * p.p * p.psi
        fr = 0.5 * ts * p.B / p.J
        p.omega = (w0 * (1.0 - fr) + p.p * ts * (kt * iq_int / ts - t_load) / p.J) / (1.0 + fr)
        p.theta = wrap_angle(th0 + w * ts)

    def _crossing(
        self, h: float, signs: tuple[float, float, float], end: complex
    ) -> tuple[float, tuple[float, float, float]] | None:
        """Where a phase current first changes sign inside a segment of length h.

        ``signs`` are the currents whose signs the segment's drops took, ``end`` the αβ
        current at its end. Returns (the segment's length up to the crossing, linearly
        interpolated; the signs after it), or None without a crossing.
        """
        i1 = inverse_clarke_floats(end.real, end.imag)
        best, hit = 1.0, -1
        for x in range(3):
            i0 = signs[x]
            if (i0 > 0.0 and i1[x] < 0.0) or (i0 < 0.0 and i1[x] > 0.0):
                f = i0 / (i0 - i1[x])
                if f < best:
                    best, hit = f, x
        if hit < 0 or best * h < _MIN_SPLIT * self.ts:
            return None
        out = list(signs)
        out[hit] = i1[hit]
        return best * h, (out[0], out[1], out[2])

    def _command(self, events: list, seq: int, t: float, x: int, value: int, at: tuple) -> int:
        """A command edge of leg x at t: the conducting switch turns off, the other t_d later.

        ``at`` is (current αβ, e^{jθ}, ω) at t; the node's levels go on the heap; returns the
        last sequence number used.
        """
        self.gen[x] += 1
        g = self.gen[x]
        self.gate[x] = 0
        seq += 1
        heapq.heappush(events, (t + self.td, _GATE, seq, x, 1 if value else -1, g))
        if self.node[x] != value:
            for dly, share in self._edge(x, value, *at):
                seq += 1
                level = share if value else 1.0 - share
                heapq.heappush(events, (t + dly, _NODE, seq, x, level, g))
        return seq

    def _edge(
        self, x: int, rising: int, cur: complex, eth: complex, w: float
    ) -> list[tuple[float, float]]:
        """Leg x's node levels after a command edge at the current ``cur`` (A, αβ)."""
        p = self.plant
        if not self.td:
            return [(0.0, 1.0)]
        ia = cur.real
        ib = -0.5 * ia + _HALF_SQRT3 * cur.imag
        i_x = ia if x == 0 else (ib if x == 1 else -ia - ib)
        va, vb, vc = (
            self._leg_voltage(0, ia),
            self._leg_voltage(1, ib),
            self._leg_voltage(2, -ia - ib),
        )
        u = complex((2.0 * va - vb - vc) / 3.0, (vb - vc) / _SQRT3)
        di = (-p.R * cur - 1j * p.psi * w * eth + u) / p.L  # dα/dt + j dβ/dt (A/s)
        di_x = (
            di.real
            if x == 0
            else -0.5 * di.real + (_HALF_SQRT3 if x == 1 else -_HALF_SQRT3) * di.imag
        )
        if rising:
            return edge_events(-i_x, -di_x, self.td, self.c_node, self.v_dc, p.L)
        return edge_events(i_x, di_x, self.td, self.c_node, self.v_dc, p.L)

    def _schedule(self, duties: tuple[float, float, float]) -> list:
        """Heap of this period's command edges and the carried-over events."""
        ts, events = self.ts, list(self.carry)
        seq = 0
        for x, d in enumerate(self.effective_duties(duties)):
            high = d >= 1.0
            if high != bool(self.cmd[x]):  # the compare value changes the state at t_k
                events.append((0.0, _CMD, seq, x, int(high), -1))
                seq += 1
            if 0.0 < d < 1.0:
                events.append(((1.0 - d) * 0.5 * ts, _CMD, seq, x, 1, -1))
                events.append(((1.0 + d) * 0.5 * ts, _CMD, seq + 1, x, 0, -1))
                seq += 2
            self.cmd[x] = int(high)
        heapq.heapify(events)
        return events
