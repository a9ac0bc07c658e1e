"""Rotor angle at standstill and low speed from the high-frequency response of a salient PMSM.

A square-wave voltage injected at f_s/2 (mhe_qp/drive/salient_drive.py, ``injection_v``)
makes the second difference of the sampled current follow the inverse-inductance matrix,
which depends on 2θ (θ electrical, d axis on the PM flux)::

    Δ²i_k = (i_k − i_{k−1}) − (i_{k−1} − i_{k−2}) ≈ T_s Γ(θ) Δu_{k−1},
    Δu_{k−1} = u_{k−1} − u_{k−2},
    Γ(θ) = Σ I₂ + Δ [[cos 2θ, sin 2θ], [sin 2θ, −cos 2θ]],
    Σ = (1/L_d + 1/L_q)/2,  Δ = (1/L_d − 1/L_q)/2

(the resistive drop and the back-EMF change little over two periods and cancel in Δ²i).
Each sample with an injection step therefore measures Δ·e^{j2θ}: with r = Δ²i/T_s − Σ Δu,
[Δ cos 2θ, Δ sin 2θ] = [[Δu_α, Δu_β], [−Δu_β, Δu_α]]⁻¹ r, whatever the direction of the
injection. This demodulation needs no knowledge of the controller's axis. A type-2 tracking
loop (PLL) on the error ε = ½·angle(e^{j2θ_meas} e^{−j2θ̂}) gives θ̂ and ω̂.

The measurement is of 2θ: θ̂ and θ̂ + π explain it equally. The tracker keeps the branch it
starts on (``reset(theta0)``); the magnet polarity must come from elsewhere (a d-axis current
pulse pair that saturates the iron, not implemented here). Status: 1 until three samples
are in, 2 (low signal) while |Δu| is below ``min_step`` (no injection step), 0 tracking,
−1 a non-finite input.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence

from mhe_qp.errors import InvalidParameterError
from mhe_qp.model.angles import wrap_angle
from mhe_qp.model.motor import MotorParams

__all__ = ["HfiTracker", "SquareWaveInjection"]


class SquareWaveInjection:
    """The injection generator: ±V_h at f_s/2 on the d axis, and the current loop's feedback.

    Called once per sample k after the measurement: :meth:`feedback` gives the current loop the
    mean of i_k and i_{k−1} (which cancels the f_s/2 response), :meth:`voltage` the
    injection to add to the command computed at t_k (applied over [t_{k+1}, t_{k+2}) after the
    one-period delay, so on the d axis at θ + 1.5 ω T_s): −V_h at even k, +V_h at odd k.

    Parameters
    ----------
    v_h : float
        Amplitude V_h (V).
    ts : float
        Sample time T_s (s).
    """

    def __init__(self, v_h: float, ts: float) -> None:
        self.v_h, self.ts = float(v_h), float(ts)
        self.reset()

    def reset(self) -> None:
        """Start again at sample 0 with no previous current."""
        self.k = 0
        self.i_prev = (0.0, 0.0)

    def feedback(self, i_ab: Sequence[float]) -> tuple[float, float]:
        """The current loop's feedback (A): the mean of i_k and the previous sample."""
        ia, ib = float(i_ab[0]), float(i_ab[1])
        out = 0.5 * (ia + self.i_prev[0]), 0.5 * (ib + self.i_prev[1])
        self.i_prev = (ia, ib)
        return out

    def voltage(self, theta: float, omega: float) -> tuple[float, float]:
        """The αβ injection (V) of this sample on the d axis of θ (rad) at ω (rad/s)."""
        sign = self.v_h if self.k % 2 else -self.v_h
        self.k += 1
        th_app = theta + 1.5 * omega * self.ts
        return sign * math.cos(th_app), sign * math.sin(th_app)


class HfiTracker:
    """Angle and speed from the f_s/2 injection response, with a type-2 tracking loop.

    Parameters
    ----------
    motor : MotorParams
        A salient motor (``Ld`` ≠ ``Lq``).
    ts : float
        Sample time T_s (s).
    bandwidth_hz : float
        Natural frequency of the tracking loop (Hz); damping 1.
    min_step : float
        Smallest |Δu| (V) a sample must have to be used.

    Raises
    ------
    InvalidParameterError
        If the motor is not salient, or on a non-positive bandwidth.
    """

    def __init__(
        self, motor: MotorParams, ts: float, *, bandwidth_hz: float = 40.0, min_step: float = 2.0
    ) -> None:
        if not motor.salient:
            raise InvalidParameterError(
                "high-frequency injection needs a salient motor (L_d ≠ L_q); this one is surface"
            )
        if not bandwidth_hz > 0:
            raise InvalidParameterError(f"bandwidth_hz must be positive, got {bandwidth_hz}")
        self.ts = float(ts)
        self.sigma = 0.5 * (1.0 / motor.Ld + 1.0 / motor.Lq)
        self.delta = 0.5 * (1.0 / motor.Ld - 1.0 / motor.Lq)
        wn = 2.0 * math.pi * bandwidth_hz
        self.kp, self.ki = 2.0 * wn * self.ts, wn * wn * self.ts
        self.min_step = float(min_step)
        self.reset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Forget the past; start from θ0 (electrical rad, chooses the branch) and ω0 (rad/s)."""
        self.theta, self.omega = float(theta0), float(omega0)
        self.hist: list[tuple[float, float, float, float]] = []  # (i_α, i_β, u_α, u_β) of k−1, k−2
        self.eps = 0.0

    def angle2(self, d2i: tuple[float, float], du: tuple[float, float]) -> complex:
        """Δ e^{j2θ} measured from Δ²i (A) and Δu (V)."""
        ra = d2i[0] / self.ts - self.sigma * du[0]
        rb = d2i[1] / self.ts - self.sigma * du[1]
        a, b = du
        det = a * a + b * b
        # [[a, b], [−b, a]]⁻¹ = [[a, −b], [b, a]] / det
        return complex((a * ra - b * rb) / det, (b * ra + a * rb) / det)

    def step(self, i_ab: Sequence[float], u_ab_prev: Sequence[float]) -> tuple[float, float, int]:
        """Take i_k (A) and u_{k−1} (V); return (θ̂_e rad, ω̂_e rad/s, status)."""
        ia, ib = float(i_ab[0]), float(i_ab[1])
        ua, ub = float(u_ab_prev[0]), float(u_ab_prev[1])
        if not all(math.isfinite(v) for v in (ia, ib, ua, ub)):
            return wrap_angle(self.theta), self.omega, -1
        self.theta += self.ts * self.omega  # prediction to t_k
        h = self.hist
        status = 1
        if len(h) == 2:
            (i1a, i1b, u1a, u1b), (i2a, i2b, _, _) = h
            du = (ua - u1a, ub - u1b)
            if math.hypot(*du) >= self.min_step:
                d2i = (ia - 2.0 * i1a + i2a, ib - 2.0 * i1b + i2b)
                z = self.angle2(d2i, du) * cmath.exp(-2j * self.theta)
                self.eps = 0.5 * math.atan2(z.imag, z.real)
                self.theta += self.kp * self.eps
                self.omega += self.ki * self.eps
                status = 0
            else:
                status = 2
        self.hist = [(ia, ib, ua, ub), *h[:1]]
        self.theta = wrap_angle(self.theta)
        return self.theta, self.omega, status
