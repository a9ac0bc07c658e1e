"""Drive control: speed PI, dq current PI with decoupling, FCS-MPC, V/f start-up.

Conventions (DESIGN §5): θ̂, ω̂ electrical (rad, rad/s), speeds of the speed loop mechanical
(rad/s); d axis on the PM flux, Park transform i_d + j i_q = e^{−jθ}(i_α + j i_β).
Voltage commands are average αβ voltages over one period; with the one-sample
computational delay the voltage computed at t_k is applied over [t_{k+1}, t_{k+2}), so the
controllers rotate or predict to the middle (PI) or the end (MPC) of that interval.
All methods work on plain floats.
"""

from __future__ import annotations

import cmath
import math

from mhe_qp.errors import InvalidParameterError
from mhe_qp.model.angles import wrap_angle
from mhe_qp.model.motor import MotorParams

__all__ = [
    "MPC_MODES",
    "CurrentPi",
    "FcsMpc",
    "SpeedPi",
    "VfStartup",
    "dq_pi_step",
    "limit_circle",
]

#: FCS-MPC variants.
MPC_MODES: tuple[str, ...] = ("one", "two")

_SQRT3 = math.sqrt(3.0)


def dq_pi_step(
    pi: object,
    gains: tuple[float, float, float, float],
    id_ref: float,
    iq_ref: float,
    i_a: float,
    i_b: float,
    theta: float,
    omega: float,
) -> tuple[float, float]:
    """One step of a dq current PI with decoupling and anti-windup; αβ voltage out (V).

    ``pi`` holds the integrals ``int_d``, ``int_q`` (V, updated here), ``ki`` (Ω/s), ``ts``
    (s), ``u_max`` (V), ``psi`` (Wb) and ``advance`` (s, the angle's look-ahead);
    ``gains`` = (k_d, k_q (Ω), L_d, L_q (H)). References and currents in A, θ̂ in rad, ω̂ in
    rad/s (electrical). The integrals hold while the voltage is limited.
    """
    kd, kq, l_d, l_q = gains
    c, s = math.cos(theta), math.sin(theta)
    i_d = c * i_a + s * i_b
    i_q = -s * i_a + c * i_b
    ed, eq = id_ref - i_d, iq_ref - i_q
    ud = kd * ed + pi.int_d - omega * l_q * i_q
    uq = kq * eq + pi.int_q + omega * (l_d * i_d + pi.psi)
    ud, uq, sat = limit_circle(ud, uq, pi.u_max)
    if not sat:
        pi.int_d += pi.ki * pi.ts * ed
        pi.int_q += pi.ki * pi.ts * eq
    th = theta + omega * pi.advance
    c, s = math.cos(th), math.sin(th)
    return c * ud - s * uq, s * ud + c * uq


def limit_circle(u_a: float, u_b: float, u_max: float) -> tuple[float, float, bool]:
    """Scale (u_a, u_b) down to magnitude ``u_max`` if larger; return (u_a, u_b, saturated)."""
    m = math.hypot(u_a, u_b)
    if m > u_max:
        s = u_max / m
        return u_a * s, u_b * s, True
    return u_a, u_b, False


class SpeedPi:
    """Speed PI (mechanical rad/s in, i_q reference in A out) with clamping anti-windup.

    Parameters
    ----------
    kp : float
        Proportional gain (A·s/rad).
    ki : float
        Integral gain (A/rad).
    i_max : float
        Current limit on the i_q reference (A).
    ts : float
        Sample time (s).
    """

    __slots__ = ("i_max", "integ", "ki", "kp", "ts")

    def __init__(self, kp: float, ki: float, i_max: float, ts: float) -> None:
        if not i_max > 0:
            raise InvalidParameterError(f"current limit i_max must be positive (A), got {i_max}")
        self.kp, self.ki, self.i_max, self.ts = kp, ki, i_max, ts
        self.integ = 0.0

    @classmethod
    def tuned(cls, motor: MotorParams, ts: float, bandwidth_hz: float, i_max: float) -> SpeedPi:
        """Gains for a speed-loop crossover of ``bandwidth_hz`` (Hz), PI zero a quarter below.

        Kp = ω_s J / K_t with K_t = 1.5 p ψ_f (N·m/A), Ki = Kp ω_s / 4.
        """
        ws = 2.0 * math.pi * bandwidth_hz
        kt = 1.5 * motor.pole_pairs * motor.psi_f
        kp = ws * motor.J / kt
        return cls(kp, kp * ws / 4.0, i_max, ts)

    def step(self, w_ref: float, w: float) -> float:
        """i_q reference (A) for the speed reference and feedback (mechanical rad/s)."""
        e = w_ref - w
        out = self.kp * e + self.integ
        lim = self.i_max
        if out > lim:
            out = lim
            if e < 0:
                self.integ += self.ki * self.ts * e
        elif out < -lim:
            out = -lim
            if e > 0:
                self.integ += self.ki * self.ts * e
        else:
            self.integ += self.ki * self.ts * e
        self.integ = min(lim, max(-lim, self.integ))
        return out

    def preset(self, i_q: float) -> None:
        """Bumpless start: make the output equal ``i_q`` (A) at zero error."""
        self.integ = min(self.i_max, max(-self.i_max, i_q))


class CurrentPi:
    """Synchronous-frame current PI with decoupling and back-EMF feed-forward.

    u_d = PI_d(e_d) − ω̂ L i_q,  u_q = PI_q(e_q) + ω̂ (L i_d + ψ_f); the dq vector is limited to
    the SVPWM linear range V_dc/√3 (the integrators stop while it saturates), and rotated
    to αβ at θ̂ + 1.5 ω̂ T_s with the computational delay (θ̂ + 0.5 ω̂ T_s without), the
    middle of the interval it will be applied over.

    Parameters
    ----------
    kp : float
        Proportional gain (V/A).
    ki : float
        Integral gain (V/(A·s)).
    motor : MotorParams
        Controller's motor model (for decoupling).
    ts : float
        Sample time (s).
    u_max : float
        Voltage limit (V), normally V_dc/√3.
    delay : bool
        Whether the computational delay is compensated.
    """

    __slots__ = ("L", "advance", "int_d", "int_q", "ki", "kp", "psi", "ts", "u_max")

    def __init__(
        self, kp: float, ki: float, motor: MotorParams, ts: float, u_max: float, delay: bool
    ) -> None:
        self.kp, self.ki, self.ts, self.u_max = kp, ki, ts, u_max
        self.L, self.psi = motor.L, motor.psi_f
        self.advance = (1.5 if delay else 0.5) * ts
        self.int_d = self.int_q = 0.0

    @classmethod
    def tuned(
        cls,
        motor: MotorParams,
        ts: float,
        bandwidth_hz: float,
        u_max: float,
        delay: bool,
    ) -> CurrentPi:
        """Gains for a current bandwidth ``bandwidth_hz`` (Hz): Kp = ω_c L, Ki = ω_c R."""
        wc = 2.0 * math.pi * bandwidth_hz
        return cls(wc * motor.L, wc * motor.R, motor, ts, u_max, delay)

    def step(
        self,
        id_ref: float,
        iq_ref: float,
        i_a: float,
        i_b: float,
        theta: float,
        omega: float,
    ) -> tuple[float, float]:
        """αβ voltage command (V) from dq references (A), measured αβ currents (A), θ̂, ω̂."""
        L, kp = self.L, self.kp
        return dq_pi_step(self, (kp, kp, L, L), id_ref, iq_ref, i_a, i_b, theta, omega)

    def preset(
        self, u_a: float, u_b: float, i_a: float, i_b: float, theta: float, omega: float
    ) -> None:
        """Bumpless start: integrators such that the present output equals (u_α, u_β) (V)."""
        th = theta + omega * self.advance
        c, s = math.cos(th), math.sin(th)
        ud, uq = c * u_a + s * u_b, -s * u_a + c * u_b
        c, s = math.cos(theta), math.sin(theta)
        i_d = c * i_a + s * i_b
        i_q = -s * i_a + c * i_b
        self.int_d = ud + omega * self.L * i_q
        self.int_q = uq - omega * (self.L * i_d + self.psi)


def _vectors(v_dc: float) -> list[complex]:
    """The six active voltage vectors of a two-level inverter (αβ, V), then the zero vector."""
    m = 2.0 / 3.0 * v_dc
    return [m * cmath.exp(1j * math.pi / 3.0 * k) for k in range(6)] + [0j]


class FcsMpc:
    """Finite-control-set model predictive current control (αβ frame).

    The prediction model is the exact ZOH discretisation of the current equations with the
    back-EMF from θ̂, ω̂ (speed frozen over the prediction):
    i⁺ = E i + G u − j b ω e^{jθ} M(ω). With the computational delay, i_{k+1} is first
    predicted with the voltage already being applied over [t_k, t_{k+1}) (delay
    compensation), and the choice is for [t_{k+1}, t_{k+2}) with cost |i*_{k+2} − i_{k+2}|².
    Because i_{k+2} is affine in the average voltage u, the cost equals G² |u* − u|² with
    u* the voltage that would hit the reference exactly:

    ``one``
        one vector per period: the nearest of the 7 inverter vectors to u*.
    ``two``
        two vectors per period with the optimal duty (Xu, Zhang & Zhou 2017): the nearest point
        to u* on the segments joining an active vector to the zero vector or to its neighbour
        (the duty is the projection parameter, clipped to [0, 1]); this covers the classic
        active + zero pair and the generalised adjacent-active pair.

    Parameters
    ----------
    motor : MotorParams
        Controller's motor model.
    ts : float
        Sample time (s).
    v_dc : float
        DC-link voltage (V).
    mode : {"one", "two"}
        Variant.
    delay : bool
        Whether the computational delay is compensated (it must match the drive's).

    Raises
    ------
    InvalidParameterError
        On an unknown mode.
    """

    def __init__(
        self, motor: MotorParams, ts: float, v_dc: float, mode: str = "one", delay: bool = True
    ) -> None:
        if mode not in MPC_MODES:
            raise InvalidParameterError(
                f"unknown MPC mode {mode!r}; choose one of {', '.join(MPC_MODES)}"
            )
        self.mode, self.delay, self.ts = mode, delay, ts
        a, self.b = motor.R / motor.L, motor.psi_f / motor.L
        self.a = a
        self.E = math.exp(-a * ts)
        self.G = (1.0 - self.E) / (a * motor.L)
        self.vectors = _vectors(v_dc)
        act = self.vectors[:6]
        # segments (p0, p1) for the two-vector search
        self.segments = [(v, 0j) for v in act] + [(act[k], act[(k + 1) % 6]) for k in range(6)]

    def _emf(self, theta: float, omega: float) -> complex:
        return (
            -1j
            * self.b
            * omega
            * cmath.exp(1j * theta)
            * ((cmath.exp(1j * omega * self.ts) - self.E) / (self.a + 1j * omega))
        )

    def step(
        self,
        id_ref: float,
        iq_ref: float,
        i_a: float,
        i_b: float,
        theta: float,
        omega: float,
        u_now: tuple[float, float],
    ) -> tuple[float, float]:
        """αβ voltage (V) for the next application interval.

        Parameters
        ----------
        id_ref, iq_ref : float
            dq current references (A).
        i_a, i_b : float
            Measured currents at t_k (A).
        theta, omega : float
            θ̂_k (rad), ω̂_k (rad/s).
        u_now : (float, float)
            Voltage applied over [t_k, t_{k+1}) (V), used by the delay compensation.
        """
        i = complex(i_a, i_b)
        th = theta
        if self.delay:
            i = self.E * i + self.G * complex(*u_now) + self._emf(th, omega)
            th += omega * self.ts
        i_ref = complex(id_ref, iq_ref) * cmath.exp(1j * (th + omega * self.ts))
        u_star = (i_ref - self.E * i - self._emf(th, omega)) / self.G
        best, best_d = 0j, math.inf
        if self.mode == "one":
            for v in self.vectors:
                d = abs(u_star - v)
                if d < best_d:
                    best, best_d = v, d
        else:
            for p0, p1 in self.segments:
                seg = p1 - p0
                t = ((u_star - p0) * seg.conjugate()).real / (seg.real**2 + seg.imag**2)
                t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
                v = p0 + t * seg
                d = abs(u_star - v)
                if d < best_d:
                    best, best_d = v, d
        return best.real, best.imag


class VfStartup:
    """Open-loop V/f start-up: a voltage vector of magnitude V_boost + k ω_ref at angle ∫ω_ref.

    Parameters
    ----------
    motor : MotorParams
        Motor model (sets the default ratio k = ψ_f, the no-load back-EMF per rad/s).
    ts : float
        Sample time (s).
    boost_v : float
        Voltage at zero frequency (V), to drive start-up current through R.
    ratio : float, optional
        V/f ratio k (V·s/rad electrical); default ψ_f·1.0.
    """

    __slots__ = ("boost", "ratio", "theta", "ts")

    def __init__(
        self, motor: MotorParams, ts: float, boost_v: float, ratio: float | None = None
    ) -> None:
        self.ts, self.boost = ts, float(boost_v)
        self.ratio = motor.psi_f if ratio is None else float(ratio)
        self.theta = 0.0

    def step(self, omega_ref: float) -> tuple[float, float]:
        """αβ voltage (V) for electrical frequency ``omega_ref`` (rad/s); advances the angle."""
        v = self.boost + self.ratio * abs(omega_ref)
        th = self.theta + 0.5 * omega_ref * self.ts  # mid-period angle
        self.theta = wrap_angle(self.theta + omega_ref * self.ts)
        return v * math.cos(th), v * math.sin(th)
