"""A standstill commissioning run: the firmware's current controller on the plan, rotor locked.

What is simulated, per PWM period T_s (one sample per period):

- the motor at standstill: a star-connected RL circuit, no back-EMF (the rotor does not
  turn), in αβ ``L di/dt = −R i + u_n`` integrated exactly over the period (zero-order
  hold);
- the inverter's average pole voltage per phase, v_x = d_x V_dc − Δv_x(i_x) with
  Δv_x(i) = V_err,x · f(i / i_c,x) + r_dev · i (dead time and drop; f the
  node-capacitance transition through zero of
  :func:`mhe_qp.studies.commissioning.node_sign`; DESIGN §8), evaluated at the current at the
  start of the period; the motor sees the pole voltages with their mean removed;
- PWM off: all switches open, the current decays to zero through the diodes (taken as
  immediate: L/R is far shorter than a plan step);
- the firmware: per-phase current sensors with gain, offset and seeded Gaussian noise, an αβ PI
  current controller (bandwidth ``bandwidth_hz``, gains from L and R, the integrator clamped
  at the voltage limit), duties d_x = ½ + (v_x + v_0)/V_dc with min-max injection, applied
  one period after the sample they are computed from. Row k of the log pairs the currents
  sampled at t_k with the duties applied over [t_k, t_k + T_s) (``delay = 0``).

The power stage is either that average model (:class:`StandstillInverter`) or the
switching-level inverter of :mod:`mhe_qp.drive.switching` (:class:`SwitchingStage`: true dead
time with the node capacitance, device drops, the currents' ripple; the rotor locked by a
huge inertia; PWM off is the zero vector there). Used by the commissioning tests and for the
figures of mhe_qp/docs/inverter_logs.md (``python -m scenarios.benchmarks.commissioning``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mhe_qp.model.motor import MotorParams

__all__ = ["StandstillInverter", "SwitchingStage", "limited_pi", "simulate_standstill"]

_SQRT3 = math.sqrt(3.0)


@dataclass(frozen=True)
class StandstillInverter:
    """The true inverter of a simulated standstill run.

    Attributes
    ----------
    v_dc : float
        DC-link voltage (V).
    v_err : 3 floats
        Error voltage per phase at currents beyond the ramp (V).
    i_node : 3 floats
        Current i_c = C_node V_dc / t_d per phase (A) below which the current cannot swing
        the node within the dead time (:func:`mhe_qp.studies.commissioning.node_sign`).
    r_dev : float
        Resistance of the conducting device (Ω).
    """

    v_dc: float = 48.0
    v_err: tuple[float, float, float] = (0.6, 0.6, 0.6)
    i_node: tuple[float, float, float] = (0.05, 0.05, 0.05)
    r_dev: float = 0.0


def _refs(plan, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per sample: the αβ current reference (complex) and whether the PWM is on."""
    ref = np.zeros(t.size, dtype=complex)
    on = np.zeros(t.size, dtype=bool)
    for s in plan:
        sel = (t >= s.t_start - 1e-12) & (t < s.t_end - 1e-12)
        if s.mode == "dc":
            ref[sel] = s.i_alpha_beta
            on[sel] = True
    return ref, on


@dataclass(frozen=True)
class SwitchingStage:
    """The switching-level inverter of :mod:`mhe_qp.drive.switching` as the power stage.

    Attributes
    ----------
    params : SwitchingParams
        Devices, node capacitance, minimum pulse, timer (:mod:`mhe_qp.drive.inverter_params`).
    v_dc : float
        DC-link voltage (V).
    dead_time : float
        True dead time (s).
    """

    params: object
    v_dc: float = 48.0
    dead_time: float = 1e-6


def _node_sign(i: float, i_c: float) -> float:
    x = abs(i) / i_c
    f = 0.5 * x if x < 1.0 else 1.0 - 0.5 / x
    return math.copysign(f, i) if i else 0.0


class _AveragePlant:
    """Standstill RL circuit behind the average inverter of :class:`StandstillInverter`."""

    def __init__(self, motor: MotorParams, ts: float, inv: StandstillInverter) -> None:
        a = motor.R / motor.L
        self.e = math.exp(-a * ts)
        self.g = (1.0 - self.e) / motor.R
        self.inv, self.v_dc, self.i = inv, inv.v_dc, 0j

    def step(self, d: tuple[float, float, float], on: bool) -> complex:
        i = self.i
        if not on:
            self.i = 0j
            return i
        inv = self.inv
        ph = (i.real, -0.5 * i.real + 0.5 * _SQRT3 * i.imag, -0.5 * i.real - 0.5 * _SQRT3 * i.imag)
        pole = [
            dx * self.v_dc - (ve * _node_sign(ix, ic) + inv.r_dev * ix)
            for dx, ve, ic, ix in zip(d, inv.v_err, inv.i_node, ph, strict=True)
        ]
        u = complex((2 * pole[0] - pole[1] - pole[2]) / 3.0, (pole[1] - pole[2]) / _SQRT3)
        self.i = self.e * i + self.g * u
        return i


class _SwitchingPlant:
    """The motor with its rotor locked (J = 10⁶ kg·m²) behind the switching inverter."""

    def __init__(self, motor: MotorParams, ts: float, stage: SwitchingStage) -> None:
        from dataclasses import replace

        from mhe_qp.drive.plant import Pmsm
        from mhe_qp.drive.switching import SwitchingInverter

        self.pmsm = Pmsm(replace(motor, J=1e6), ts)
        self.inv = SwitchingInverter(self.pmsm, stage.params, stage.v_dc, ts, stage.dead_time)
        self.v_dc = stage.v_dc

    def step(self, d: tuple[float, float, float], on: bool) -> complex:
        i = complex(self.pmsm.i_a, self.pmsm.i_b)
        self.inv.period(d if on else (0.0, 0.0, 0.0), 0.0)  # off: the zero vector
        return i


def limited_pi(
    err: complex, integ: complex, kp: float, ki: float, u_lim: float
) -> tuple[complex, complex]:
    """One step of the firmware's αβ current PI, its integral and output limited to ``u_lim``.

    ``err`` is the current error (A, αβ as a complex number), ``integ`` the integral before
    the step (V), ``kp`` (Ω) and ``ki`` (Ω, the per-sample gain); returns the voltage (V)
    and the new integral, each scaled down to |·| ≤ ``u_lim`` (V).
    """
    integ += ki * err
    if abs(integ) > u_lim:
        integ *= u_lim / abs(integ)
    v = kp * err + integ
    if abs(v) > u_lim:
        v *= u_lim / abs(v)
    return v, integ


def simulate_standstill(
    plan,
    motor: MotorParams,
    inverter: StandstillInverter | SwitchingStage,
    *,
    ts: float = 1e-4,
    noise_std: float = 0.005,
    offsets: tuple[float, float, float] = (0.0, 0.0, 0.0),
    gains: tuple[float, float, float] = (1.0, 1.0, 1.0),
    bandwidth_hz: float = 300.0,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Run the plan on the simulated drive and return the firmware's log columns.

    Parameters
    ----------
    plan : list of PlanStep
        The plan (:func:`mhe_qp.studies.commissioning.make_plan`).
    motor : MotorParams
        The true motor (R, L).
    inverter : StandstillInverter or SwitchingStage
        The true power stage: the average model of this module, or the switching-level
        inverter (the rotor locked; PWM off is the zero vector there).
    ts : float
        PWM period = sample time (s).
    noise_std : float
        Current-sensor noise per phase, standard deviation (A).
    offsets : 3 floats
        Current-sensor offsets per phase (A).
    gains : 3 floats
        Current-sensor gains per phase (-): a sensor reads gain · i + offset + noise.
    bandwidth_hz : float
        Current-loop bandwidth (Hz).
    seed : int
        Seed of the noise.

    Returns
    -------
    dict of ndarray
        ``t, i_a, i_b, i_c, d_a, d_b, d_c, v_dc`` (s, A, -, V), one row per period.
    """
    t_end = max(s.t_end for s in plan)
    n = math.floor(t_end / ts + 1e-9)
    t = np.arange(n) * ts
    ref, on = _refs(plan, t)
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, noise_std, size=(n, 3)) + np.asarray(offsets, dtype=float)
    g_a, g_b, g_c = (float(g) for g in gains)
    if isinstance(inverter, SwitchingStage):
        plant = _SwitchingPlant(motor, ts, inverter)
    else:
        plant = _AveragePlant(motor, ts, inverter)
    wc = 2.0 * math.pi * bandwidth_hz
    kp, ki = motor.L * wc, motor.R * wc * ts
    vdc = inverter.v_dc
    u_lim = vdc / _SQRT3
    integ = 0j
    d_next = (0.5, 0.5, 0.5)
    cols = {k: np.empty(n) for k in ("i_a", "i_b", "i_c", "d_a", "d_b", "d_c")}
    for k in range(n):
        d = d_next if on[k] else (0.0, 0.0, 0.0)
        i = plant.step(d, bool(on[k]))  # the current at t_k; the plant moves to t_k + T_s
        ph = (i.real, -0.5 * i.real + 0.5 * _SQRT3 * i.imag, -0.5 * i.real - 0.5 * _SQRT3 * i.imag)
        meas = (
            g_a * ph[0] + noise[k, 0],
            g_b * ph[1] + noise[k, 1],
            g_c * ph[2] + noise[k, 2],
        )
        for name, x in zip(("i_a", "i_b", "i_c"), meas, strict=True):
            cols[name][k] = x
        for name, x in zip(("d_a", "d_b", "d_c"), d, strict=True):
            cols[name][k] = x
        # the firmware: PI on the measured αβ current, duties for the next period
        i_meas = complex((2 * meas[0] - meas[1] - meas[2]) / 3.0, (meas[1] - meas[2]) / _SQRT3)
        if on[k] and (k + 1 < n and on[k + 1]):
            v, integ = limited_pi(ref[k + 1] - i_meas, integ, kp, ki, u_lim)
            va = v.real
            vb = -0.5 * v.real + 0.5 * _SQRT3 * v.imag
            vc = -0.5 * v.real - 0.5 * _SQRT3 * v.imag
            v0 = -0.5 * (max(va, vb, vc) + min(va, vb, vc))
            d_next = tuple(min(1.0, max(0.0, 0.5 + (x + v0) / vdc)) for x in (va, vb, vc))
        else:
            integ, d_next = 0j, (0.5, 0.5, 0.5)
    return {"t": t, **cols, "v_dc": np.full(n, vdc)}
