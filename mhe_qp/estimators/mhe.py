"""Streaming MHE: one call per control period, θ and ω out.

Timing (DESIGN §5): ``step`` is called at t_k with the current i_k sampled at t_k and the
average voltage u_{k−1} applied over [t_{k−1}, t_k). The estimator keeps the window
y_{k−N..k}, u_{k−N..k−1} (and u_{k−N−1} for the prior), and per step:

1. prior x̃_{k−N} = A_d(ω̂) x̂_{k−N−1|k−1} + B_d u_{k−N−1} (paper eq. 6);
2. QP of the window from the formulation's CasADi Function, solved by the chosen backend;
3. the newest state x̂_k = [i_α, i_β, φ1, φ2] and the angle of φ, ψ = atan2(φ2, φ1);
4. the branch: φ = ω (cos θ, sin θ) points at θ + π when ω < 0, so θ is ψ or ψ + π. θ is
   continuous (φ passes through zero at a reversal, and ψ jumps by π exactly when the
   branch changes), so the branch closest to the PLL's prediction is taken. A wrong branch
   (a start from an angle off by more than 90°) shows as a branch that disagrees with the
   sign of ω̂: when it does for ``sign_hold_s`` while |φ̂| and |ω̂| both exceed
   ``sign_band``, the branch flips (and the PLL angle with it). Near zero speed, where ψ is
   noise and ω̂ lags, nothing flips;
5. a type-2 PLL on θ_m gives the signed speed ω̂ (the rate of turn of either branch is the
   signed speed), natural frequency ``speed_bandwidth_hz``, damping 1;
6. θ̂ is the PLL's angle (``angle_output="pll"``, the default: the PLL filters the short
   window's noise, 7× lower steady-state θ error at N = 2) or the MHE's own θ_m
   (``angle_output="mhe"``, the paper's choice; the PLL's angle is still used while
   |φ̂| < ``sign_band``, where θ_m is noise), wrapped to (−π, π]; ω̂ goes into A_d of the
   next window.

Arrival cost (``arrival``): ``"fixed"`` (the default, the paper's) keeps the formulation's
weights; ``"kalman"`` (Rao, Rawlings & Lee 2001, the "EKF arrival cost") carries a covariance P
of x_{k−N} on the model linearised at ω̂ and, per step, writes W = r·P⁻¹ (symmetrised) as the
formulation's weight vector (``condensed-kf``, whose weights are a full 4×4 W), then updates P
for the next window: measurement update with y_{k−N} (C = [I₂ 0], variance r), time update
P ← A_d(ω̂) P A_d(ω̂)ᵀ + Q. P starts at ``p0_diag`` when the first window is full.

Status codes: 0 valid; > 0 while the window fills (the number of samples still missing);
−1 invalid input (non-finite, or beyond the plausibility bounds ``i_max``/``u_max``), the
state untouched and the last valid θ̂, ω̂ returned;
−2 the solver failed, the estimate is propagated by the model and the PLL.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Protocol, get_args, runtime_checkable

import numpy as np

from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.config import (
    DEFAULT_DISCRETISATION,
    DEFAULT_TS,
    ArrivalConfig,
    MheConfig,
    PllConfig,
)
from mhe_qp.estimators.formulation import (
    QpFormulation,
    built_or_build,
    check_horizon,
    check_positive,
)
from mhe_qp.model.angles import wrap_angle
from mhe_qp.model.bounds import plausible_limits
from mhe_qp.model.discrete import discretise
from mhe_qp.model.motor import MotorParams
from mhe_qp.solvers import SolverSettings, get_backend, solve

__all__ = [
    "ANGLE_OUTPUTS",
    "ARRIVALS",
    "DEFAULT_ANGLE_OUTPUT",
    "DEFAULT_ARRIVAL_P0_DIAG",
    "DEFAULT_ARRIVAL_Q_DIAG",
    "DEFAULT_ARRIVAL_R_VAR",
    "DEFAULT_SIGN_BAND",
    "DEFAULT_SIGN_HOLD_S",
    "DEFAULT_SPEED_BANDWIDTH_HZ",
    "DEFAULT_TYPE3_BANDWIDTH_HZ",
    "STATUS_INVALID_INPUT",
    "STATUS_SOLVER_FAILED",
    "Estimator",
    "MheEstimator",
    "wrap_angle",
]

# The defaults live in mhe_qp.estimators.config; these names are kept for the code that reads them.
_PLL, _ARRIVAL, _MHE = PllConfig(), ArrivalConfig(), MheConfig()
#: Default natural frequency of the speed PLL (Hz).
DEFAULT_SPEED_BANDWIDTH_HZ = _PLL.speed_bandwidth_hz
#: Default speed (electrical rad/s) above which |φ̂| and |ω̂| must both be for the sign of ω̂
#: to correct the angle branch.
DEFAULT_SIGN_BAND = _PLL.sign_band
#: Default time the branch must disagree with the sign of ω̂ before it flips (s).
DEFAULT_SIGN_HOLD_S = _PLL.sign_hold_s
#: Default source of θ̂: the PLL's angle, or the MHE's own ("mhe").
DEFAULT_ANGLE_OUTPUT = _PLL.angle_output
#: Default natural frequency of the type-3 tracking loop (Hz).
DEFAULT_TYPE3_BANDWIDTH_HZ = _PLL.type3_bandwidth_hz
ANGLE_OUTPUTS = get_args(PllConfig.model_fields["angle_output"].annotation)
#: Arrival-cost modes: the formulation's fixed weights, or the Kalman covariance recursion.
ARRIVALS = get_args(ArrivalConfig.model_fields["mode"].annotation)
#: Defaults of ``arrival="kalman"`` (see :class:`mhe_qp.estimators.config.ArrivalConfig`).
DEFAULT_ARRIVAL_Q_DIAG = _ARRIVAL.q_diag
DEFAULT_ARRIVAL_R_VAR = _ARRIVAL.r_var
DEFAULT_ARRIVAL_P0_DIAG = _ARRIVAL.p0_diag
STATUS_INVALID_INPUT = -1
STATUS_SOLVER_FAILED = -2

_TWO_PI = 2.0 * math.pi


@runtime_checkable
class Estimator(Protocol):
    """A streaming position/speed estimator (MHE, EKF, compiled C …)."""

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Forget the past; start from electrical angle θ0 (rad) and speed ω0 (rad/s)."""
        ...

    def step(self, i_ab: Sequence[float], u_ab_prev: Sequence[float]) -> tuple[float, float, int]:
        """Process one sample (every estimator's ``step`` takes and returns these).

        Parameters
        ----------
        i_ab : sequence of 2 floats
            Currents i_α, i_β sampled at t_k (A).
        u_ab_prev : sequence of 2 floats
            Average voltages u_α, u_β over [t_{k−1}, t_k) (V); ignored on the first call
            after :meth:`reset`.

        Returns
        -------
        theta_e : float
            Electrical angle estimate θ̂_k, wrapped to (−π, π] (rad).
        omega_e : float
            Electrical speed estimate ω̂_k (rad/s).
        status : int
            0 valid, > 0 while the estimator starts, < 0 a sample not used (each
            estimator's codes in its module docstring).
        """
        ...


class MheEstimator:
    """Moving horizon estimator of θ_e and ω_e running one window per sample.

    Parameters
    ----------
    formulation : QpFormulation or callable
        A built formulation, or a builder
        ``build(horizon, motor=, ts=, discretisation=, **weights)``
        such as ``formulations.condensed.build``.
    solver : str
        Registry name of the QP backend (``"condensed-chol"``, ``"kkt-ldl"``, ``"osqp"``, …).
    horizon : int
        N (used only when ``formulation`` is a builder).
    motor : MotorParams, optional
        Estimator model (default: the paper's motor).
    ts : float
        Sample time (s).
    weights : mapping, optional
        Keyword weights for the builder (e.g. ``{"eta_phi": 1e-4}``).
    discretisation : {"euler", "exact"}
        Model discretisation (used only with a builder).
    speed_bandwidth_hz : float
        Natural frequency of the speed PLL (Hz), damping 1.
    sign_band : float
        Speed (electrical rad/s) that |φ̂| and |ω̂| must both exceed for the sign of ω̂ to
        correct the angle branch θ ∈ {ψ, ψ + π}.
    sign_hold_s : float
        Time (s) the branch must disagree with the sign of ω̂ before it flips.
    angle_output : {"pll", "mhe", "type3"}
        θ̂ from the type-2 PLL (filtered), from the window's newest state (the paper's), or
        from a speed-scheduled type-3 tracking loop (no lag in an acceleration; ``type3_*``).
    settings : SolverSettings, optional
        Solver settings (default: high accuracy).
    arrival : {"fixed", "kalman"}
        Arrival cost: the formulation's fixed weights, or W = r·P⁻¹ from the Kalman
        covariance recursion (needs a formulation with a full W, ``condensed-kf``).
    q_diag : 4 floats
        ``arrival="kalman"``: process noise covariance per step, diag over
        [i_α, i_β, φ1, φ2] (A², A², (rad/s)², (rad/s)²), each ≥ 0.
    r_var : float
        ``arrival="kalman"``: current measurement variance (A²), > 0.
    p0_diag : 4 floats
        ``arrival="kalman"``: covariance of the first window's prior, same units as
        ``q_diag``, each > 0.
    i_max, u_max : float, optional
        Plausibility bounds of a sample: |i_α|, |i_β| > i_max (A) or |u_α|, |u_β| > u_max (V)
        is refused like a NaN (status −1); default :func:`mhe_qp.model.bounds.plausible_limits`
        of the motor.

    Raises
    ------
    InvalidParameterError
        On a bad horizon, bandwidth, arrival mode or covariance, ``arrival="kalman"`` with a
        formulation whose weights are not a full arrival matrix, or a formulation built for
        another T_s.
    SolverNotFoundError
        On an unknown solver.
    """

    def __init__(
        self,
        formulation: QpFormulation | Callable[..., QpFormulation],
        solver: str = "condensed-chol",
        horizon: int = _MHE.horizon,
        motor: MotorParams | None = None,
        ts: float = DEFAULT_TS,
        weights: Mapping[str, float] | None = None,
        discretisation: str = DEFAULT_DISCRETISATION,
        *,
        speed_bandwidth_hz: float = DEFAULT_SPEED_BANDWIDTH_HZ,
        sign_band: float = DEFAULT_SIGN_BAND,
        sign_hold_s: float = DEFAULT_SIGN_HOLD_S,
        angle_output: str = DEFAULT_ANGLE_OUTPUT,
        type3_bandwidth_hz: float = DEFAULT_TYPE3_BANDWIDTH_HZ,
        type3_full_speed: float = _PLL.type3_full_speed,
        type3_min_bandwidth_hz: float = _PLL.type3_min_bandwidth_hz,
        settings: SolverSettings | None = None,
        arrival: str = "fixed",
        q_diag: Sequence[float] = DEFAULT_ARRIVAL_Q_DIAG,
        r_var: float = DEFAULT_ARRIVAL_R_VAR,
        p0_diag: Sequence[float] = DEFAULT_ARRIVAL_P0_DIAG,
        i_max: float | None = None,
        u_max: float | None = None,
    ) -> None:
        form = built_or_build(
            formulation, QpFormulation, "formulation", horizon, motor, ts, discretisation,
            weights, check_horizon,
        )  # fmt: skip
        self.formulation = form
        self.motor = form.motor
        self.ts = form.ts
        self.horizon = form.horizon
        self.backend = get_backend(solver)
        self.settings = settings or SolverSettings()
        self._init_angle_output(
            speed_bandwidth_hz, sign_band, sign_hold_s, angle_output,
            (type3_bandwidth_hz, type3_full_speed, type3_min_bandwidth_hz),
        )  # fmt: skip
        self._check_layout()
        m = self.motor
        auto_i, auto_u = plausible_limits(m.R, m.psi_f, m.pole_pairs, m.rated_rpm)
        self.i_max = check_positive("i_max", auto_i if i_max is None else i_max)
        self.u_max = check_positive("u_max", auto_u if u_max is None else u_max)
        w = np.asarray(form.weights.to_vector(), dtype=float)
        self._p = np.concatenate([np.zeros(self._ix + 4), w])
        self._init_arrival(arrival, q_diag, r_var, p0_diag, w)
        self.reset()

    def _init_angle_output(
        self,
        speed_bandwidth_hz: float,
        sign_band: float,
        sign_hold_s: float,
        angle_output: str,
        type3: tuple[float, float, float],
    ) -> None:
        """Check and keep the PLL, branch and type-3 loop settings (see the class)."""
        self.speed_bandwidth_hz = check_positive("speed_bandwidth_hz", speed_bandwidth_hz)
        wn = _TWO_PI * self.speed_bandwidth_hz
        self._kp, self._ki = 2.0 * wn, wn * wn
        self.sign_band = check_positive("sign_band", sign_band)
        self.sign_hold_s = check_positive("sign_hold_s", sign_hold_s)
        self._sign_hold = max(1, round(self.sign_hold_s / self.ts))
        if angle_output not in ANGLE_OUTPUTS:
            raise InvalidParameterError(
                f"angle_output must be one of {', '.join(ANGLE_OUTPUTS)}, got {angle_output!r}"
            )
        self.angle_output = angle_output
        type3_bandwidth_hz, type3_full_speed, type3_min_bandwidth_hz = type3
        self.type3_bandwidth_hz = check_positive("type3_bandwidth_hz", type3_bandwidth_hz)
        self.type3_full_speed = check_positive("type3_full_speed", type3_full_speed)
        self.type3_min_bandwidth_hz = check_positive(
            "type3_min_bandwidth_hz", type3_min_bandwidth_hz
        )
        self._w3_max = _TWO_PI * self.type3_bandwidth_hz
        self._w3_min = min(_TWO_PI * self.type3_min_bandwidth_hz, self._w3_max)
        self._type3 = angle_output == "type3"

    def _check_layout(self) -> None:
        """Keep the offsets of the formulation's flat parameter vector; refuse another order."""
        form, N = self.formulation, self.horizon
        lay = form.layout  # QpFormulation.layout
        self._iy, self._iu, self._iw, self._ix = lay.y, lay.u, lay.omega, lay.x_prior
        if (lay.u - lay.y, lay.omega - lay.u, lay.x_prior - lay.omega, lay.w - lay.x_prior) != (
            2 * (N + 1),
            2 * N,
            1,
            4,
        ):
            raise InvalidParameterError(
                f"formulation {form.name!r}: parameter layout {lay} is not [y, u, ω, x_prior, w]"
            )

    def _init_arrival(
        self,
        arrival: str,
        q_diag: Sequence[float],
        r_var: float,
        p0_diag: Sequence[float],
        w: np.ndarray,
    ) -> None:
        """Check and keep the arrival-cost mode and its covariances (see the class)."""
        form = self.formulation
        if arrival not in ARRIVALS:
            raise InvalidParameterError(
                f"arrival must be one of {', '.join(ARRIVALS)}, got {arrival!r}"
            )
        self.arrival = arrival
        self.q_diag = _check_diag("q_diag", q_diag, allow_zero=True)
        self.p0_diag = _check_diag("p0_diag", p0_diag, allow_zero=False)
        self.r_var = check_positive("r_var", r_var)
        if arrival == "kalman" and not (form.full_arrival_matrix and w.shape == (10,)):
            raise InvalidParameterError(
                f"arrival='kalman' needs a formulation whose weights are a full 4×4 arrival "
                f"matrix W (e.g. 'condensed-kf'); {form.name!r} has "
                f"{type(form.weights).__name__}"
            )
        self._kalman = arrival == "kalman"
        self._Q = np.diag(self.q_diag)
        q, p0 = self.q_diag, self.p0_diag
        # rotation-invariant covariances keep P in the algebra of 2×2 blocks aI + bJ (J the
        # quarter turn): then P is a Hermitian 2×2 complex matrix and the recursion is scalar
        self._isotropic = q[0] == q[1] and q[2] == q[3] and p0[0] == p0[1] and p0[2] == p0[3]

    # ------------------------------------------------------------------ state
    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Forget the window; θ0 (rad) and ω0 (rad/s) are the state at the next sample."""
        self._p[: self._ix + 4] = 0.0
        self._u_old = np.zeros(2)  # u_{k−N−1}
        self._count = 0
        self._theta0, self._omega0 = float(theta0), float(omega0)
        self._x_first: np.ndarray | None = None
        self._theta_pll = wrap_angle(float(theta0))
        self._omega = float(omega0)
        self._accel = 0.0  # type-3 loop's acceleration (rad/s²)
        self._disagree = 0
        self.theta_e = wrap_angle(float(theta0))
        self.omega_e = float(omega0)
        self.x_k = np.array([0.0, 0.0, omega0 * math.cos(theta0), omega0 * math.sin(theta0)])
        self.last_solution = None
        # arrival covariance of x_{k−N}: dense (general) or blocks [[p, c], [c̄, s]] (isotropic)
        self._P = np.diag(self.p0_diag)
        self._pc = (self.p0_diag[0], 0j, self.p0_diag[2])

    def step(self, i_ab: Sequence[float], u_ab_prev: Sequence[float]) -> tuple[float, float, int]:
        """Process one sample: i_k (A), u_{k−1} (V) in; θ̂_e (rad), ω̂_e (rad/s), status out.

        As :meth:`Estimator.step`; the status codes are in the module docstring.
        """
        ia, ib = float(i_ab[0]), float(i_ab[1])
        ua, ub = float(u_ab_prev[0]), float(u_ab_prev[1])
        # "not <=" also refuses NaN; an absurd finite sample is treated like a NaN
        im, um = self.i_max, self.u_max
        if not (abs(ia) <= im and abs(ib) <= im and abs(ua) <= um and abs(ub) <= um):
            return self.theta_e, self.omega_e, STATUS_INVALID_INPUT
        N, p = self.horizon, self._p
        iy, iu, iw = self._iy, self._iu, self._iw
        first = self._count == 0
        if not first:
            # shift the voltage window; the oldest leaves as u_{k−N−1}
            self._u_old[:] = p[iu : iu + 2]
            p[iu : iw - 2] = p[iu + 2 : iw]
            p[iw - 2], p[iw - 1] = ua, ub
        # shift the current window
        p[iy : iu - 2] = p[iy + 2 : iu]
        p[iu - 2], p[iu - 1] = ia, ib
        self._count += 1
        if self._count <= N:
            if first:  # reset()'s θ0, ω0 are the state at this sample: nothing to advance
                self._y0 = (ia, ib)
            else:
                self._advance_pll(None)
            return self.theta_e, self.omega_e, N + 1 - self._count

        A_d, B_d = discretise(self.motor, self.ts, self._omega, self.formulation.discretisation)
        if self._x_first is None:  # first full window: prior from reset() and y_{k−N}
            th, w0 = self._theta0, self._omega0
            prior = np.array([self._y0[0], self._y0[1], w0 * math.cos(th), w0 * math.sin(th)])
        else:
            prior = A_d @ self._x_first + B_d @ self._u_old
        p[iw] = self._omega
        p[self._ix : self._ix + 4] = prior
        if self._kalman:
            self._arrival_weights(A_d)
        sol = solve(self.formulation.qp_from_vector(p), self.backend, self.settings)
        self.last_solution = sol
        if not sol.found or not np.all(np.isfinite(sol.x)):
            # propagate: prior becomes the first state, the newest state is predicted
            self._x_first = prior
            self.x_k = A_d @ self.x_k + B_d @ np.array([ua, ub])
            self._advance_pll(None)
            return self.theta_e, self.omega_e, STATUS_SOLVER_FAILED
        x_first, x_k = self.formulation.states_from_vector(sol.x, p)
        self._x_first = x_first
        self.x_k = x_k
        self._advance_pll(math.atan2(x_k[3], x_k[2]), math.hypot(x_k[2], x_k[3]))
        return self.theta_e, self.omega_e, 0

    @property
    def P(self) -> np.ndarray | None:
        """Arrival covariance of x_{k−N} of the next window, 4×4 (None with fixed weights).

        Units: A², A·rad/s, (rad/s)² by block (state [i_α, i_β, φ1, φ2]).
        """
        if not self._kalman:
            return None
        if not self._isotropic:
            return self._P.copy()
        p, c, s = self._pc
        C = np.array([[c.real, c.imag], [-c.imag, c.real]])
        return np.block([[p * np.eye(2), C], [C.T, s * np.eye(2)]])

    def _arrival_weights(self, A_d: np.ndarray) -> None:
        """Write W = r·P⁻¹ into the weight tail of p, then advance P to x_{k−N+1}."""
        if self._isotropic:
            self._arrival_weights_isotropic(A_d)
            return
        P, r = self._P, self.r_var
        self._p[self._ix + 4 :] = _upper_of_inverse(P, r)
        # measurement update with y_{k−N}: C = [I₂ 0], S = P[:2, :2] + r I₂
        s00, s01, s11 = P[0, 0] + r, P[0, 1], P[1, 1] + r
        det = s00 * s11 - s01 * s01
        Sinv = np.array([[s11, -s01], [-s01, s00]]) / det
        K = P[:, :2] @ Sinv
        P = P - K @ P[:2, :]
        # time update at ω̂, symmetrised
        P = A_d @ P @ A_d.T + self._Q
        self._P = 0.5 * (P + P.T)

    def _arrival_weights_isotropic(self, A_d: np.ndarray) -> None:
        """:meth:`_arrival_weights` in complex scalars (P = [[p, c], [c̄, s]], blocks aI + bJ).

        A 2×2 block [[a, b], [−b, a]] = aI + bJ is the complex number a + jb (transpose =
        conjugate). A_d = [[e, β], [0, ρ]] with e = A_d[0,0], β = A_d[0,2] + jA_d[0,3],
        ρ = A_d[2,2] + jA_d[2,3]; measurement update with S = (p + r) I₂, time update
        A P Aᵀ + Q; W = r P⁻¹ = r/(ps − |c|²) [[s, −c], [−c̄, p]].
        """
        p, c, s = self._pc
        r = self.r_var
        det = p * s - (c.real * c.real + c.imag * c.imag)
        g = r / det
        wc = -g * c
        w = self._p
        i0 = self._ix + 4
        # triu order: W00 W01 W02 W03 W11 W12 W13 W22 W23 W33
        w[i0 : i0 + 10] = (
            g * s,
            0.0,
            wc.real,
            wc.imag,
            g * s,
            -wc.imag,
            wc.real,
            g * p,
            0.0,
            g * p,
        )
        # measurement update with y_{k−N}
        f = r / (p + r)
        s -= (c.real * c.real + c.imag * c.imag) / (p + r)
        p *= f
        c *= f
        # time update at ω̂
        e = A_d[0, 0]
        beta = complex(A_d[0, 2], A_d[0, 3])
        rho = complex(A_d[2, 2], A_d[2, 3])
        bc = beta * c.conjugate()
        q = self.q_diag
        p_new = e * e * p + 2.0 * e * bc.real + s * (beta.real * beta.real + beta.imag * beta.imag)
        c_new = (e * c + beta * s) * rho.conjugate()
        s_new = s * (rho.real * rho.real + rho.imag * rho.imag)
        self._pc = (p_new + q[0], c_new, s_new + q[2])

    def _advance_pll(self, psi: float | None, phi_mag: float = 0.0) -> None:
        """Branch choice and type-2 PLL on θ (see the module docstring); None coasts."""
        ts, w, a = self.ts, self._omega, self._accel
        pred = self._theta_pll + ts * w
        if self._type3:
            pred += 0.5 * ts * ts * a
        if psi is None:
            self._theta_pll = wrap_angle(pred)
            if self._type3:
                self._omega = w + ts * a
            self.theta_e = self._theta_pll
            self.omega_e = self._omega
            return
        theta_m = psi
        e = wrap_angle(theta_m - pred)
        backwards = abs(e) > 0.5 * math.pi  # the branch closest to the prediction is ψ + π
        if backwards:
            theta_m = psi + math.pi
            e = wrap_angle(theta_m - pred)
        band = self.sign_band
        if phi_mag > band and abs(w) > band and backwards != (w < 0.0):
            self._disagree += 1
            if self._disagree >= self._sign_hold:  # wrong branch: flip it, PLL angle too
                theta_m += math.pi
                pred += math.pi
                e = wrap_angle(theta_m - pred)
                self._disagree = 0
        else:
            self._disagree = 0
        if self._type3:
            # (s + w3)³ with w3 scheduled by |φ̂|; no correction below the sign band
            if phi_mag > band:
                w3 = min(
                    max(self._w3_max * phi_mag / self.type3_full_speed, self._w3_min), self._w3_max
                )
            else:
                w3 = 0.0
            self._omega = w + ts * (a + 3.0 * w3 * w3 * e)
            self._accel = a + ts * w3 * w3 * w3 * e
            self._theta_pll = wrap_angle(pred + ts * 3.0 * w3 * e)
        else:
            self._omega = w + ts * self._ki * e
            self._theta_pll = wrap_angle(pred + ts * self._kp * e)
        if self.angle_output == "mhe" and phi_mag > band:
            self.theta_e = wrap_angle(theta_m)
        else:
            self.theta_e = self._theta_pll
        self.omega_e = self._omega


def _check_diag(name: str, values: Sequence[float], *, allow_zero: bool) -> tuple[float, ...]:
    """4 finite covariances (≥ 0, or > 0 unless ``allow_zero``), else InvalidParameterError."""
    try:
        v = tuple(float(x) for x in values)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"{name} must be 4 numbers, got {values!r}") from None
    ok = len(v) == 4 and all(math.isfinite(x) and (x >= 0.0 if allow_zero else x > 0.0) for x in v)
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise InvalidParameterError(f"{name} must be 4 finite numbers {bound}, got {values!r}")
    return v


_TRIU = np.triu_indices(4)


def _upper_of_inverse(P: np.ndarray, r: float) -> np.ndarray:
    """The 10 upper-triangular entries (``numpy.triu_indices(4)`` order) of r·P⁻¹, symmetrised."""
    W = r * np.linalg.inv(P)
    return (0.5 * (W + W.T))[_TRIU]
