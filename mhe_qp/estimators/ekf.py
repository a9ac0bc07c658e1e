"""Extended Kalman filter baseline for sensorless PMSM position and speed.

After Bolognani, Tubiana & Zigliotto, "Extended Kalman filter tuning in sensorless PMSM
drives", IEEE Trans. Ind. Appl. 39(6), 2003: state x = [i_α, i_β, ω, θ] (A, A, electrical
rad/s, electrical rad), random-walk speed (dω/dt = 0 + noise), measurement y = [i_α, i_β].

Discretisation over one period T_s with the voltage held (DESIGN §2):

``exact`` (default)
    i⁺ = e^{−aT_s} i + (1 − e^{−aT_s})/(aL) u − j b ω e^{jθ} (e^{jωT_s} − e^{−aT_s})/(a + jω),
    the closed-form ZOH step at frozen speed (complex notation i = i_α + j i_β, a = R/L,
    b = ψ_f/L); θ⁺ = θ + ω T_s, ω⁺ = ω. Its Jacobian is analytic.
``euler``
    The forward-Euler model of Bolognani et al.: i⁺ = i + T_s(−a i + b ω (sin θ, −cos θ) + u/L).
    It lags by about ω T_s / 2 in θ (the back-EMF is taken at the start of the period).

Timing (DESIGN §5): :meth:`Ekf.step` at t_k takes i_k and the average voltage u_{k−1} over
[t_{k−1}, t_k): it predicts x_{k|k−1} from x_{k−1|k−1} with u_{k−1}, then corrects with i_k.

Tuning. Q and R are per-step covariances in the state units. The starting point of one
public EKF for this motor (DESIGN §4), Q = diag(0.3, 0.4, 5, 0.1), R = 0.1² I₂,
P₀ = diag(0.1, 0.1, 200, 10), is kept as :data:`REFERENCE_Q_DIAG`. The default
:data:`DEFAULT_Q_DIAG` = diag(0.3, 0.3, 500, 1e-4) comes from a grid search
q_i ∈ {0.3, 0.03, 0.003}, q_ω ∈ {5, 50, 500}, q_θ ∈ {0.1, 0.01, 1e-3, 1e-4} (R, P₀ fixed) for
the lowest rms θ error in closed loop (true angle closing, 0.02 A noise, 5 mA quantisation,
load step 0.1 → 0.4 N·m) at 1000 rpm (PI current control) and 170 rpm (FCS-MPC): it gives
0.05° (1000 rpm) and 0.06° (170 rpm) against 0.50° and 0.71° for the reference tuning. A small
q_θ trusts the θ = ∫ω model; with a poor initial angle the filter then converges slowly and can
lock onto θ + π, so the drive should only close the loop once it has converged.

Innovation gate (``gate``, off by default). With the innovation ν = y_k − i_{k|k−1} and its
covariance S = H P⁻ Hᵀ + r I₂, the squared Mahalanobis distance d² = νᵀ S⁻¹ ν is χ²-distributed
with 2 degrees of freedom when the model holds, so P(d > g) = exp(−g²/2): ``gate=3.5`` rejects
0.2 % of good samples, 4.0 rejects 0.03 %, 5.0 rejects 4·10⁻⁶. A sample with d > ``gate`` is not
used: the estimate is the prediction (status 0; :attr:`Ekf.n_gated` counts them). After
``gate_max_skips`` consecutive rejections the next sample is used whatever its distance, so a
filter that has really lost the rotor (a wrong start, a real step) is not locked out for good.

Status codes: 1 on the first call after :meth:`Ekf.reset` (no voltage history yet: the
currents are taken from the measurement, no prediction), 0 valid, −1 invalid input: non-finite,
or implausible (a current component beyond ``i_max`` or a voltage beyond ``u_max``, by default
:func:`mhe_qp.model.bounds.plausible_limits` of the motor); the state is untouched and the last
estimate returned.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.config import DEFAULT_DISCRETISATION, DEFAULT_TS, EkfConfig
from mhe_qp.estimators.trust import model_d2
from mhe_qp.model.angles import wrap_angle
from mhe_qp.model.bounds import plausible_limits
from mhe_qp.model.motor import MotorParams, require_surface

if TYPE_CHECKING:  # numpy arrays are accepted too; numpy is not needed at run time
    import numpy as np

__all__ = ["DEFAULT_P0_DIAG", "DEFAULT_Q_DIAG", "DEFAULT_R_VAR", "REFERENCE_Q_DIAG", "Ekf"]

# The defaults live in mhe_qp.estimators.config (EkfConfig); these names are kept for the code
# reading them.
_DEFAULTS = EkfConfig()
#: Tuned process-noise covariance per step, diag over [i_α, i_β, ω, θ] (A², A², (rad/s)², rad²).
DEFAULT_Q_DIAG: tuple[float, float, float, float] = _DEFAULTS.q_diag
#: The starting tuning of DESIGN §4 (one public EKF for this motor), kept for comparison.
REFERENCE_Q_DIAG: tuple[float, float, float, float] = (0.3, 0.4, 5.0, 0.1)
#: Measurement-noise variance of each current (A²).
DEFAULT_R_VAR: float = _DEFAULTS.r_var
#: Initial covariance, diag over [i_α, i_β, ω, θ].
DEFAULT_P0_DIAG: tuple[float, float, float, float] = _DEFAULTS.p0_diag


def _check_diag(name: str, values: Sequence[float]) -> tuple[float, float, float, float]:
    try:
        v = tuple(float(x) for x in values)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"{name} must be 4 numbers, got {values!r}") from None
    if len(v) != 4 or not all(math.isfinite(x) and x >= 0.0 for x in v):
        raise InvalidParameterError(f"{name} must be 4 finite numbers >= 0, got {values!r}")
    return v  # type: ignore[return-value]


class Ekf:
    """Extended Kalman filter on [i_α, i_β, ω, θ] with the ``reset``/``step`` interface.

    Parameters
    ----------
    motor : MotorParams, optional
        Estimator model (default: the paper's motor).
    ts : float
        Sample time T_s (s).
    q_diag : 4 floats
        Process-noise covariance per step, diag over [i_α, i_β, ω, θ]
        (A², A², (rad/s)², rad²).
    r_var : float
        Measurement-noise variance of each current (A²).
    p0_diag : 4 floats
        Initial covariance after :meth:`reset`, same order and units as ``q_diag``.
    discretisation : {"exact", "euler"}
        Prediction model (see the module docstring).
    gate : float or None
        Innovation gate: the Mahalanobis distance (-) of the innovation above which the
        measurement update is skipped (see the module docstring); None = no gate.
    gate_max_skips : int
        Consecutive gated samples after which the next one is used anyway (≥ 1).
    i_max, u_max : float, optional
        Largest plausible |current| (A) and |voltage| (V) of one αβ component; default
        :func:`mhe_qp.model.bounds.plausible_limits` of ``motor``.

    Raises
    ------
    InvalidParameterError
        On negative or non-finite covariances, a non-positive ``r_var``, ``ts``, ``gate``,
        ``i_max`` or ``u_max``, a bad ``gate_max_skips``, or an unknown discretisation.
    """

    def __init__(
        self,
        motor: MotorParams | None = None,
        ts: float = DEFAULT_TS,
        q_diag: Sequence[float] = DEFAULT_Q_DIAG,
        r_var: float = DEFAULT_R_VAR,
        p0_diag: Sequence[float] = DEFAULT_P0_DIAG,
        discretisation: str = DEFAULT_DISCRETISATION,
        *,
        gate: float | None = None,
        gate_max_skips: int = _DEFAULTS.gate_max_skips,
        i_max: float | None = None,
        u_max: float | None = None,
    ) -> None:
        self.motor = motor or MotorParams()
        require_surface(
            self.motor, "Ekf (mhe_qp.estimators.ekf_salient.EkfSalient is the salient one)"
        )
        if not (isinstance(ts, (int, float)) and math.isfinite(ts) and ts > 0):
            raise InvalidParameterError(f"ts must be a positive number of seconds, got {ts!r}")
        if not (isinstance(r_var, (int, float)) and math.isfinite(r_var) and r_var > 0):
            raise InvalidParameterError(f"r_var must be a positive variance (A²), got {r_var!r}")
        if discretisation not in ("exact", "euler"):
            raise InvalidParameterError(
                f"unknown EKF discretisation {discretisation!r}; choose exact or euler"
            )
        self.ts = float(ts)
        self.q_diag = _check_diag("q_diag", q_diag)
        self.p0_diag = _check_diag("p0_diag", p0_diag)
        self.r_var = float(r_var)
        self.discretisation = discretisation
        m = self.motor
        if gate is not None and not (
            isinstance(gate, (int, float)) and math.isfinite(gate) and gate > 0
        ):
            raise InvalidParameterError(
                f"gate must be None or a positive Mahalanobis distance, got {gate!r}"
            )
        self.gate = None if gate is None else float(gate)
        if isinstance(gate_max_skips, bool) or not (
            isinstance(gate_max_skips, int) and gate_max_skips >= 1
        ):
            raise InvalidParameterError(
                f"gate_max_skips must be an integer >= 1, got {gate_max_skips!r}"
            )
        self.gate_max_skips = gate_max_skips
        i_lim, u_lim = plausible_limits(m.R, m.psi_f, m.pole_pairs, m.rated_rpm)
        for name, v in (("i_max", i_max), ("u_max", u_max)):
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidParameterError(f"{name} must be a positive number, got {v!r}")
        self.i_max = float(i_lim if i_max is None else i_max)
        self.u_max = float(u_lim if u_max is None else u_max)
        self._a, self._b = m.R / m.L, m.psi_f / m.L
        self._inv_l = 1.0 / m.L
        self._E = math.exp(-self._a * self.ts)
        self._G = (1.0 - self._E) / (self._a * m.L)
        self.reset()

    @property
    def nu2(self) -> float:
        """d² of the last innovation against the model's covariance (the multi-start's score).

        :func:`~mhe_qp.estimators.trust.model_d2` (S without the current process noise, which
        hides a wrong angle); 0 before the first update, a large value where S₀ is singular.
        """
        nu = getattr(self, "last_nu", None)
        if nu is None:
            return 0.0
        d2 = model_d2(nu, self.last_S, self.q_diag[:2])
        return d2 if math.isfinite(d2) else 1e6

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Forget the past; start from electrical angle θ0 (rad) and speed ω0 (rad/s)."""
        self.x = [0.0, 0.0, float(omega0), wrap_angle(float(theta0))]
        d = self.p0_diag
        self.P = [[d[i] if i == j else 0.0 for j in range(4)] for i in range(4)]
        self._first = True
        self._skips = 0
        self.n_gated = 0
        self.last_gated = False
        self.last_d2 = math.nan  # d² of the last update's innovation (NaN: none yet)
        self.last_nu = self.last_S = None  # its innovation ν (A) and covariance S (A²)
        self.theta_e, self.omega_e = self.x[3], self.x[2]

    def _predict(self, ua: float, ub: float) -> list[list[float]]:
        """Advance self.x with u; return the Jacobian rows (F02, F03, F12, F13, E)."""
        ia, ib, w, th = self.x
        ts = self.ts
        if self.discretisation == "exact":
            a, b, E = self._a, self._b, self._E
            ejt = cmath.exp(1j * th)
            ewt = cmath.exp(1j * w * ts)
            den = a + 1j * w
            M = (ewt - E) / den
            f = -1j * b * w * ejt * M
            dM = (1j * ts * ewt * den - 1j * (ewt - E)) / (den * den)
            dfw = -1j * b * ejt * (M + w * dM)
            self.x = [
                E * ia + self._G * ua + f.real,
                E * ib + self._G * ub + f.imag,
                w,
                wrap_angle(th + w * ts),
            ]
            # ∂f/∂θ = j f
            return [E, -f.imag, dfw.real, f.real, dfw.imag]
        s, c = math.sin(th), math.cos(th)
        a, b = self._a, self._b
        E = 1.0 - a * ts
        self.x = [
            E * ia + ts * (b * w * s + ua * self._inv_l),
            E * ib + ts * (-b * w * c + ub * self._inv_l),
            w,
            wrap_angle(th + w * ts),
        ]
        # order: E, ∂i_α/∂θ, ∂i_α/∂ω, ∂i_β/∂θ, ∂i_β/∂ω
        return [E, ts * b * w * c, ts * b * s, ts * b * w * s, -ts * b * c]

    def step(
        self, i_ab: Sequence[float] | np.ndarray, u_ab_prev: Sequence[float] | np.ndarray
    ) -> tuple[float, float, int]:
        """Process one sample, as :meth:`mhe_qp.estimators.mhe.Estimator.step`.

        i_k (A), u_{k−1} (V) in; θ̂_e (rad), ω̂_e (rad/s) and the status out: 0 valid (also
        when the gate rejected the sample), 1 first sample after reset, −1 non-finite or
        implausible input.
        """
        ya, yb = float(i_ab[0]), float(i_ab[1])
        ua, ub = float(u_ab_prev[0]), float(u_ab_prev[1])
        if not (
            math.isfinite(ya) and math.isfinite(yb) and math.isfinite(ua) and math.isfinite(ub)
        ):
            return self.theta_e, self.omega_e, -1
        if max(abs(ya), abs(yb)) > self.i_max or max(abs(ua), abs(ub)) > self.u_max:
            return self.theta_e, self.omega_e, -1
        if self._first:
            self._first = False
            self.x[0], self.x[1] = ya, yb
            return self.theta_e, self.omega_e, 1
        x_old, P_old = self.x, self.P
        E, da_th, da_w, db_th, db_w = self._predict(ua, ub)
        ts = self.ts
        P = P_old
        # F = [[E,0,da_w,da_th],[0,E,db_w,db_th],[0,0,1,0],[0,0,ts,1]] on [ia, ib, w, th]
        r0, r1, r2, r3 = P
        FP0 = [E * r0[j] + da_w * r2[j] + da_th * r3[j] for j in range(4)]
        FP1 = [E * r1[j] + db_w * r2[j] + db_th * r3[j] for j in range(4)]
        FP2 = r2
        FP3 = [ts * r2[j] + r3[j] for j in range(4)]
        q = self.q_diag
        Pm = []
        for i, row in enumerate((FP0, FP1, FP2, FP3)):
            c0 = E * row[0] + da_w * row[2] + da_th * row[3]
            c1 = E * row[1] + db_w * row[2] + db_th * row[3]
            c2 = row[2]
            c3 = ts * row[2] + row[3]
            new = [c0, c1, c2, c3]
            new[i] += q[i]
            Pm.append(new)
        # update with H = [I₂ 0]
        r = self.r_var
        s00, s01, s11 = Pm[0][0] + r, 0.5 * (Pm[0][1] + Pm[1][0]), Pm[1][1] + r
        det = s00 * s11 - s01 * s01
        if not (det > 0.0 and math.isfinite(det)):
            self.x, self.P = x_old, P_old
            return self.theta_e, self.omega_e, -1
        i00, i01, i11 = s11 / det, -s01 / det, s00 / det
        K = [(row[0] * i00 + row[1] * i01, row[0] * i01 + row[1] * i11) for row in Pm]
        x = self.x
        na, nb = ya - x[0], yb - x[1]
        self.last_gated = False
        # the innovation's squared Mahalanobis distance (the gate's; the trust signal's NIS)
        d2 = i00 * na * na + 2.0 * i01 * na * nb + i11 * nb * nb
        self.last_d2 = d2
        self.last_nu, self.last_S = (na, nb), (s00, s01, s11)  # the trust signal's model test
        if self.gate is not None:
            if d2 > self.gate * self.gate and self._skips < self.gate_max_skips:
                # outlier: keep the prediction x_{k|k−1}, P_{k|k−1}
                self._skips += 1
                self.n_gated += 1
                self.last_gated = True
                self.P = [[0.5 * (Pm[i][j] + Pm[j][i]) for j in range(4)] for i in range(4)]
                self.theta_e, self.omega_e = self.x[3], self.x[2]
                return self.theta_e, self.omega_e, 0
            self._skips = 0
        self.x = [
            x[0] + K[0][0] * na + K[0][1] * nb,
            x[1] + K[1][0] * na + K[1][1] * nb,
            x[2] + K[2][0] * na + K[2][1] * nb,
            wrap_angle(x[3] + K[3][0] * na + K[3][1] * nb),
        ]
        # P = P⁻ − K H P⁻, symmetrised
        h0, h1 = Pm[0], Pm[1]
        Pn = [[Pm[i][j] - K[i][0] * h0[j] - K[i][1] * h1[j] for j in range(4)] for i in range(4)]
        for i in range(4):
            for j in range(i + 1, 4):
                v = 0.5 * (Pn[i][j] + Pn[j][i])
                Pn[i][j] = Pn[j][i] = v
        self.P = Pn
        self.theta_e, self.omega_e = self.x[3], self.x[2]
        return self.theta_e, self.omega_e, 0
