"""Closed-loop simulation of a salient PMSM drive under MTPA control, recorded as a log.

The drive is closed on the true angle (a sensored test bench records the log, DESIGN §7):
speed PI → MTPA / field-weakening references → dq current PI with decoupling → one period
of computational delay → average inverter → :class:`~mhe_qp.drive.plant_salient.SalientPmsm`
→ current ADC (seeded noise, quantisation). The log follows DESIGN §5: row k holds i_k
(measured, A) and u_k, the average voltage commanded over [t_k, t_{k+1}) (V), with the
truth θ_k, ω_k (electrical rad, rad/s).

High-frequency injection (``injection_v`` > 0): a square wave ±V_h alternating every period
(f_s/2) is added on the controller's d axis, and the current loop is fed the mean of the
last two samples, which removes the f_s/2 response from its feedback (DESIGN of the
square-wave injection: Yoon et al. 2011, Kim et al. 2012).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from mhe_qp.drive.control import SpeedPi
from mhe_qp.drive.plant import Adc, Inverter
from mhe_qp.drive.plant_salient import SalientPmsm
from mhe_qp.drive.salient_control import MtpaReference, SalientCurrentPi
from mhe_qp.drive.sim import TRUE_ANGLE, Drive, DriveConfig, DriveResult, simulate_drive
from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.hfi import SquareWaveInjection
from mhe_qp.model.motor import MotorParams

__all__ = [
    "MtpaCurrentLoop",
    "SalientCase",
    "SalientDrive",
    "simulate_any_drive",
    "simulate_salient",
]


@dataclass(frozen=True)
class SalientCase:
    """One salient drive run.

    Parameters
    ----------
    motor : MotorParams
        The simulated motor (also the controller's model).
    duration : float
        Simulated time (s).
    speed_rpm : sequence of (t, rpm)
        Speed reference, linear between the points (mechanical rpm; t in s).
    load_nm : sequence of (t, N·m)
        Load torque, held from each point to the next.
    i_max : float
        Current limit (A, peak).
    v_dc : float
        DC-link voltage (V).
    ts : float
        Control period (s).
    noise_std, lsb : float
        Current-sensor noise (A, 1σ) and quantisation step (A).
    seed : int
        Seed of the sensor noise.
    speed_bw_hz, current_bw_hz : float
        Speed- and current-loop bandwidths (Hz).
    injection_v : float
        Amplitude V_h of the square-wave injection on the d axis (V); 0: none.
    theta0 : float
        Initial rotor angle (electrical rad).
    i_sat : float or None
        d-axis saturation current of the plant (A); None: no saturation.
    """

    motor: MotorParams
    duration: float = 0.3
    speed_rpm: Sequence[tuple[float, float]] = ((0.0, 1000.0),)
    load_nm: Sequence[tuple[float, float]] = ((0.0, 0.0),)
    i_max: float = 10.0
    v_dc: float = 300.0
    ts: float = 1e-4
    noise_std: float = 0.02
    lsb: float = 0.005
    seed: int = 0
    speed_bw_hz: float = 20.0
    current_bw_hz: float = 400.0
    injection_v: float = 0.0
    theta0: float = 0.0
    i_sat: float | None = None


def _held(points: Sequence[tuple[float, float]], t: np.ndarray) -> np.ndarray:
    tp = np.array([p[0] for p in points], dtype=float)
    vp = np.array([p[1] for p in points], dtype=float)
    idx = np.searchsorted(tp, t, side="right") - 1
    return vp[np.clip(idx, 0, len(vp) - 1)]


def simulate_salient(case: SalientCase) -> dict[str, np.ndarray]:
    """Run ``case`` and return the log's columns.

    Returns
    -------
    dict of numpy arrays
        ``t`` (s), ``i_alpha, i_beta`` (measured, A), ``u_alpha, u_beta`` (commanded over
        [t_k, t_{k+1}), V), ``theta, omega`` (truth, electrical rad, rad/s), ``i_d, i_q``
        (true rotor-frame currents, A), ``id_ref, iq_ref`` (A), ``torque`` (N·m).

    Raises
    ------
    InvalidParameterError
        On a non-positive duration or period.
    """
    if not (case.duration > 0 and case.ts > 0):
        raise InvalidParameterError(
            f"duration and ts must be positive (s), got {case.duration}, {case.ts}"
        )
    m, ts = case.motor, case.ts
    n = round(case.duration / ts)
    t = np.arange(n) * ts
    w_ref = np.interp(t, [p[0] for p in case.speed_rpm], [p[1] for p in case.speed_rpm])
    w_ref = w_ref * 2.0 * math.pi / 60.0  # mechanical rad/s
    load = _held(case.load_nm, t)
    plant = SalientPmsm(m, ts, i_sat=case.i_sat)
    plant.reset(case.theta0)
    inv = Inverter(case.v_dc, ts)
    adc = Adc(case.noise_std, case.lsb, n, case.seed)
    speed = SpeedPi.tuned(m, ts, case.speed_bw_hz, case.i_max)
    refs = MtpaReference(m, case.i_max, inv.u_max)
    cur = SalientCurrentPi(m, ts, case.current_bw_hz, inv.u_max)
    cols = {k: np.zeros(n) for k in ("i_alpha", "i_beta", "u_alpha", "u_beta", "theta", "omega")}
    extra = {k: np.zeros(n) for k in ("i_d", "i_q", "id_ref", "iq_ref", "torque")}
    u_next = (0.0, 0.0)  # computed at k−1, applied over [t_k, t_{k+1})
    inj = SquareWaveInjection(case.injection_v, ts) if case.injection_v else None
    for k in range(n):
        th, w = plant.theta, plant.omega
        ia, ib = adc.measure(k, plant.i_a, plant.i_b)
        cols["i_alpha"][k], cols["i_beta"][k] = ia, ib
        cols["theta"][k], cols["omega"][k] = th, w
        extra["i_d"][k], extra["i_q"][k] = plant.i_dq()
        extra["torque"][k] = plant.torque()
        iq_dem = speed.step(w_ref[k], w / m.pole_pairs)
        id_r, iq_r = refs(iq_dem, w)
        extra["id_ref"][k], extra["iq_ref"][k] = id_r, iq_r
        if inj is not None:  # the mean of two samples cancels the f_s/2 response
            ua_c, ub_c = cur.step(id_r, iq_r, *inj.feedback((ia, ib)), th, w)
            va, vb = inj.voltage(th, w)  # the sign alternates with the period
            u_cmd = (ua_c + va, ub_c + vb)
        else:
            u_cmd = cur.step(id_r, iq_r, ia, ib, th, w)
        u_apply = u_next
        cols["u_alpha"][k], cols["u_beta"][k] = u_apply
        ua, ub = inv.apply(*u_apply, plant.i_a, plant.i_b)
        plant.step(ua, ub, float(load[k]))
        u_next = u_cmd
    return {"t": t, **cols, **extra}


# ---------------------------------------------------------------- the scenario runner's drive
def _surface(m: MotorParams) -> MotorParams:
    """``m`` as a surface machine of the mean inductance (what the surface parts take)."""
    return replace(m, L=0.5 * (m.Ld + m.Lq), L_d=None, L_q=None)


class MtpaCurrentLoop:
    """The drive's current controller for a salient motor: MTPA references and the dq PI.

    :class:`~mhe_qp.drive.sim.Drive` calls ``step(id_ref, iq_ref, …)`` with i_q from the
    speed PI and i_d of its bumpless start (a ramp to 0); here i_d is the MTPA / field-weakening
    current of :class:`~mhe_qp.drive.salient_control.MtpaReference` plus that ramp, and the
    limited i_q, into :class:`~mhe_qp.drive.salient_control.SalientCurrentPi`.

    Parameters
    ----------
    model : MotorParams
        Controller's motor model.
    ts : float
        Sample time (s).
    bandwidth_hz : float
        Current-loop bandwidth (Hz).
    u_max, i_max : float
        Voltage (V) and current (A, peak) limits.
    delay : bool
        One period of computational delay (the voltage is rotated to θ̂ + 1.5 ω̂ T_s; without
        it θ̂ + 0.5 ω̂ T_s).
    """

    def __init__(
        self, model: MotorParams, ts: float, bandwidth_hz: float, u_max: float, i_max: float,
        delay: bool = True,
    ) -> None:  # fmt: skip
        self.refs = MtpaReference(model, i_max, u_max)
        self.pi = SalientCurrentPi(model, ts, bandwidth_hz, u_max)
        self.pi.advance = (1.5 if delay else 0.5) * ts

    def step(
        self, id_ref: float, iq_ref: float, i_a: float, i_b: float, theta: float, omega: float
    ) -> tuple[float, float]:
        """αβ voltage command (V) from the speed PI's i_q demand and the start's i_d ramp (A)."""
        id_m, iq_m = self.refs(iq_ref, omega)
        return self.pi.step(id_m + id_ref, iq_m, i_a, i_b, theta, omega)

    def preset(
        self, u_a: float, u_b: float, i_a: float, i_b: float, theta: float, omega: float
    ) -> None:
        """Bumpless start: integrators such that the present output equals (u_α, u_β) (V)."""
        pi = self.pi
        th = theta + omega * pi.advance
        c, s = math.cos(th), math.sin(th)
        ud, uq = c * u_a + s * u_b, -s * u_a + c * u_b
        c, s = math.cos(theta), math.sin(theta)
        i_d, i_q = c * i_a + s * i_b, -s * i_a + c * i_b
        pi.int_d = ud + omega * pi.Lq * i_q
        pi.int_q = uq - omega * (pi.Ld * i_d + pi.psi)


class SalientDrive(Drive):
    """:class:`~mhe_qp.drive.sim.Drive` of a salient motor (the scenario runner's).

    The same drive (start-up, speed PI, delay, average inverter, ADC, estimators, loss
    monitor, recorder) with the plant :class:`~mhe_qp.drive.plant_salient.SalientPmsm`
    (RK4, 4 sub-steps; ``[drive] integrator`` and ``substeps`` are the surface plant's) and
    the current controller :class:`MtpaCurrentLoop`. The V/f start-up and the speed PI are
    tuned on the mean inductance.

    Raises
    ------
    InvalidParameterError
        For the FCS-MPC or the switching inverter (both use the surface model), or a
        ``closing`` that names no estimator.
    """

    def __init__(self, config: DriveConfig, estimators: Mapping[str, object], closing: str) -> None:
        where = f"a salient motor (L_q/L_d = {config.motor.saliency:.3g})"
        if config.current_controller != "pi":
            raise InvalidParameterError(
                f"current_controller = {config.current_controller!r} uses the surface model and "
                f"this is {where}; use current_controller = 'pi' (MTPA)"
            )
        if config.inverter != "average":
            raise InvalidParameterError(
                f"inverter = {config.inverter!r} is not implemented for {where}; use "
                "inverter = 'average'"
            )
        model = config.controller_model
        surface = replace(config, motor=_surface(config.motor), model=_surface(model))
        super().__init__(surface, estimators, closing)
        self.config = config
        self.plant = SalientPmsm(config.motor, config.ts, friction=config.friction)
        self.plant.reset(theta=config.theta0)
        self.current_pi = MtpaCurrentLoop(
            model, config.ts, config.current_pi_bandwidth_hz, self.inverter.u_max,
            config.i_max, config.delay,
        )  # fmt: skip


def simulate_any_drive(
    config: DriveConfig,
    estimators: Mapping[str, object] | None = None,
    closing: str = TRUE_ANGLE,
    *,
    progress: Callable[[float], None] | None = None,
) -> DriveResult:
    """:func:`~mhe_qp.drive.sim.simulate_drive`, or :class:`SalientDrive` for a salient motor.

    Raises
    ------
    InvalidParameterError
        As :class:`SalientDrive` and :func:`~mhe_qp.drive.sim.simulate_drive`.
    """
    if not config.motor.salient:
        return simulate_drive(config, estimators, closing, progress=progress)
    return SalientDrive(config, estimators or {}, closing).run(progress)
