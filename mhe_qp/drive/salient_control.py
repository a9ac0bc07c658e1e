"""Current control of a salient PMSM: MTPA references, field weakening, dq current PI.

Conventions (DESIGN §5): θ, ω electrical; d axis on the PM flux; ΔL = L_q − L_d (> 0 for
an interior PM machine), torque T_e = 1.5 p (ψ_f i_q − ΔL i_d i_q).

MTPA (maximum torque per ampere): for a current magnitude i_s the torque is largest where
∂T/∂β = 0 with i_d = i_s cos β, i_q = i_s sin β, i.e. ΔL i_d² − ψ_f i_d − ΔL i_q² = 0, so for a
q current the MTPA d current is i_d = (ψ_f − √(ψ_f² + 4 ΔL² i_q²)) / (2 ΔL) (≤ 0; 0 for a
surface machine).

Field weakening: with the resistance neglected, the steady stator voltage is
|u|² = (ω L_q i_q)² + (ω (L_d i_d + ψ_f))²; where the MTPA point needs more than the
voltage margin ``k_u·u_max``, i_d is lowered to i_d = (−ψ_f + √((k_u u_max/ω)² − (L_q i_q)²))/L_d,
and i_q is limited so that i_d² + i_q² ≤ i_max².
"""

from __future__ import annotations

import math

from mhe_qp.drive.control import dq_pi_step
from mhe_qp.errors import InvalidParameterError
from mhe_qp.model.motor import MotorParams

__all__ = ["MtpaReference", "SalientCurrentPi", "mtpa_id"]


def mtpa_id(i_q: float, motor: MotorParams) -> float:
    """MTPA d-axis current (A) for a q-axis current ``i_q`` (A); 0 for a surface motor."""
    dl = motor.Lq - motor.Ld
    if abs(dl) < 1e-12 * motor.Lq:
        return 0.0
    psi = motor.psi_f
    return (psi - math.sqrt(psi * psi + 4.0 * dl * dl * i_q * i_q)) / (2.0 * dl)


class MtpaReference:
    """dq current references from the speed loop's q-current demand: MTPA, then field weakening.

    Parameters
    ----------
    motor : MotorParams
        Controller's motor model (L_d, L_q, ψ_f).
    i_max : float
        Current limit on |i_dq| (A, peak).
    u_max : float
        Voltage limit (V), normally V_dc/√3.
    margin : float
        Share k_u of ``u_max`` the steady voltage may use (the rest is for the current loop).
    """

    __slots__ = ("i_max", "margin", "motor", "u_max")

    def __init__(self, motor: MotorParams, i_max: float, u_max: float, margin: float = 0.9) -> None:
        if not (i_max > 0 and u_max > 0 and 0 < margin <= 1):
            raise InvalidParameterError(
                f"i_max (A) and u_max (V) must be positive and 0 < margin <= 1, got "
                f"{i_max}, {u_max}, {margin}"
            )
        self.motor, self.i_max, self.u_max, self.margin = motor, i_max, u_max, margin

    def __call__(self, iq_demand: float, omega: float) -> tuple[float, float]:
        """(i_d, i_q) references (A) for a q-current demand (A) at electrical speed ω (rad/s)."""
        m, i_max = self.motor, self.i_max
        i_q = max(-i_max, min(i_max, iq_demand))
        i_d = mtpa_id(i_q, m)
        w = abs(omega)
        if w > 1e-6:
            u_lim = self.margin * self.u_max / w  # flux-linkage limit (Wb)
            lq_iq = m.Lq * i_q
            rad = u_lim * u_lim - lq_iq * lq_iq
            i_d_fw = (-m.psi_f + math.sqrt(rad)) / m.Ld if rad > 0 else -i_max
            i_d = max(-i_max, min(i_d, i_d_fw))
        lim_q = math.sqrt(max(0.0, i_max * i_max - i_d * i_d))
        return i_d, max(-lim_q, min(lim_q, i_q))


class SalientCurrentPi:
    """Synchronous-frame current PI of a salient motor, with decoupling and feed-forward.

    u_d = PI_d(e_d) − ω̂ L_q i_q,  u_q = PI_q(e_q) + ω̂ (L_d i_d + ψ_f), gains K_p = ω_c L_{d,q},
    K_i = ω_c R; the dq vector is limited to ``u_max`` (integrators stop while it saturates)
    and rotated to αβ at θ̂ + 1.5 ω̂ T_s (the middle of the period it is applied over, after
    the one-period computational delay).

    Parameters
    ----------
    motor : MotorParams
        Controller's motor model.
    ts : float
        Sample time (s).
    bandwidth_hz : float
        Current-loop bandwidth (Hz).
    u_max : float
        Voltage limit (V).
    """

    __slots__ = ("Ld", "Lq", "advance", "int_d", "int_q", "kd", "ki", "kq", "psi", "ts", "u_max")

    def __init__(self, motor: MotorParams, ts: float, bandwidth_hz: float, u_max: float) -> None:
        wc = 2.0 * math.pi * bandwidth_hz
        self.kd, self.kq, self.ki = wc * motor.Ld, wc * motor.Lq, wc * motor.R
        self.Ld, self.Lq, self.psi = motor.Ld, motor.Lq, motor.psi_f
        self.ts, self.u_max, self.advance = ts, u_max, 1.5 * ts
        self.int_d = self.int_q = 0.0

    def step(
        self, id_ref: float, iq_ref: float, i_a: float, i_b: float, theta: float, omega: float
    ) -> tuple[float, float]:
        """αβ voltage command (V) from dq references (A), measured αβ currents (A), θ̂, ω̂."""
        gains = (self.kd, self.kq, self.Ld, self.Lq)
        return dq_pi_step(self, gains, id_ref, iq_ref, i_a, i_b, theta, omega)
