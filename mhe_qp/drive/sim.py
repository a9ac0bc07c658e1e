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

The configuration lives in :mod:`mhe_qp.drive.drive_config` and the recorded traces in
:mod:`mhe_qp.drive.drive_result`; both are re-exported here.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping

import numpy as np

from mhe_qp.drive.control import CurrentPi, FcsMpc, SpeedPi, VfStartup
from mhe_qp.drive.drive_config import (
    CURRENT_CONTROLLERS,
    TRUE_ANGLE,
    DriveConfig,
    config_fields,
    model_with_mismatch,
    profile_samples,
)
from mhe_qp.drive.drive_result import DriveResult, EstimatorTrace, Recorder
from mhe_qp.drive.plant import Adc, Inverter, Pmsm
from mhe_qp.errors import InvalidParameterError
from mhe_qp.model.angles import wrap_angle

__all__ = [
    "CURRENT_CONTROLLERS",
    "TRUE_ANGLE",
    "Drive",
    "DriveConfig",
    "DriveResult",
    "EstimatorTrace",
    "Recorder",
    "config_fields",
    "model_with_mismatch",
    "profile_samples",
    "simulate_drive",
]


_TWO_PI = 2.0 * math.pi
_RPM = 60.0 / _TWO_PI  # (rad/s mechanical) → rpm


class _LossMonitor:
    """Leaky count of bad samples after the switch (module docstring, "Loss of control")."""

    def __init__(self, cfg: DriveConfig, angle_checked: bool) -> None:
        self.limit = max(1, round(cfg.loss_time_s / cfg.ts))
        self.theta_limit = math.radians(cfg.loss_theta_deg)
        self.frac = cfg.loss_speed_frac
        self.min_err = 30.0 / _RPM
        self.angle_checked = angle_checked
        self.bad = 0

    def update(self, in_grace: bool, w_mech: float, w_ref: float, th_hat: float, th: float):
        """Count one closed-loop sample (speeds mechanical rad/s, angles electrical rad)."""
        err_w = abs(w_mech - w_ref)
        lost_now = err_w > self.frac * abs(w_ref) and err_w > self.min_err
        if self.angle_checked and abs(wrap_angle(th_hat - th)) > self.theta_limit:
            lost_now = True
        # leaky count: a violently oscillating drive crosses the thresholds now and
        # then; each good sample only cancels 4 bad ones
        if in_grace:  # the first transient after the switch
            lost_now = False
        self.bad = self.bad + 1 if lost_now else max(0, self.bad - 4)

    @property
    def lost(self) -> bool:
        """Whether the bad samples have lasted ``loss_time_s``."""
        return self.bad >= self.limit


class Drive:
    """One closed-loop drive: plant, inverter, ADC, controllers, estimators and a recorder.

    :meth:`step` runs one control period (module docstring, steps 1–5) and records it;
    :meth:`run` runs them all. Use :func:`simulate_drive` unless stepping by hand.

    Parameters
    ----------
    config : DriveConfig
        Drive, references and options.
    estimators : mapping of name → Estimator
        Streaming estimators (``reset``/``step``); each is reset to θ0 = 0, ω0 = 0 here.
    closing : str
        Name of the estimator that closes the loop, or ``"true"``.

    Raises
    ------
    InvalidParameterError
        If ``closing`` names no estimator.
    """

    def __init__(self, config: DriveConfig, estimators: Mapping[str, object], closing: str) -> None:
        ests = dict(estimators)
        if closing != TRUE_ANGLE and closing not in ests:
            raise InvalidParameterError(
                f"closing estimator {closing!r} is not among the estimators "
                f"({', '.join(ests) or 'none'}) nor {TRUE_ANGLE!r}"
            )
        cfg = self.config = config
        self.closing = closing
        ts, n = cfg.ts, cfg.n_samples
        self.n = n
        motor, model = cfg.motor, cfg.controller_model
        self.p = motor.pole_pairs
        self.plant = Pmsm(
            motor, ts, integrator=cfg.integrator, substeps=cfg.substeps, friction=cfg.friction
        )
        self.plant.reset(theta=cfg.theta0)
        self.inverter = Inverter(cfg.v_dc, ts, cfg.dead_time)
        self.adc = Adc(cfg.noise_std, cfg.adc_lsb, n, cfg.seed)
        self.speed_pi = SpeedPi.tuned(model, ts, cfg.speed_pi_bandwidth_hz, cfg.i_max)
        self.current_pi = CurrentPi.tuned(
            model, ts, cfg.current_pi_bandwidth_hz, self.inverter.u_max, cfg.delay
        )
        self.mpc = (
            FcsMpc(model, ts, cfg.v_dc, cfg.mpc_mode, cfg.delay)
            if cfg.current_controller == "mpc"
            else None
        )
        self.vf = VfStartup(model, ts, cfg.vf_boost_v, cfg.vf_ratio)
        self.t = np.arange(n) * ts
        self._w_prof = (profile_samples(cfg.speed_profile, self.t) / _RPM).tolist()  # mech rad/s
        self._load_arr = profile_samples(cfg.load_profile, self.t)
        self._load = self._load_arr.tolist()
        for e in ests.values():
            e.reset(0.0, 0.0)
        self.names = list(ests)
        self._steps = [ests[nm].step for nm in self.names]
        self._ci = self.names.index(closing) if closing != TRUE_ANGLE else -1
        self.recorder = Recorder(n, self.names)
        self._loss = _LossMonitor(cfg, angle_checked=self._ci >= 0)
        # controller state
        self._alpha = 1.0 - math.exp(-_TWO_PI * cfg.speed_filter_hz * ts)
        self._ramp = cfg.speed_ramp_rpm_per_s / _RPM * ts
        self._vf_step = cfg.vf_accel_rpm_per_s / _RPM * ts
        self._w_switch = cfg.switch_rpm / _RPM
        self.closed = cfg.startup == "none"
        self.switch_time: float | None = 0.0 if self.closed else None
        self.lost_time: float | None = None
        self._w_vf = 0.0  # V/f frequency, mechanical rad/s
        self._w_ref = self._w_prof[0] if self.closed else 0.0  # rate-limited reference used
        self._w_fb = 0.0  # filtered speed feedback, mechanical rad/s
        self._id_ref0, self._id_ramp_n, self._id_count = 0.0, max(1, round(cfg.id_ramp_s / ts)), 0
        self._u_last = (0.0, 0.0)  # command applied over [t_{k−1}, t_k)
        self._u_pend = (0.0, 0.0)  # command computed at t_{k−1}, for [t_k, t_{k+1})

    def _estimate(
        self, k: int, meas: tuple[float, float], u_prev: tuple[float, float]
    ) -> tuple[float, float, int]:
        """Step every estimator on (i_k, u_{k−1}); the closing one's (θ̂, ω̂, status)."""
        perf, rec, ci = time.perf_counter_ns, self.recorder, self._ci
        out = (0.0, 0.0, 0)
        for j, step in enumerate(self._steps):
            t0 = perf()
            th, w, st = step(meas, u_prev)
            rec.write_estimate(j, k, th, w, st, perf() - t0)
            if j == ci:
                out = (th, w, st)
        return out

    def _start_up(
        self, k: int, ia: float, ib: float, th_c: float, w_c: float, st_c: int
    ) -> tuple[float, float, float]:
        """Open-loop V/f toward the reference; closes once fast enough and estimating."""
        d = self._w_prof[k] - self._w_vf
        self._w_vf += max(-self._vf_step, min(self._vf_step, d))
        ua, ub = self.vf.step(self._w_vf * self.p)
        w_used = self._w_vf
        if abs(self._w_vf) >= self._w_switch and st_c == 0:
            # bumpless: this sample keeps the V/f command, the controllers start from it
            self.closed, self.switch_time = True, k * self.config.ts
            c, s = math.cos(th_c), math.sin(th_c)
            self._id_ref0 = c * ia + s * ib
            self.speed_pi.preset(-s * ia + c * ib)
            self.current_pi.preset(ua, ub, ia, ib, th_c, w_c)
            self._w_ref = self._w_vf
            self._w_fb = w_c / self.p
        return ua, ub, w_used

    def _closed_loop(
        self, k: int, ia: float, ib: float, th_c: float, w_c: float
    ) -> tuple[float, float, float]:
        """Speed PI → i_d ramp → current PI or FCS-MPC; the command and the reference used."""
        w_target = self._w_prof[k]
        if self._ramp > 0.0:
            d = w_target - self._w_ref
            self._w_ref += max(-self._ramp, min(self._ramp, d))
        else:
            self._w_ref = w_target
        self._w_fb += self._alpha * (w_c / self.p - self._w_fb)
        iq_ref = self.speed_pi.step(self._w_ref, self._w_fb)
        if self._id_count < self._id_ramp_n:
            self._id_count += 1
            id_ref = self._id_ref0 * (1.0 - self._id_count / self._id_ramp_n)
        else:
            id_ref = 0.0
        if self.mpc is not None:
            ua, ub = self.mpc.step(id_ref, iq_ref, ia, ib, th_c, w_c, self._u_pend)
        else:
            ua, ub = self.current_pi.step(id_ref, iq_ref, ia, ib, th_c, w_c)
        return ua, ub, self._w_ref

    def _control(
        self,
        k: int,
        ia: float,
        ib: float,
        est: tuple[float, float, int],
        truth: tuple[float, float],
    ) -> tuple[float, float, float]:
        """The controllers at sample k: start-up, or the closed loop and its loss check.

        ``est`` is the (θ̂ rad, ω̂ rad/s, status) the controllers use, ``truth`` the plant's
        (θ rad, ω rad/s); returns the αβ voltage command (V) and the speed used (rad/s).
        """
        th_c, w_c, st_c = est
        if not self.closed:
            return self._start_up(k, ia, ib, th_c, w_c, st_c)
        out = self._closed_loop(k, ia, ib, th_c, w_c)
        # loss of control: speed far off the reference, or the closing angle far off
        in_grace = k * self.config.ts < self.switch_time + 0.1
        self._loss.update(in_grace, truth[1] / self.p, self._w_ref, th_c, truth[0])
        return out

    def step(self, k: int) -> bool:
        """Control period k (t_k = k T_s): measure, estimate, control, apply, record.

        Returns
        -------
        bool
            Whether loss of control was detected at this sample (the run should stop).
        """
        plant = self.plant
        th_true, w_true = plant.theta, plant.omega
        ia_t, ib_t = plant.i_a, plant.i_b
        ia, ib = self.adc.measure(k, ia_t, ib_t)
        th_c, w_c, st_c = self._estimate(k, (ia, ib), self._u_last)
        if self._ci < 0:
            th_c, w_c, st_c = th_true, w_true, 0
        ua, ub, w_used = self._control(k, ia, ib, (th_c, w_c, st_c), (th_true, w_true))
        if self.config.delay:
            u_apply, self._u_pend = self._u_pend, (ua, ub)
        else:
            u_apply = (ua, ub)
        va, vb = self.inverter.apply(u_apply[0], u_apply[1], ia_t, ib_t)
        self.recorder.write(
            k, (th_true, w_true, ia_t, ib_t, plant.torque()), (ia, ib), u_apply, w_used
        )
        plant.step(va, vb, self._load[k])
        self._u_last = u_apply
        return self._loss.lost

    def run(self, progress: Callable[[float], None] | None = None) -> DriveResult:
        """Run every period (or until loss of control) and return the traces."""
        n = self.n
        t_wall = time.perf_counter()
        for k in range(n):
            lost = self.step(k)
            if progress is not None and k % 500 == 0:
                progress(k / n)
            if lost:
                self.lost_time = k * self.config.ts
                break
        wall = time.perf_counter() - t_wall
        if progress is not None:
            progress(1.0)
        return self.result(wall)

    def result(self, wall_s: float = 0.0) -> DriveResult:
        """The :class:`DriveResult` of the samples run so far."""
        tr = self.recorder.traces()
        m = self.recorder.rows
        theta, omega, i_ab = tr["theta"], tr["omega"], tr["i_ab"]
        c, s = np.cos(theta), np.sin(theta)
        i_dq = np.column_stack([c * i_ab[:, 0] + s * i_ab[:, 1], -s * i_ab[:, 0] + c * i_ab[:, 1]])
        return DriveResult(
            config=self.config,
            closing=self.closing,
            t=self.t[:m],
            theta=theta,
            omega=omega,
            rpm=omega / self.p * _RPM,
            rpm_ref=tr["w_ref"] * _RPM,
            i_ab=i_ab,
            i_meas=tr["i_meas"],
            i_dq=i_dq,
            u_ab=tr["u_ab"],
            torque=tr["torque"],
            load=self._load_arr[:m].copy(),
            estimates=tr["estimates"],
            switch_time=self.switch_time,
            lost_time=self.lost_time,
            wall_s=wall_s,
        )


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
        Streaming estimators (``reset``/``step``, see :class:`mhe_qp.estimators.mhe.Estimator`);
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
    drive = Drive
    if config.inverter == "switching":
        from mhe_qp.drive.switching_drive import SwitchingDrive as drive
    return drive(config, estimators or {}, closing).run(progress)
