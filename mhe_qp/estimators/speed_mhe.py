"""Speed-state MHE: the EKF's state [i_α, i_β, θ, ω], Gauss–Newton real-time iteration (DESIGN §7).

Model (supplied by a :class:`NonlinearModel`, e.g. ``formulations.nonlinear.build``):
x_{i+1} = f(x_i, u_i) + w_i, w_i ~ N(0, Q), y_i = C x_i + v_i, v_i ~ N(0, r I₂), C = [I₂ 0]
(the first two states are the measured currents). Window at sample k: states x_s … x_k,
s = k − N (once full), measurements y_s … y_k, voltages u_s … u_{k−1}. Cost

    J = ‖x_s − x̄_s‖²_{P̄⁻¹} + Σ_{i=s..k} ‖y_i − C x_i‖²_{R⁻¹} + Σ_{i=s..k−1} ‖w_i‖²_{Q⁻¹}

subject to x_{i+1} = f(x_i, u_i) + w_i. States with q = 0 get no noise variable (hard model).

Arrival cost: the *filtering prior*. An EKF on the same model runs N samples behind the
window: (x̄_s, P̄_s) is its prediction x_{s|s−1}, P_{s|s−1}, linearised along its own filtered
trajectory; when the window slides, the EKF takes y_s (measurement update) and u_s (time
update). With a linear model this MHE returns the Kalman filter's x̂_{k|k} at every N
(Rao, Rawlings & Lee 2001; tests/test_speed_mhe.py). The *smoothed* prior (the previous
window's x̂_{s|k−1}) is deliberately not offered: it counts y_s … y_{k−1} twice and on PMSM logs
started at θ0 = 0 it can lock onto ω̂ ≈ −0.6 ω.

Real-time iteration (Diehl et al.): per sample, one Gauss–Newton QP, the dynamics linearised
at the previous solution shifted by one sample (its last state pushed through f with u_{k−1});
``iterations=k`` relinearises k times per sample at the new iterate (a reference mode, k → ∞
is the exact NLP solution). What equals the EKF (tests/test_speed_mhe.py):

- N = 0: the window is x_k alone and the QP is exactly the EKF's measurement update;
- N = 1, one iteration: the window's one dynamics step is linearised at the previous window's
  newest state x̂_{k−1|k−1}, the EKF's own linearisation point, and the prior is the EKF's
  x_{k−1|k−2}; so every window is the EKF's linearised Kalman problem (Rao et al. on that
  affine model) and, by induction, x̂_k is the EKF's to rounding;
- N ≥ 2: stages are linearised at smoothed states x̂_{i|k−1} ≠ x̂_{i|i}, and the estimate
  differs from the EKF's by second-order terms (visibly only in transients at 10 kHz). A QP
  linearised at the EKF's filtered trajectory would return the EKF's x̂_{k|k} exactly.

The QP (decision z = [x_s … x_k; w_s … w_{k−1}], equality constraints for the linearised
dynamics, cost scaled by r so each current residual has unit weight) is a :class:`~mhe_qp.qp.Qp`
solved through the solver registry (default ``kkt-ldl``, a direct LDLᵀ of the KKT matrix).

θ is kept continuous inside the window and in the arrival EKF (one unwrapped track, rebased by
the same multiple of 2π when it leaves (−π, π] at the window start, so the prior keeps its
distance to the linearisation point even when an early correction exceeds π); θ̂ is returned
wrapped to (−π, π].

Flux sign. With a ψ_f state, (θ + π, −ψ_f) explains the same currents and torque as (θ, ψ_f):
the cost has a mirror minimum on the wrong rotor branch. When the newest state's ψ_f turns
negative the whole estimator (window, arrival EKF, gate covariance) is mapped to the mirror
(θ + π, −ψ_f), which leaves the cost unchanged (:attr:`SpeedStateMhe.n_flips` counts these).

Timing (DESIGN §5): ``step`` at t_k takes i_k and u_{k−1}. Sample 0 after :meth:`reset` sets the
measured states to y_0 (their covariance unchanged, as :class:`mhe_qp.estimators.ekf.Ekf` does);
the window
then grows from s = 1 until it holds N + 1 samples.

Status codes (as :class:`mhe_qp.estimators.mhe.MheEstimator`): 0 valid; > 0 while the window fills
(the number of samples still missing; the estimate is the shorter window's); −1 invalid input
(non-finite, or beyond ``i_max``/``u_max``), the state untouched and the last θ̂, ω̂ returned;
−2 the solver failed: the window's state is propagated by the model, the arrival EKF advances.
The trust signal (:mod:`mhe_qp.estimators.trust`, DESIGN §9) comes beside it:
:attr:`SpeedStateMhe.trust_status`, :attr:`~SpeedStateMhe.sigma_theta` and
:attr:`~SpeedStateMhe.sigma_omega` after each step (σ from the gate's head covariance, the
Kalman covariance of the newest state; without the gate the arrival EKF's, N samples older,
and no consistency test).

ψ_f release. The start-up hold of ψ_f (``psi_hold``) lasts at least ``psi_hold`` samples and
ends once the start-up transient is over (tracking for a trust window, the start's branch swing
over: the misfit flat over a block and ω̂ no longer moving, or an inconsistent misfit flat for
``psi_hold`` samples), not at low speed
(:meth:`~mhe_qp.estimators.trust.TrustMonitor.release_ok`): released while the fast states
still converge, ψ_f trades against ω along the back-EMF amplitude |ω|ψ_f and returns over
seconds; at standstill nothing informs it (mhe_qp/docs/robustness.md).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.config import DEFAULT_DISCRETISATION, DEFAULT_TS, MheConfig, NonlinearConfig
from mhe_qp.estimators.formulation import built_or_build, check_positive
from mhe_qp.estimators.speed_arrival import PSI_HOLD_SCALE, ArrivalUpdates
from mhe_qp.estimators.speed_options import SpeedOptions
from mhe_qp.estimators.speed_qp import NonlinearModel, QpLayout, model_dynamics, window_qp
from mhe_qp.estimators.trust import TrustMonitor, speed_trust_settings
from mhe_qp.model.angles import wrap_angle
from mhe_qp.model.bounds import plausible_limits
from mhe_qp.model.motor import MotorParams
from mhe_qp.solvers import SolverSettings, get_backend, solve

__all__ = [
    "PSI_HOLD_SCALE",
    "STATUS_INVALID_INPUT",
    "STATUS_SOLVER_FAILED",
    "NonlinearModel",
    "SpeedOptions",
    "SpeedStateMhe",
    "window_qp",
]

STATUS_INVALID_INPUT = -1
STATUS_SOLVER_FAILED = -2
_TWO_PI = 2.0 * math.pi

_MHE, _NL = MheConfig(), NonlinearConfig()  # the defaults live in mhe_qp.estimators.config


class SpeedStateMhe(ArrivalUpdates):
    """Speed-state MHE with the filtering arrival prior and real-time iteration.

    Parameters
    ----------
    model : NonlinearModel or callable
        A built model, or a builder ``build(horizon, motor=, ts=, discretisation=, **weights)``
        such as ``formulations.nonlinear.build``.
    horizon : int
        N ≥ 0 (used only with a builder; 0 is the EKF).
    motor : MotorParams, optional
        Estimator model (with a builder; default: the paper's motor).
    ts : float
        Sample time (s) (with a builder).
    weights : mapping, optional
        Keyword arguments of the builder (``q_diag``, ``r_var``, ``p0_diag``, ``flux_state``, …).
    discretisation : {"exact", "euler"}
        With a builder.
    solver : str
        Registry name of a backend for equality-constrained QPs (``"kkt-ldl"``, ``"kkt"``,
        ``"osqp"``, …).
    settings : SolverSettings, optional
        Solver settings (default: high accuracy, no time limit).
    i_max, u_max : float, optional
        Largest plausible |current| (A) and |voltage| (V) of one component; a sample beyond
        is refused (status −1). Default: :func:`mhe_qp.model.bounds.plausible_limits` of the motor
        (``motor`` here, or the model's ``motor`` attribute, or the paper's motor).
    nonlinear : NonlinearConfig, optional
        The ``[nonlinear]`` table, whole (the factory passes it): the options read here
        beyond the model's and :class:`SpeedOptions`; ``qp_max_iter`` sets the solver's
        iteration cap unless ``settings`` is given. Default: its defaults.
    options : SpeedOptions, optional
        The options below as one object (``[nonlinear]`` makes one:
        :func:`mhe_qp.estimators.factory.speed_options`); or give them as keywords
        (``**option_values``, checked by :class:`SpeedOptions`), not both.
    iterations : int
        Gauss–Newton iterations per sample: 1 is the RTI, more is a reference mode.
    gate : float or None
        Innovation gate, as :class:`mhe_qp.estimators.ekf.Ekf`'s: y_k is left out of every window
        (and
        of the arrival EKF) when the Mahalanobis distance of its innovation against the
        prediction x_{k|k−1} exceeds ``gate``; None = no gate.
    gate_max_skips : int
        Consecutive rejections after which the next sample is used anyway.
    psi_hold : int
        Samples after a :meth:`reset` during which the ψ_f state is held at its initial value
        (the model's ψ_f), 0 = none: after each solve ψ_f is set back, its covariance row
        cleared and its variance made :data:`PSI_HOLD_SCALE` × ``p0_psi``, so the start-up
        transient from a wrong θ0 (a θ + π, −ω branch the window believes) cannot drag ψ_f;
        the sample that releases it gives it the prior's variance ``p0_psi``. The hold lasts
        at least ``psi_hold`` samples, then until the trust signal says the start-up
        transient is over and the speed is not low
        (:meth:`~mhe_qp.estimators.trust.TrustMonitor.release_ok`).
        ψ_f changes with the magnet temperature, over minutes; learning it only once the
        angle has locked loses nothing. Needs the ψ_f state.
    mirror_start : int
        Samples after a :meth:`reset` during which a second estimator, started at the
        mirror (θ0 + π, −ω0), runs beside this one (0 = none). Each estimator sums its gate
        distances d² (each clipped at ``gate``²) from the reset; after ``mirror_start``
        samples (valid ones) the one with the smaller sum is kept (this one on a tie) and
        the other dropped. Until then θ̂, ω̂ are the (θ0, ω0) start's (following the better
        start so far made the output jump between the two and converge later). From standstill
        either start can settle into the mirror branch (θ + π, −ω, −T_L), which explains
        the same currents and torque until the rotor has turned; the branch that does not
        fit shows in the innovations. :attr:`mirror_kept` says which start was kept. Needs
        the gate.
    mirror_margin : float
        With ``mirror_start``: the pick is made as soon as one start's sum leads the other's
        by ``mirror_margin`` (0 = only after ``mirror_start`` samples). The sums are
        −2 log-likelihoods of the innovations, so this is Wald's sequential test between the
        two starts: a lead of 2 ln(1/α) leaves about α chance that the other start fits
        better (``nonlinear.mirror_margin`` = 23, α ≈ 10⁻⁵; the sums leave out the log det S
        terms and are clipped, so this is the test's scale, not an exact rate). A clipped
        outlier adds at most ``gate``² = 16 to one sum, so one glitch cannot make the pick.
        :attr:`picked_after` is the number of valid samples from the reset to the pick.
    startup : int
        Valid samples after a :meth:`reset` (sample 0 included) during which every stage of
        the window, the arrival EKF and the gate run on the model's ``startup_variant``: the
        speed a random walk of variance ``startup_q_omega`` and no torque coupling, the EKF's
        speed dynamics (0 = none). From a wrong θ0 the mechanical model ties the speed to a
        torque computed with the wrong angle, and a start settles into the mirror branch
        more often and more slowly than the random walk (on the battery's slow reversal the
        worst seed then converged at the pick, 40.5 ms after the reset, the EKF's at 16.7 ms).
        After those samples the window is linearised on the model itself. A :meth:`restart`
        lets a start-up in progress go on and does not begin one.
    startup_q_omega : float
        The start-up model's q_ω ((rad/s)² per step; with ``startup``).

    Raises
    ------
    InvalidParameterError
        On a bad iteration count, limits, or weights given with a built model.
    SolverNotFoundError
        On an unknown solver.
    """

    def __init__(
        self,
        model: NonlinearModel | Callable[..., NonlinearModel],
        horizon: int = _MHE.horizon,
        motor: MotorParams | None = None,
        ts: float = DEFAULT_TS,
        weights: Mapping[str, object] | None = None,
        discretisation: str = DEFAULT_DISCRETISATION,
        *,
        solver: str = "kkt-ldl",
        settings: SolverSettings | None = None,
        i_max: float | None = None,
        u_max: float | None = None,
        options: SpeedOptions | None = None,
        nonlinear: NonlinearConfig | None = None,
        **option_values: object,
    ) -> None:
        if options is None:
            options = SpeedOptions(**option_values)  # type: ignore[arg-type]
        elif option_values:
            raise InvalidParameterError(
                f"give options or {', '.join(option_values)}, not both (SpeedOptions holds all)"
            )
        mod = built_or_build(
            model, NonlinearModel, "model", horizon, motor, ts, discretisation, weights
        )
        self.model = mod
        self.horizon = int(mod.horizon)
        self.ts = float(mod.ts)
        options.check_model(bool(getattr(mod, "flux_state", False)) and mod.theta_index is not None)
        options, su = options.for_model(mod)
        #: the options after :meth:`SpeedOptions.for_model`; each also an attribute (``gate``, …)
        self.options = options
        for name, value in options.as_dict().items():
            setattr(self, name, value)
        #: the ``[nonlinear]`` table, whole: the options read here beyond the model's and
        #: :class:`SpeedOptions` (``qp_max_iter``)
        self.nonlinear = _NL if nonlinear is None else nonlinear
        self.backend = get_backend(solver)
        self.settings = settings or SolverSettings(max_iter=self.nonlinear.qp_max_iter)
        m = motor or getattr(mod, "motor", None) or MotorParams()
        i_lim, u_lim = plausible_limits(m.R, m.psi_f, m.pole_pairs, m.rated_rpm)
        self.i_max = check_positive("i_max", i_lim if i_max is None else i_max)
        self.u_max = check_positive("u_max", u_lim if u_max is None else u_max)
        self._init_model(mod, su)
        #: the trust signal (DESIGN §9), shared with the mirror start's twin
        self.trust = TrustMonitor(speed_trust_settings(mod, self.gate))
        self._layouts: dict[int, QpLayout] = {}
        self.reset()

    def _init_model(self, mod: NonlinearModel, su: NonlinearModel | None) -> None:
        """The model's dynamics, the start-up model's and the indices of the named states."""
        nx = self.nx = int(mod.nx)
        #: the dynamics of a sample: (model, Q, noisy states, their variances), the model's
        #: own and the start-up's (``startup``)
        self._base = model_dynamics(mod)
        self._su = None if su is None else model_dynamics(su)
        self._dyn, self._Q, self._noisy, self._q_noisy = self._base
        self._r = float(mod.r_var)
        self._ith = None if mod.theta_index is None else int(mod.theta_index)
        self._iom = int(mod.omega_index)
        #: index of ψ_f in the state (None: no flux state)
        self._ipsi = 4 if getattr(mod, "flux_state", False) and self._ith is not None else None
        #: the inverter model and the index of its V_err state (None: not estimated)
        self._inv = getattr(mod, "inverter", None)
        self._iv = getattr(mod, "v_err_index", None)
        self._eye = np.eye(nx)

    # ------------------------------------------------------------------ state
    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Forget the past; start from electrical angle θ0 (rad) and speed ω0 (rad/s).

        With ``mirror_start``, also the estimator started at (θ0 + π, −ω0) beside it.
        """
        self._reset_one(theta0, omega0)
        self.mirror_kept = False  # whether the mirror start was kept (mirror_start)
        self.picked_after = 0  # valid samples from the reset to the pick (0: none yet)
        self._twin: SpeedStateMhe | None = None
        self._pick_left = 0
        self.trust.reset()
        self.trust_status = self.trust.status
        self.sigma_theta = self.sigma_omega = math.nan
        if self.mirror_start:
            twin = copy.copy(self)  # the settings, model and QP layouts shared
            twin.mirror_start = 0
            twin._reset_one(float(theta0) + math.pi, -float(omega0))
            self._twin, self._pick_left = twin, self.mirror_start

    def _reset_one(self, theta0: float, omega0: float) -> None:
        """:meth:`reset` of this estimator alone."""
        x0 = np.asarray(self.model.initial_state(float(theta0), float(omega0)), dtype=float)
        if self._ith is not None:
            x0[self._ith] = wrap_angle(x0[self._ith])
        self._x_filt = x0  # arrival EKF: filtered state at s − 1 …
        self._P_filt = np.diag(np.asarray(self.model.p0_diag, dtype=float))
        self._x_bar: np.ndarray | None = None  # … and its prediction at s
        self._P_bar: np.ndarray | None = None
        self._Y = np.zeros((0, 2))  # y_s … y_k
        self._U = np.zeros((0, 2))  # u_s … u_{k−1}
        self._X: np.ndarray | None = None  # last solution x_s … x_k
        self._count = 0
        self.theta_e = math.nan if self._ith is None else float(x0[self._ith])
        self.omega_e = float(x0[self._iom])
        self.x_k = x0.copy()
        self.last_solution = None
        self._used = np.zeros(0, dtype=bool)  # which of y_s … y_k the gate let in
        self._P_head: np.ndarray | None = None  # covariance of x_k given y_s … y_k (gate)
        self._skips = 0
        self._d2: float | None = None  # the gate's d² of this sample (trust)
        self.n_gated = 0
        self.n_flips = 0  # (θ, ψ_f) → (θ + π, −ψ_f) corrections since the reset
        self._hold_left = self.psi_hold  # samples ψ_f is still held (psi_hold)
        self._score = 0.0  # Σ min(d², gate²) since the reset (mirror_start)
        self._startup_left = self.startup  # samples still on the start-up model

    def restart(self, theta0: float, omega0: float) -> None:
        """Start again after lost samples at θ0 (rad), ω0 (rad/s), keeping the motor's state.

        As :meth:`reset`, but the states beyond [i_α, i_β, θ, ω] (ψ_f, the load torque) keep
        their newest estimates, and the covariance is the newest estimate's (the gate's head
        covariance, else the arrival EKF's, which is older) plus one step of process noise,
        instead of ``p0_diag``: after a few lost samples the estimator still knows the motor,
        and θ0, ω0 (extrapolated from its last estimate) are nearly as good as that estimate.
        """
        if self._twin is not None:  # the pick is made now, on the scores so far
            self._pick()
        x = self.x_k.copy()
        head = self.gate is not None and self._P_head is not None
        # the process noise of the next sample's model (the start-up's while it goes on)
        Q = (self._su if self._startup_left > 0 else self._base)[1]
        P = (self._P_head if head else self._P_filt) + Q
        hold, startup = self._hold_left, self._startup_left
        self._reset_one(theta0, omega0)
        self._x_filt[4:] = x[4:]
        self._P_filt = P
        # a start-up hold or model goes on; a finished one is not started again
        self._hold_left, self._startup_left = hold, startup
        self.x_k = self._x_filt.copy()

    def _plausible(self, ia: float, ib: float, ua: float, ub: float) -> bool:
        if not all(map(math.isfinite, (ia, ib, ua, ub))):
            return False
        return max(abs(ia), abs(ib)) <= self.i_max and max(abs(ua), abs(ub)) <= self.u_max

    def _pick(self) -> None:
        """Keep the start with the smaller score (this one on a tie); drop the other."""
        twin, self._twin = self._twin, None
        after, self._pick_left = self.mirror_start - self._pick_left, 0
        if twin._score < self._score:
            mirror = self.mirror_start
            self.__dict__.update(twin.__dict__)  # its _twin None, _pick_left 0 (see reset)
            self.mirror_start, self.mirror_kept = mirror, True
        self.picked_after = after

    def step(self, i_ab: Sequence[float], u_ab_prev: Sequence[float]) -> tuple[float, float, int]:
        """Process one sample (both starts while ``mirror_start`` runs; see there).

        As :meth:`mhe_qp.estimators.mhe.Estimator.step`: i_k (A), u_{k−1} (V) in; θ̂_e (rad),
        ω̂_e (rad/s), status out; the status codes are in the module docstring.
        """
        out = self._step_one(i_ab, u_ab_prev)
        twin = self._twin
        if twin is None or out[2] == STATUS_INVALID_INPUT:
            return self._trusted(out)
        out_twin = twin._step_one(i_ab, u_ab_prev)
        self._pick_left -= 1
        lead = abs(twin._score - self._score)
        if self._pick_left == 0 or (self.mirror_margin and lead >= self.mirror_margin):
            self._pick()
            if self.mirror_kept:
                return self._trusted(out_twin)
        return self._trusted(out)

    def _trusted(self, out: tuple[float, float, int]) -> tuple[float, float, int]:
        """Update the trust signal with the sample ``out`` of the start kept (then ``out``)."""
        d2, self._d2 = self._d2, None
        pending = self._pick_left if self._twin is not None else 0
        self.trust_status = self.trust.update(d2, out[1], out[2], pending)
        if out[2] != STATUS_INVALID_INPUT:
            P = self._P_head if self._P_head is not None else self._P_filt
            if self._ith is not None:
                self.sigma_theta = math.sqrt(max(float(P[self._ith, self._ith]), 0.0))
            self.sigma_omega = math.sqrt(max(float(P[self._iom, self._iom]), 0.0))
        return out

    def _step_one(
        self, i_ab: Sequence[float], u_ab_prev: Sequence[float]
    ) -> tuple[float, float, int]:
        """:meth:`step` of this estimator alone."""
        ia, ib = float(i_ab[0]), float(i_ab[1])
        ua, ub = float(u_ab_prev[0]), float(u_ab_prev[1])
        if not self._plausible(ia, ib, ua, ub):
            return self.theta_e, self.omega_e, STATUS_INVALID_INPUT
        y, u = np.array([ia, ib]), np.array([ua, ub])
        if self._startup_left > 0:  # this sample on the start-up model (startup)
            self._startup_left -= 1
            self._dyn, self._Q, self._noisy, self._q_noisy = self._su
        elif self._dyn is not self._base[0]:
            self._dyn, self._Q, self._noisy, self._q_noisy = self._base
        N = self.horizon
        self._count += 1
        if self._count == 1:
            # as the EKF: the measured states are taken from y_0, their covariance kept
            self._x_filt = self._x_filt.copy()
            self._x_filt[:2] = y
            self.x_k = self._x_filt.copy()
            return self.theta_e, self.omega_e, N + 1
        if self._x_bar is None:  # sample 1: the window starts here
            self._predict_arrival(u)
            self._Y, self._U = y[None, :], np.zeros((0, 2))
            X_lin = self._x_bar[None, :].copy()
            P_pred = self._P_bar
        else:
            F_ext, A_ext = self._dyn.step(self._X[-1:], u[None, :])
            X_lin = np.vstack([self._X, F_ext])
            if self.gate is not None:
                P_pred = A_ext[0] @ self._P_head @ A_ext[0].T + self._Q
            self._Y = np.vstack([self._Y, y])
            self._U = np.vstack([self._U, u])
        used = True if self.gate is None else self._gate(y, X_lin[-1], P_pred)
        self._used = np.append(self._used, used)
        if self._Y.shape[0] > N + 1:  # slide: the arrival EKF takes y_s and u_s
            self._update_arrival(self._Y[0], bool(self._used[0]))
            self._predict_arrival(self._U[0])
            if self._iv is not None:
                self._excite_arrival(self._Y[0], self._Y[1])
            self._Y, self._U, X_lin = self._Y[1:], self._U[1:], X_lin[1:]
            self._used = self._used[1:]
        ith = self._ith
        if ith is not None:
            # θ continuous in the window and in the arrival EKF (one unwrapped track), rebased
            # together by the same multiple of 2π when the window start leaves (−π, π]: the
            # prior keeps its own distance to the linearisation point, which early in a start
            # from a wrong θ0 can exceed π (wrapping it there would change the answer)
            shift = _TWO_PI * round(X_lin[0, ith] / _TWO_PI)
            if shift:
                X_lin[:, ith] -= shift
                self._x_bar[ith] -= shift
                self._x_filt[ith] -= shift
        x_bar = self._x_bar.copy()
        X, ok = self._gauss_newton(x_bar, X_lin)
        missing = N + 1 - self._Y.shape[0]
        if not ok:
            X = X_lin  # the prediction
        self._X = X
        if self._ipsi is not None and X[-1, self._ipsi] < 0.0:
            self._flip()
            X = self._X
        if self._hold_left > 0:
            self._hold_psi()
            X = self._X
        self.x_k = X[-1].copy()
        th = math.nan if ith is None else float(X[-1, ith])
        self.theta_e = wrap_angle(th) if math.isfinite(th) else math.nan  # as the C's
        self.omega_e = float(X[-1, self._iom])
        if not ok:
            return self.theta_e, self.omega_e, STATUS_SOLVER_FAILED
        return self.theta_e, self.omega_e, missing

    def _gauss_newton(self, x_bar: np.ndarray, X_lin: np.ndarray) -> tuple[np.ndarray, bool]:
        """``iterations`` Gauss–Newton QPs from X_lin; (solution, solved)."""
        n = X_lin.shape[0] - 1
        key = (n, self._noisy.tobytes())
        layout = self._layouts.get(key)
        if layout is None:
            layout = self._layouts[key] = QpLayout(n, self.nx, self._noisy)
        nx = self.nx
        X = X_lin
        for _ in range(self.iterations):
            if n:
                F, A = self._dyn.step(X[:n], self._U)
            else:
                F, A = np.zeros((0, nx)), np.zeros((0, nx, nx))
            qp = window_qp(
                layout, x_bar, self._P_bar, self._Y, X, F, A, self._r, self._q_noisy, self._used
            )
            sol = solve(qp, self.backend, self.settings)
            self.last_solution = sol
            if not sol.found or not np.all(np.isfinite(sol.x)):
                return X_lin, False
            X = sol.x[: (n + 1) * nx].reshape(n + 1, nx)
        return X, True
