"""EKF for salient PMSMs (L_d ≠ L_q) in the active-flux form.

State x = [i_α, i_β, ω, θ] (A, A, electrical rad/s, electrical rad), random-walk speed,
measurement y = [i_α, i_β], as :class:`mhe_qp.estimators.ekf.Ekf`. The active flux
(Boldea et al. 2009) ψ_a = ψ_f + (L_d − L_q) i_d lies on the d axis, so the salient machine
reads as a surface machine of inductance L_q and a current-dependent flux along θ::

    L_q di_αβ/dt = u_αβ − R i_αβ − d/dt(ψ_a e^{jθ})
                 = u_αβ − R i_αβ − e^{jθ} (dψ_a/dt + j ω ψ_a),
    dψ_a/dt = (L_d − L_q) di_d/dt,   L_d di_d/dt = u_d − R i_d + ω L_q i_q,

with i_d + j i_q = e^{−jθ} i_αβ (d axis on the PM flux). With L_d = L_q it is the surface
model (ψ_a = ψ_f). The angle of the active flux is the rotor angle θ, whatever the load.

Discretisation: the voltage held over T_s, the speed frozen, RK4 with ``substeps`` sub-steps
on (i_α, i_β, θ); the Jacobian F of that step exactly, propagated alongside it in forward mode
(:func:`step_tangent`), or by forward differences (``jacobian = "difference"``). Timing (DESIGN §5):
:meth:`EkfSalient.step` at t_k takes i_k and u_{k−1}. Status: 1 on the first call after
:meth:`EkfSalient.reset` (the currents are taken from the measurement), 0 valid, −1 a
non-finite or implausible input (a current component beyond ``i_max`` or a voltage beyond
``u_max``, by default :func:`mhe_qp.model.bounds.plausible_limits` of the motor, as the surface
EKF): the state is untouched and the last estimate returned.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from mhe_qp.errors import InvalidParameterError
from mhe_qp.model.angles import wrap_angle
from mhe_qp.model.bounds import plausible_limits
from mhe_qp.model.motor import MotorParams

__all__ = ["SALIENT_Q_DIAG", "EkfSalient", "kalman_step", "step_tangent"]

#: Process noise of the active-flux EKF, [i_α, i_β, ω, θ] per step: the surface EKF's
#: (0.3, 0.3, 500, 1e-4) with q_ω 10× larger and q_θ smaller, from the grid
#: q_i ∈ {0.3, 0.03, 0.003}, q_ω ∈ {50, 500, 5000}, q_θ ∈ {1e-4, 1e-6}, r ∈ {0.01, 4e-4} on one
#: MTPA log (L_q/L_d = 2.5, load steps, speed steps, a current-limited reversal);
#: scenarios/benchmarks/salient_battery.py measures it on the others.
SALIENT_Q_DIAG: tuple[float, float, float, float] = (0.3, 0.3, 5000.0, 1e-6)


class EkfSalient:
    """Active-flux EKF for a salient (or surface) PMSM.

    Parameters
    ----------
    motor : MotorParams
        Estimator model (``Ld``, ``Lq``, ``R``, ``psi_f``).
    ts : float
        Sample time T_s (s).
    q_diag : sequence of 4 floats
        Process-noise covariance per step, states [i_α, i_β, ω, θ] (A², A², (rad/s)², rad²).
    r_var : float
        Measurement-noise variance of each current (A²).
    p0_diag : sequence of 4 floats
        Initial covariance.
    substeps : int
        RK4 sub-steps per period (>= 1). One: at 10 kHz the step's error is far below the
        current noise (ω T_s ≤ 0.1 rad at rated speed; 2 sub-steps move θ̂ by at most 4e-6° on
        the log of ``scenarios/benchmarks/salient_codegen.py``) and, with forward differences,
        cost 37 % fewer instructions in the generated C than 2 (mhe_qp/docs/salient.md).
    i_max, u_max : float, optional
        Largest plausible |i_α|, |i_β| (A) and |u_α|, |u_β| (V); a sample beyond them is
        refused like a NaN. Default :func:`mhe_qp.model.bounds.plausible_limits` of ``motor``.
    jacobian : {"forward", "difference"}
        F as the exact derivative of the RK4 step propagated alongside it (forward mode,
        :func:`step_tangent`: no sin/cos beyond the step's own), or by forward differences
        (four more model steps). They move θ̂ by at most 1e-7° once converged (6e-5° in the
        first 0.1 s) on the log of ``scenarios/benchmarks/salient_codegen.py``.

    Raises
    ------
    InvalidParameterError
        On a covariance that is not four positive numbers, r_var <= 0, substeps < 1, an
        ``i_max``/``u_max`` that is not a positive number, or an unknown ``jacobian``.
    """

    def __init__(
        self,
        motor: MotorParams,
        ts: float,
        *,
        q_diag: Sequence[float] = SALIENT_Q_DIAG,
        r_var: float = 0.01,
        p0_diag: Sequence[float] = (0.1, 0.1, 200.0, 10.0),
        substeps: int = 1,
        i_max: float | None = None,
        u_max: float | None = None,
        jacobian: str = "forward",
    ) -> None:
        for name, v in (("q_diag", q_diag), ("p0_diag", p0_diag)):
            if len(v) != 4 or not all(math.isfinite(x) and x > 0 for x in v):
                raise InvalidParameterError(f"{name} must be 4 positive numbers, got {v!r}")
        if not (r_var > 0 and int(substeps) >= 1):
            raise InvalidParameterError(
                f"r_var must be > 0 (A²) and substeps >= 1, got {r_var}, {substeps}"
            )
        i_lim, u_lim = plausible_limits(motor.R, motor.psi_f, motor.pole_pairs, motor.rated_rpm)
        self.i_max = float(i_lim if i_max is None else i_max)
        self.u_max = float(u_lim if u_max is None else u_max)
        if not (self.i_max > 0 and self.u_max > 0):
            raise InvalidParameterError(
                f"i_max (A) and u_max (V) must be positive, got {i_max!r}, {u_max!r}"
            )
        if jacobian not in ("difference", "forward"):
            raise InvalidParameterError(
                f"jacobian must be 'difference' or 'forward', got {jacobian!r}"
            )
        self.jacobian = jacobian
        self.motor, self.ts, self.substeps = motor, float(ts), int(substeps)
        self.R, self.Ld, self.Lq, self.psi = motor.R, motor.Ld, motor.Lq, motor.psi_f
        self.Q = np.diag(np.asarray(q_diag, dtype=float))
        self.r_var = float(r_var)
        self.p0 = np.diag(np.asarray(p0_diag, dtype=float))
        self.reset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Forget the past; start from θ0 (electrical rad) and ω0 (electrical rad/s)."""
        self.x = [0.0, 0.0, float(omega0), float(theta0)]
        self.P = self.p0.copy()
        self.started = False
        self.nu2 = 0.0

    @property
    def theta_e(self) -> float:
        """Estimated electrical angle (rad, wrapped)."""
        return wrap_angle(self.x[3])

    @property
    def omega_e(self) -> float:
        """Estimated electrical speed (rad/s)."""
        return self.x[2]

    @property
    def sigma_theta(self) -> float:
        """1σ of θ̂ from the covariance (electrical rad)."""
        return math.sqrt(max(self.P[3, 3], 0.0))

    @property
    def sigma_omega(self) -> float:
        """1σ of ω̂ from the covariance (electrical rad/s)."""
        return math.sqrt(max(self.P[2, 2], 0.0))

    def _didt(self, ia: float, ib: float, th: float, w: float, ua: float, ub: float):
        """di_αβ/dt (A/s) of the active-flux model."""
        c, s = math.cos(th), math.sin(th)
        i_d, i_q = c * ia + s * ib, -s * ia + c * ib
        u_d = c * ua + s * ub
        did = (u_d - self.R * i_d + w * self.Lq * i_q) / self.Ld
        psi_a = self.psi + (self.Ld - self.Lq) * i_d
        dpsi_a = (self.Ld - self.Lq) * did
        # e^{jθ}(dψ_a/dt + jωψ_a)
        ea, eb = c * dpsi_a - s * w * psi_a, s * dpsi_a + c * w * psi_a
        return (ua - self.R * ia - ea) / self.Lq, (ub - self.R * ib - eb) / self.Lq

    def _f(self, x: Sequence[float], ua: float, ub: float) -> list[float]:
        """One period T_s of the model from x with u held (RK4, frozen speed)."""
        ia, ib, w, th = x
        h = self.ts / self.substeps
        g = self._didt
        for _ in range(self.substeps):
            a1, b1 = g(ia, ib, th, w, ua, ub)
            a2, b2 = g(ia + 0.5 * h * a1, ib + 0.5 * h * b1, th + 0.5 * h * w, w, ua, ub)
            a3, b3 = g(ia + 0.5 * h * a2, ib + 0.5 * h * b2, th + 0.5 * h * w, w, ua, ub)
            a4, b4 = g(ia + h * a3, ib + h * b3, th + h * w, w, ua, ub)
            ia += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            ib += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            th += h * w
        return [ia, ib, w, th]

    def _jacobian(self, x: list[float], fx: list[float], ua: float, ub: float) -> np.ndarray:
        F = np.empty((4, 4))
        for j, scale in enumerate((1.0, 1.0, 100.0, 1.0)):
            d = 1e-6 * max(scale, abs(x[j])) if j != 3 else 1e-6
            xp = list(x)
            xp[j] += d
            F[:, j] = (np.asarray(self._f(xp, ua, ub)) - fx) / d
        return F

    def step(self, i_ab: Sequence[float], u_ab_prev: Sequence[float]) -> tuple[float, float, int]:
        """Take i_k (A) and u_{k−1} (V); return (θ̂_e rad, ω̂_e rad/s, status)."""
        ia, ib = float(i_ab[0]), float(i_ab[1])
        ua, ub = float(u_ab_prev[0]), float(u_ab_prev[1])
        if not all(math.isfinite(v) for v in (ia, ib, ua, ub)) or (
            max(abs(ia), abs(ib)) > self.i_max or max(abs(ua), abs(ub)) > self.u_max
        ):
            return self.theta_e, self.omega_e, -1
        if not self.started:
            self.x[0], self.x[1] = ia, ib
            self.started = True
            return self.theta_e, self.omega_e, 1
        x = self.x
        if self.jacobian == "forward":
            p = (self.R, self.Ld, self.Lq, self.psi)
            fx, F = step_tangent(p, self.ts, self.substeps, x, ua, ub)
        else:
            fx = self._f(x, ua, ub)
            F = self._jacobian(x, np.asarray(fx), ua, ub).tolist()
        xn, P, self.nu2 = kalman_step(self.P.tolist(), F, self.Q, self.r_var, fx, ia, ib)
        self.P = np.array(P)
        self.x = [xn[0], xn[1], xn[2], wrap_angle(xn[3])]
        return self.theta_e, self.omega_e, 0


def kalman_step(
    P0: list[list[float]],
    F: list[list[float]],
    Q: np.ndarray,
    r_var: float,
    fx: Sequence[float],
    ia: float,
    ib: float,
) -> tuple[list[float], list[list[float]], float]:
    """The EKF's time and measurement update (H = [I₂ 0]) in scalar arithmetic.

    P⁻ = F P Fᵀ + Q, S = P⁻[:2, :2] + r I₂, K = P⁻[:, :2] S⁻¹ (S⁻¹ by its adjugate),
    x = f(x) + K ν, P = sym(P⁻ − K P⁻[:2, :]); every sum in index order, so that the generated
    C (:mod:`mhe_qp.codegen.salient_ekf`), which writes the same operations, gives the same
    numbers. Returns (x with θ unwrapped, P, νᵀ S⁻¹ ν).
    """
    r4 = range(4)
    FP = [[sum_4(F[i][k] * P0[k][j] for k in r4) for j in r4] for i in r4]
    P = [[sum_4(FP[i][k] * F[j][k] for k in r4) for j in r4] for i in r4]
    for i in r4:
        P[i][i] += float(Q[i, i])
    s00, s01, s10, s11 = P[0][0] + r_var, P[0][1], P[1][0], P[1][1] + r_var
    det = s00 * s11 - s01 * s10
    K = [((s11 * P[0][i] - s01 * P[1][i]) / det, (s00 * P[1][i] - s10 * P[0][i]) / det) for i in r4]
    n0, n1 = ia - fx[0], ib - fx[1]
    nu2 = (n0 * (s11 * n0 - s01 * n1) + n1 * (s00 * n1 - s10 * n0)) / det
    x = [fx[i] + (K[i][0] * n0 + K[i][1] * n1) for i in r4]
    A = [[P[i][j] - (K[i][0] * P[0][j] + K[i][1] * P[1][j]) for j in r4] for i in r4]
    return x, [[0.5 * (A[i][j] + A[j][i]) for j in r4] for i in r4], nu2


def sum_4(terms) -> float:
    """t0 + t1 + t2 + t3 added left to right (the C's order; ``sum`` starts from 0)."""
    a, b, c, d = terms
    return a + b + c + d


def _didt_tangent(p, c, s, ia, ib, w, ua, ub, t):
    """:meth:`EkfSalient._didt` at the angle (c, s) and its tangents.

    ``t``: per direction (di_α, di_β, dω, dφ), dφ the stage angle's; returns the value
    (A/s, computed as ``_didt`` does) and per direction its derivative.
    """
    R, Ld, Lq, psi = p
    i_d, i_q = c * ia + s * ib, -s * ia + c * ib
    u_d, u_q = c * ua + s * ub, -s * ua + c * ub
    did = (u_d - R * i_d + w * Lq * i_q) / Ld
    psi_a = psi + (Ld - Lq) * i_d
    dpsi_a = (Ld - Lq) * did
    ea, eb = c * dpsi_a - s * w * psi_a, s * dpsi_a + c * w * psi_a
    out = []
    for dia, dib, dw, dph in t:
        di_d = c * dia + s * dib + dph * i_q
        di_q = -s * dia + c * dib - dph * i_d
        d_did = (dph * u_q - R * di_d + (dw * Lq * i_q + w * Lq * di_q)) / Ld
        d_dpsi = (Ld - Lq) * d_did
        dm = dw * psi_a + w * ((Ld - Lq) * di_d)
        dea = c * d_dpsi - s * dm - dph * eb
        deb = s * d_dpsi + c * dm + dph * ea
        out.append(((-R * dia - dea) / Lq, (-R * dib - deb) / Lq))
    return ((ua - R * ia - ea) / Lq, (ub - R * ib - eb) / Lq), out


def step_tangent(
    p: tuple[float, float, float, float],
    ts: float,
    substeps: int,
    x: Sequence[float],
    ua: float,
    ub: float,
) -> tuple[list[float], list[list[float]]]:
    """One period of the active-flux model (RK4, frozen speed) and its exact Jacobian.

    The value is :meth:`EkfSalient._f`'s, operation for operation; the Jacobian is the
    derivative of that RK4 step, propagated alongside it in the four state directions
    (forward mode: the stage angles' cos and sin serve the derivatives too). ``p`` is
    (R Ω, L_d H, L_q H, ψ_f Wb); returns (f(x), F) with F[i][j] = ∂f_i/∂x_j.
    """
    ia, ib, w, th = x
    h = ts / substeps
    # tangents per direction j: (di_α, di_β, dω, dθ), the identity at the start
    T = [[1.0 if i == j else 0.0 for i in range(4)] for j in range(4)]
    for _ in range(substeps):
        c0, s0 = math.cos(th), math.sin(th)
        thm = th + 0.5 * h * w
        cm, sm = math.cos(thm), math.sin(thm)
        th1 = th + h * w
        c1, s1 = math.cos(th1), math.sin(th1)
        (a1, b1), k1 = _didt_tangent(p, c0, s0, ia, ib, w, ua, ub, T)
        t2 = [(t[0] + 0.5 * h * k[0], t[1] + 0.5 * h * k[1], t[2], t[3] + 0.5 * h * t[2])
              for t, k in zip(T, k1, strict=True)]  # fmt: skip
        (a2, b2), k2 = _didt_tangent(p, cm, sm, ia + 0.5 * h * a1, ib + 0.5 * h * b1, w, ua, ub, t2)
        t3 = [(t[0] + 0.5 * h * k[0], t[1] + 0.5 * h * k[1], t[2], t[3] + 0.5 * h * t[2])
              for t, k in zip(T, k2, strict=True)]  # fmt: skip
        (a3, b3), k3 = _didt_tangent(p, cm, sm, ia + 0.5 * h * a2, ib + 0.5 * h * b2, w, ua, ub, t3)
        t4 = [(t[0] + h * k[0], t[1] + h * k[1], t[2], t[3] + h * t[2])
              for t, k in zip(T, k3, strict=True)]  # fmt: skip
        (a4, b4), k4 = _didt_tangent(p, c1, s1, ia + h * a3, ib + h * b3, w, ua, ub, t4)
        ia += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        ib += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        th += h * w
        T = [
            [
                t[0] + h / 6.0 * (q1[0] + 2.0 * q2[0] + 2.0 * q3[0] + q4[0]),
                t[1] + h / 6.0 * (q1[1] + 2.0 * q2[1] + 2.0 * q3[1] + q4[1]),
                t[2],
                t[3] + h * t[2],
            ]
            for t, q1, q2, q3, q4 in zip(T, k1, k2, k3, k4, strict=True)
        ]
    F = [[T[j][i] for j in range(4)] for i in range(4)]
    return [ia, ib, w, th], F
