"""The closed-loop sensorless drive of the paper's Fig. 2, simulated sample by sample.

Per control period, at t_k (DESIGN §5):

1. the ADC samples i_k (noise, optional quantisation);
2. every estimator gets (i_k, u_{k−1}), u_{k−1} being the voltage *commanded* over
   [t_{k−1}, t_k) (the controller does not measure the inverter's dead-time error);
3. the closing estimator's θ̂_k, ω̂_k (or the true angle and speed) feed the speed PI
   (mechanical speed, first-order filtered) and the current controller (dq PI with
   decoupling, or FCS-MPC), or, before the switch, the open-loop V/f generator;
4. with the computational delay (default) the new command is applied over
   [t_{k+1}, t_{k+2}) and the previous one over [t_k, t_{k+1}); without it, at once;
5. the inverter average model turns the command into the applied voltage and the plant
   advances T_s under it and the load torque.

Start-up: open-loop V/f ramps the frequency at ``vf_accel_rpm_per_s`` toward the speed
reference; when it reaches ``switch_rpm`` and the closing estimator reports a valid
estimate, the loop closes without a bump: the current-PI integrators are preset to the
last V/f voltage, the speed-PI integrator to the measured i_q in the estimated frame, and
i_d ramps from its measured value to 0 over ``id_ramp_s``.

Loss of control: from 0.1 s after the switch, if |θ̂ − θ| > ``loss_theta_deg`` (closing estimator) or
the speed error exceeds ``loss_speed_frac`` of the reference (and 30 rpm) for
``loss_time_s`` (a leaky count: each good sample cancels four bad ones, so a drive that
oscillates through the thresholds is caught too), the run stops and reports when.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace

import numpy as np

from mhe_qp.drive.control import CurrentPi, FcsMpc, SpeedPi, VfStartup
from mhe_qp.drive.plant import INTEGRATORS, Adc, Inverter, Pmsm
from mhe_qp.errors import InvalidParameterError
from mhe_qp.motor import MotorParams

__all__ = [
    "CURRENT_CONTROLLERS",
    "TRUE_ANGLE",
    "DriveConfig",
    "DriveResult",
    "EstimatorTrace",
    "model_with_mismatch",
    "simulate_drive",
]

#: Name of the pseudo-estimator "true angle and speed" (an encoder).
TRUE_ANGLE = "true"
#: Current controllers.
CURRENT_CONTROLLERS: tuple[str, ...] = ("pi", "mpc")

_TWO_PI = 2.0 * math.pi
_RPM = 60.0 / _TWO_PI  # (rad/s mechanical) → rpm


@dataclass(frozen=True)
class DriveConfig:
    """Everything about one simulated drive run except the estimators.

    Parameters
    ----------
    motor : MotorParams
        The simulated (true) motor.
    ts : float
        Control period T_s (s).
    duration : float
        Simulated time (s).
    speed_profile : sequence of (t, rpm)
        Mechanical speed reference, linear between points (a step is two points at one t),
        held before the first and after the last.
    load_profile : sequence of (t, N·m)
        Load torque, same interpolation.
    speed_ramp_rpm_per_s : float
        Rate limit of the closed-loop speed reference (rpm/s), 0 = none.
    current_controller : {"pi", "mpc"}
        dq PI + SVPWM, or FCS-MPC.
    mpc_mode : {"one", "two"}
        One vector per period or two vectors with optimal duty.
    current_bandwidth_hz, speed_bandwidth_hz : float
        Loop bandwidths the PI gains are computed for (Hz).
    i_max : float
        Current limit (A).
    speed_filter_hz : float
        Cut-off of the first-order filter on the speed feedback (Hz).
    v_dc : float
        DC-link voltage (V).
    dead_time : float
        Inverter dead time (s).
    delay : bool
        One-sample computational delay.
    noise_std : float
        Current measurement noise, standard deviation (A).
    adc_lsb : float
        Current quantisation step (A), 0 = none.
    seed : int
        Seed of the measurement noise.
    integrator : {"exact", "rk4"}
        Plant integration (see :class:`~mhe_qp.drive.plant.Pmsm`).
    substeps : int
        RK4 sub-steps per period.
    friction : float
        Viscous friction (N·m·s/rad).
    theta0 : float
        Initial rotor electrical angle (rad).
    startup : {"vf", "none"}
        Open-loop V/f start-up, or closed loop from t = 0.
    vf_boost_v : float
        V/f voltage at zero frequency (V).
    vf_ratio : float or None
        V/f ratio (V·s/rad electrical); None = ψ_f of the controller model.
    vf_accel_rpm_per_s : float
        V/f frequency ramp (rpm/s).
    switch_rpm : float
        Speed at which the loop closes (rpm).
    id_ramp_s : float
        Time for i_d to ramp to 0 after the switch (s).
    model : MotorParams or None
        Controller's motor model (decoupling, MPC prediction, V/f); None = the true motor.
    loss_theta_deg, loss_speed_frac, loss_time_s : float
        Loss-of-control criteria (see the module docstring).
    """

    motor: MotorParams = field(default_factory=MotorParams)
    ts: float = 1e-4
    duration: float = 1.0
    speed_profile: tuple[tuple[float, float], ...] = ((0.0, 1000.0),)
    load_profile: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
    speed_ramp_rpm_per_s: float = 0.0
    current_controller: str = "pi"
    mpc_mode: str = "two"
    current_bandwidth_hz: float = 300.0
    speed_bandwidth_hz: float = 15.0
    i_max: float = 10.0
    speed_filter_hz: float = 300.0
    v_dc: float = 300.0
    dead_time: float = 0.0
    delay: bool = True
    noise_std: float = 0.01
    adc_lsb: float = 0.0
    seed: int = 0
    integrator: str = "exact"
    substeps: int = 10
    friction: float = 0.0
    theta0: float = 0.0
    startup: str = "vf"
    vf_boost_v: float = 2.0
    vf_ratio: float | None = None
    vf_accel_rpm_per_s: float = 2000.0
    switch_rpm: float = 300.0
    id_ramp_s: float = 0.02
    model: MotorParams | None = None
    loss_theta_deg: float = 90.0
    loss_speed_frac: float = 0.5
    loss_time_s: float = 0.05

    def __post_init__(self) -> None:
        if not (self.ts > 0 and math.isfinite(self.ts)):
            raise InvalidParameterError(f"ts must be positive (s), got {self.ts}")
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise InvalidParameterError(f"duration must be positive (s), got {self.duration}")
        if self.current_controller not in CURRENT_CONTROLLERS:
            raise InvalidParameterError(
                f"unknown current controller {self.current_controller!r}; "
                f"choose one of {', '.join(CURRENT_CONTROLLERS)}"
            )
        if self.mpc_mode not in ("one", "two"):
            raise InvalidParameterError(f"mpc_mode must be 'one' or 'two', got {self.mpc_mode!r}")
        if self.startup not in ("vf", "none"):
            raise InvalidParameterError(f"startup must be 'vf' or 'none', got {self.startup!r}")
        if self.integrator not in INTEGRATORS:
            raise InvalidParameterError(
                f"unknown plant integrator {self.integrator!r}; choose one of "
                f"{', '.join(INTEGRATORS)}"
            )
        for name in ("speed_profile", "load_profile"):
            prof = getattr(self, name)
            try:
                pts = tuple((float(t), float(v)) for t, v in prof)
            except (TypeError, ValueError):
                raise InvalidParameterError(
                    f"{name} must be a list of (t, value) pairs, got {prof!r}"
                ) from None
            if not pts:
                raise InvalidParameterError(f"{name} must have at least one (t, value) point")
            if any(b[0] < a[0] for a, b in itertools.pairwise(pts)):
                raise InvalidParameterError(f"{name} times must be non-decreasing, got {pts}")
            object.__setattr__(self, name, pts)
        for name in (
            "current_bandwidth_hz",
            "speed_bandwidth_hz",
            "i_max",
            "speed_filter_hz",
            "v_dc",
            "vf_accel_rpm_per_s",
            "id_ramp_s",
            "loss_time_s",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidParameterError(f"{name} must be a positive number, got {v!r}")

    @property
    def n_samples(self) -> int:
        """Number of control periods simulated."""
        return round(self.duration / self.ts)

    @property
    def controller_model(self) -> MotorParams:
        """The controller's motor model."""
        return self.model or self.motor


def model_with_mismatch(motor: MotorParams, r: float = 1.0, l: float = 1.0, psi_f: float = 1.0):
    """The motor with R, L, ψ_f multiplied by the given factors (an estimator's model error)."""
    return replace(motor, R=motor.R * r, L=motor.L * l, psi_f=motor.psi_f * psi_f)


def profile_samples(points: Sequence[tuple[float, float]], t: np.ndarray) -> np.ndarray:
    """Piecewise-linear profile at times t (s).

    Linear between points, held before the first and after the last; two points at the same
    time make a step, the second value holding from that time on.
    """
    tp = np.array([q[0] for q in points], dtype=float)
    vp = np.array([q[1] for q in points], dtype=float)
    idx = np.searchsorted(tp, t, side="right")
    i0 = np.clip(idx - 1, 0, tp.size - 1)
    i1 = np.clip(idx, 0, tp.size - 1)
    span = tp[i1] - tp[i0]
    frac = np.where(span > 0, (t - tp[i0]) / np.where(span > 0, span, 1.0), 0.0)
    return vp[i0] + frac * (vp[i1] - vp[i0])


@dataclass
class EstimatorTrace:
    """One estimator's outputs over a run (n samples).

    Attributes
    ----------
    theta : ndarray
        θ̂_k (rad, electrical).
    omega : ndarray
        ω̂_k (rad/s, electrical).
    status : ndarray of int
        Status returned at each sample.
    step_ns : ndarray of int
        Wall time of each ``step`` call (ns).
    """

    theta: np.ndarray
    omega: np.ndarray
    status: np.ndarray
    step_ns: np.ndarray


@dataclass
class DriveResult:
    """Traces of one closed-loop run.

    Attributes
    ----------
    config : DriveConfig
    closing : str
        Estimator that closed the loop (or ``"true"``).
    t : ndarray
        Sample times t_k (s).
    theta, omega : ndarray
        True electrical angle (rad, wrapped) and speed (rad/s) at t_k.
    rpm, rpm_ref : ndarray
        True mechanical speed and the speed reference actually used (rpm).
    i_ab, i_meas : ndarray (n, 2)
        True and measured currents (A).
    i_dq : ndarray (n, 2)
        True currents in the true rotor frame (A).
    u_ab : ndarray (n, 2)
        Commanded voltage applied over [t_k, t_{k+1}) (V).
    torque, load : ndarray
        Electromagnetic and load torque (N·m).
    estimates : dict of EstimatorTrace
        By estimator name.
    switch_time : float or None
        When the loop closed (s); None if it never did.
    lost_time : float or None
        When loss of control was detected (s); the traces end there.
    wall_s : float
        Wall time of the run (s).
    """

    config: DriveConfig
    closing: str
    t: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    rpm: np.ndarray
    rpm_ref: np.ndarray
    i_ab: np.ndarray
    i_meas: np.ndarray
    i_dq: np.ndarray
    u_ab: np.ndarray
    torque: np.ndarray
    load: np.ndarray
    estimates: dict[str, EstimatorTrace]
    switch_time: float | None
    lost_time: float | None
    wall_s: float

    @property
    def lost_control(self) -> bool:
        """Whether the run ended on a loss of control."""
        return self.lost_time is not None

    def real_time_factor(self) -> float:
        """Wall time per simulated time (-)."""
        return self.wall_s / max(self.t.size * self.config.ts, 1e-12)


def simulate_drive(
    config: DriveConfig,
    estimators: Mapping[str, object] | None = None,
    closing: str = TRUE_ANGLE,
    *,
    progress: Callable[[float], None] | None = None,
) -> DriveResult:
    """Run the closed-loop drive.

    Parameters
    ----------
    config : DriveConfig
        Drive, references and options.
    estimators : mapping of name → Estimator
        Streaming estimators (``reset``/``step``, see :class:`mhe_qp.estimator.Estimator`);
        all run on the same measurements, each is reset to θ0 = 0, ω0 = 0 at t = 0.
    closing : str
        Name of the estimator that closes the loop, or ``"true"`` for the true angle and speed.
    progress : callable, optional
        Called with the completed fraction (0 … 1) every 500 samples.

    Returns
    -------
    DriveResult

    Raises
    ------
    InvalidParameterError
        If ``closing`` names no estimator.
    """
    ests = dict(estimators or {})
    if closing != TRUE_ANGLE and closing not in ests:
        raise InvalidParameterError(
            f"closing estimator {closing!r} is not among the estimators "
            f"({', '.join(ests) or 'none'}) nor {TRUE_ANGLE!r}"
        )
    cfg = config
    ts, n = cfg.ts, cfg.n_samples
    motor, model = cfg.motor, cfg.controller_model
    p = motor.pole_pairs
    plant = Pmsm(motor, ts, integrator=cfg.integrator, substeps=cfg.substeps, friction=cfg.friction)
    plant.reset(theta=cfg.theta0)
    inv = Inverter(cfg.v_dc, ts, cfg.dead_time)
    u_max = inv.u_max
    adc = Adc(cfg.noise_std, cfg.adc_lsb, n, cfg.seed)
    speed_pi = SpeedPi.tuned(model, ts, cfg.speed_bandwidth_hz, cfg.i_max)
    cur_pi = CurrentPi.tuned(model, ts, cfg.current_bandwidth_hz, u_max, cfg.delay)
    mpc = (
        FcsMpc(model, ts, cfg.v_dc, cfg.mpc_mode, cfg.delay)
        if cfg.current_controller == "mpc"
        else None
    )
    vf = VfStartup(model, ts, cfg.vf_boost_v, cfg.vf_ratio)
    t_arr = np.arange(n) * ts
    w_prof = (profile_samples(cfg.speed_profile, t_arr) / _RPM).tolist()  # mech rad/s
    load = profile_samples(cfg.load_profile, t_arr).tolist()
    for e in ests.values():
        e.reset(0.0, 0.0)
    names = list(ests)
    steps = [ests[nm].step for nm in names]
    n_est = len(names)
    log_th = [[] for _ in names]
    log_w = [[] for _ in names]
    log_st = [[] for _ in names]
    log_ns = [[] for _ in names]
    ci = names.index(closing) if closing != TRUE_ANGLE else -1

    L_theta, L_omega, L_ia, L_ib, L_ma, L_mb = [], [], [], [], [], []
    L_ua, L_ub, L_ref, L_te = [], [], [], []
    alpha = 1.0 - math.exp(-_TWO_PI * cfg.speed_filter_hz * ts)
    ramp = cfg.speed_ramp_rpm_per_s / _RPM * ts
    vf_step = cfg.vf_accel_rpm_per_s / _RPM * ts
    w_switch = cfg.switch_rpm / _RPM
    closed = cfg.startup == "none"
    switch_time = 0.0 if closed else None
    w_vf = 0.0  # V/f frequency, mechanical rad/s
    w_ref = w_prof[0] if closed else 0.0  # rate-limited reference actually used
    w_fb = 0.0
    id_ref0, id_ramp_n, id_count = 0.0, max(1, round(cfg.id_ramp_s / ts)), 0
    u_last_a = u_last_b = 0.0  # command applied over [t_{k−1}, t_k)
    u_pend_a = u_pend_b = 0.0  # command computed at t_{k−1}, for [t_k, t_{k+1})
    lost_n, lost_time = round(cfg.loss_time_s / ts), None
    bad = 0
    loss_th = math.radians(cfg.loss_theta_deg)
    frac = cfg.loss_speed_frac
    min_err = 30.0 / _RPM
    delay, is_mpc = cfg.delay, mpc is not None
    perf = time.perf_counter_ns
    t_wall = time.perf_counter()
    th_c = w_c = 0.0
    k = 0
    for k in range(n):
        th_true, w_true = plant.theta, plant.omega
        ia_t, ib_t = plant.i_a, plant.i_b
        ia, ib = adc.measure(k, ia_t, ib_t)
        meas, u_prev = (ia, ib), (u_last_a, u_last_b)
        for j in range(n_est):
            t0 = perf()
            th, w, st = steps[j](meas, u_prev)
            log_ns[j].append(perf() - t0)
            log_th[j].append(th)
            log_w[j].append(w)
            log_st[j].append(st)
            if j == ci:
                th_c, w_c, st_c = th, w, st
        if ci < 0:
            th_c, w_c, st_c = th_true, w_true, 0
        w_target = w_prof[k]
        if not closed:
            # open-loop V/f toward the reference; close once fast enough and estimating
            d = w_target - w_vf
            w_vf += max(-vf_step, min(vf_step, d))
            ua, ub = vf.step(w_vf * p)
            L_ref.append(w_vf)
            if abs(w_vf) >= w_switch and st_c == 0:
                # bumpless: this sample keeps the V/f command, the controllers start from it
                closed, switch_time = True, k * ts
                c, s = math.cos(th_c), math.sin(th_c)
                id_ref0 = c * ia + s * ib
                speed_pi.preset(-s * ia + c * ib)
                cur_pi.preset(ua, ub, ia, ib, th_c, w_c)
                w_ref = w_vf
                w_fb = w_c / p if ci >= 0 else w_true / p
        else:
            if ramp > 0.0:
                d = w_target - w_ref
                w_ref += max(-ramp, min(ramp, d))
            else:
                w_ref = w_target
            w_fb += alpha * ((w_c if ci >= 0 else w_true) / p - w_fb)
            iq_ref = speed_pi.step(w_ref, w_fb)
            if id_count < id_ramp_n:
                id_count += 1
                id_ref = id_ref0 * (1.0 - id_count / id_ramp_n)
            else:
                id_ref = 0.0
            if is_mpc:
                ua, ub = mpc.step(id_ref, iq_ref, ia, ib, th_c, w_c, (u_pend_a, u_pend_b))
            else:
                ua, ub = cur_pi.step(id_ref, iq_ref, ia, ib, th_c, w_c)
            L_ref.append(w_ref)
            # loss of control: speed far off the reference, or the closing angle far off
            err_w = abs(w_true / p - w_ref)
            lost_now = err_w > frac * abs(w_ref) and err_w > min_err
            if ci >= 0 and abs(math.remainder(th_c - th_true, _TWO_PI)) > loss_th:
                lost_now = True
            # leaky count: a violently oscillating drive crosses the thresholds now and
            # then; each good sample only cancels 4 bad ones
            if k * ts < switch_time + 0.1:  # grace period for the first transient
                lost_now = False
            bad = bad + 1 if lost_now else max(0, bad - 4)
        if delay:
            ua_apply, ub_apply = u_pend_a, u_pend_b
            u_pend_a, u_pend_b = ua, ub
        else:
            ua_apply, ub_apply = ua, ub
        va, vb = inv.apply(ua_apply, ub_apply, ia_t, ib_t)
        L_theta.append(th_true)
        L_omega.append(w_true)
        L_ia.append(ia_t)
        L_ib.append(ib_t)
        L_ma.append(ia)
        L_mb.append(ib)
        L_ua.append(ua_apply)
        L_ub.append(ub_apply)
        L_te.append(plant.torque())
        plant.step(va, vb, load[k])
        u_last_a, u_last_b = ua_apply, ub_apply
        if progress is not None and k % 500 == 0:
            progress(k / n)
        if bad >= lost_n:
            lost_time = k * ts
            break
    wall = time.perf_counter() - t_wall
    m = len(L_theta)
    if progress is not None:
        progress(1.0)
    theta = np.array(L_theta)
    i_ab = np.column_stack([L_ia, L_ib])
    c, s = np.cos(theta), np.sin(theta)
    i_dq = np.column_stack([c * i_ab[:, 0] + s * i_ab[:, 1], -s * i_ab[:, 0] + c * i_ab[:, 1]])
    est = {
        nm: EstimatorTrace(
            np.array(log_th[j][:m]),
            np.array(log_w[j][:m]),
            np.array(log_st[j][:m], dtype=np.int64),
            np.array(log_ns[j][:m], dtype=np.int64),
        )
        for j, nm in enumerate(names)
    }
    return DriveResult(
        config=cfg,
        closing=closing,
        t=t_arr[:m],
        theta=theta,
        omega=np.array(L_omega),
        rpm=np.array(L_omega) / p * _RPM,
        rpm_ref=np.array(L_ref) * _RPM,
        i_ab=i_ab,
        i_meas=np.column_stack([L_ma, L_mb]),
        i_dq=i_dq,
        u_ab=np.column_stack([L_ua, L_ub]),
        torque=np.array(L_te),
        load=np.array(load[:m]),
        estimates=est,
        switch_time=switch_time,
        lost_time=lost_time,
        wall_s=wall,
    )


def config_fields() -> list[str]:
    """Names of the :class:`DriveConfig` fields (what a scenario's ``[drive]`` table may set)."""
    return [f.name for f in fields(DriveConfig)]
