"""A motor commissioning run: the dc steps, open-loop voltage steps and an I/f spin-up.

The dc and off rows are :func:`mhe_qp.drive.standstill.simulate_standstill` (rotor locked,
the average inverter :class:`~mhe_qp.drive.standstill.StandstillInverter`). The rows after
them run on the project's plant :class:`mhe_qp.drive.plant.Pmsm` (exact integration per
period) behind the same average inverter (pole voltage d_x V_dc − Δv_x(i_x) at the current
at the start of the period, common mode removed):

- ``vstep``: the rotor locked (as for the dc rows), the voltage vector applied open loop
  through min-max injected duties;
- ``if``: the rotor free (the motor's J, viscous friction ``friction``, no load), an αβ PI
  current controller (bandwidth ``bandwidth_hz``, one period of delay) on a current vector
  of amplitude ``i_ref`` turning at a frequency ramped from 0 to ``f_ref``.

The logged currents carry the seeded per-phase noise and offsets of the standstill run. The
columns and their timing are those of :func:`~mhe_qp.drive.standstill.simulate_standstill`.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from mhe_qp.drive.plant import Pmsm
from mhe_qp.drive.standstill import StandstillInverter, limited_pi, simulate_standstill
from mhe_qp.model.motor import MotorParams

__all__ = ["simulate_motor_plan"]

_SQRT3 = math.sqrt(3.0)


def _phases(z: complex) -> tuple[float, float, float]:
    return (z.real, -0.5 * z.real + 0.5 * _SQRT3 * z.imag, -0.5 * z.real - 0.5 * _SQRT3 * z.imag)


def _duties(v: complex, vdc: float) -> tuple[float, float, float]:
    ph = _phases(v)
    v0 = -0.5 * (max(ph) + min(ph))
    return tuple(min(1.0, max(0.0, 0.5 + (x + v0) / vdc)) for x in ph)


def _motor_voltage(d, i: complex, inv: StandstillInverter) -> complex:
    from mhe_qp.drive.standstill import _node_sign

    pole = [
        dx * inv.v_dc - (ve * _node_sign(ix, ic) + inv.r_dev * ix)
        for dx, ve, ic, ix in zip(d, inv.v_err, inv.i_node, _phases(i), strict=True)
    ]
    return complex((2 * pole[0] - pole[1] - pole[2]) / 3.0, (pole[1] - pole[2]) / _SQRT3)


def _ref(rows, t: float):
    for r in rows:
        if r.t_start - 1e-12 <= t < r.t_end - 1e-12:
            return r
    return None


def simulate_motor_plan(
    dc,
    rows,
    motor: MotorParams,
    inverter: StandstillInverter,
    *,
    ts: float = 1e-4,
    noise_std: float = 0.005,
    offsets: tuple[float, float, float] = (0.0, 0.0, 0.0),
    bandwidth_hz: float = 300.0,
    friction: float = 1e-4,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Run a motor plan (:func:`mhe_qp.studies.motor_commissioning.make_motor_plan`).

    Parameters
    ----------
    dc, rows : lists
        The plan's off/dc rows and its vstep/if rows.
    motor : MotorParams
        The true motor.
    inverter : StandstillInverter
        The true average inverter.
    ts : float
        PWM period = sample time (s).
    noise_std : float
        Current-sensor noise per phase (A).
    offsets : 3 floats
        Current-sensor offsets per phase (A).
    bandwidth_hz : float
        Current-loop bandwidth of the spin-up (Hz).
    friction : float
        Viscous friction during the spin-up (N·m·s/rad).
    seed : int
        Seed of the noise (the dc part uses ``seed``, the rest ``seed + 1``).

    Returns
    -------
    dict of ndarray
        ``t, i_a, i_b, i_c, d_a, d_b, d_c, v_dc`` (s, A, -, V), one row per period.
    """
    first = simulate_standstill(
        dc, motor, inverter, ts=ts, noise_std=noise_std, offsets=offsets, seed=seed
    )
    n0 = first["t"].size
    n = math.floor(max(r.t_end for r in rows) / ts + 1e-9)
    t = np.arange(n0, n) * ts
    rng = np.random.default_rng(seed + 1)
    noise = rng.normal(0.0, noise_std, size=(t.size, 3)) + np.asarray(offsets, dtype=float)
    locked = Pmsm(replace(motor, J=1e6), ts)
    free = Pmsm(motor, ts, friction=friction)
    wc = 2.0 * math.pi * bandwidth_hz
    kp, ki = motor.L * wc, motor.R * wc * ts
    u_lim = inverter.v_dc / _SQRT3
    integ, th_ref, d_next = 0j, 0.0, (0.5, 0.5, 0.5)
    cols = {k: np.empty(t.size) for k in ("i_a", "i_b", "i_c", "d_a", "d_b", "d_c")}
    for k, tk in enumerate(t):
        r = _ref(rows, tk)
        plant = free if r is not None and r.mode == "if" else locked
        i = complex(plant.i_a, plant.i_b)
        if r is None:
            d = (0.5, 0.5, 0.5)
        elif r.mode == "vstep":
            d = _duties(
                r.u_ref
                * complex(math.cos(math.radians(r.angle_deg)), math.sin(math.radians(r.angle_deg))),
                inverter.v_dc,
            )
        else:
            d = d_next
        u = _motor_voltage(d, i, inverter)
        plant.step(u.real, u.imag, 0.0)
        if plant is free:
            locked.reset(0.0, 0.0, free.i_a, free.i_b)
        else:
            free.reset(free.theta, 0.0, locked.i_a, locked.i_b)
        meas = tuple(x + noise[k, j] for j, x in enumerate(_phases(i)))
        for j, name in enumerate(("i_a", "i_b", "i_c")):
            cols[name][k] = meas[j]
            cols["d_" + name[-1]][k] = d[j]
        if r is not None and r.mode == "if":  # the next period's duties
            f = r.f_ref * min(1.0, (tk + ts - r.t_start) / r.ramp_s)
            th_ref += 2.0 * math.pi * f * ts
            i_meas = complex((2 * meas[0] - meas[1] - meas[2]) / 3.0, (meas[1] - meas[2]) / _SQRT3)
            err = r.i_ref * complex(math.cos(th_ref), math.sin(th_ref)) - i_meas
            v, integ = limited_pi(err, integ, kp, ki, u_lim)
            d_next = _duties(v, inverter.v_dc)
    out = {k: np.concatenate([first[k], cols[k]]) for k in cols}
    return {"t": np.concatenate([first["t"], t]), **out, "v_dc": np.full(n, inverter.v_dc)}
