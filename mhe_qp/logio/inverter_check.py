"""``log check`` for an unmodelled inverter, and the drive formats' sign and sum checks.

``inverter``
    The voltage residual of the model, the voltage the currents say the motor received
    minus the logged one, per row (exact ZOH step, DESIGN §2; back-EMF from the truth
    columns)::

        v_res,k = (i_{k+1} − e^{−aT_s} i_k − c(ω_k) ω_k e^{jθ_k}) / g − u_k

    is regressed on the Clarke transform of the phase-current signs S_k (the signs of
    (i_k + i_{k+1})/2 per phase, 0 within a band of 5 % of the phase current's rms around
    zero), the current itself (a resistance error), the model's back-EMF term E_k with a
    complex coefficient (a ψ_f or angle error in the motor file or the truth, which would
    otherwise pass for V_err where the current is along the back-EMF) and a constant::

        v_res,k ≈ −V_err · S_k − ΔR · i_k + κ · E_k + c_0

    An inverter that the log's voltage leaves out (dead time, device drops: DESIGN §8)
    gives V_err > 0. The standard error is that of the fit over 16 blocks of the log; a
    V_err beyond 6 standard errors and 0.1 V is reported with the dead time it amounts to
    (V_err T_pwm / V_dc, when V_dc is known), unless the inverter file's error voltage
    (nominal or commissioned) is within 20 % of it: the file then accounts for it.
    Without truth columns the back-EMF is unknown: a filter that annihilates any vector
    turning at a steady rate removes it (and the fundamental of the sign pattern) per block
    of 256 rows, and the filtered residual is regressed on the filtered pattern's harmonics
    (:func:`fit_inverter_harmonics`; same thresholds; it needs at least 2 electrical turns
    of the current, many more at a steady speed to resolve a small V_err, and says nothing at
    a few hundred rows or very low speed).
``current-sign``
    (truth) the one-step model fits the currents with the opposite sign much better: the
    currents are positive into the inverter, not into the motor.
``phase-currents``
    (three phase currents) i_a + i_b + i_c is not near zero: its rms above 5 % of a phase's;
    when flipping one phase's sign makes the sum small, that sensor is named.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mhe_qp.logio.logcheck_base import Finding, zoh_step
from mhe_qp.logio.phases import AbcSum, sign_pattern
from mhe_qp.model.inverter import InverterParams
from mhe_qp.model.motor import MotorParams

__all__ = [
    "InverterFit",
    "abc_sum_findings",
    "check_current_sign",
    "fit_inverter_harmonics",
    "fit_inverter_residual",
    "inverter_finding",
]

_BLOCKS = 16
_SIGMAS = 6.0
_MIN_V = 0.1
_BAND = 0.05
_SUM_LIMIT = 0.05
_MATCH = 0.2  # a fitted V_err within 20 % of the inverter file's is accounted for
_MIN_TURNS = 2.0  # electrical turns of the current the harmonic fit needs


@dataclass(frozen=True)
class InverterFit:
    """The regression of the voltage residual on the current signs.

    Attributes
    ----------
    v_err : float
        Fitted error voltage per phase (V; > 0: the motor got less than logged, along the
        current).
    se : float
        Its standard error over the blocks (V).
    delta_r : float
        Fitted resistance error (Ω).
    rows : int
        Rows used.
    """

    v_err: float
    se: float
    delta_r: float
    rows: int

    @property
    def significant(self) -> bool:
        """Beyond 6 standard errors and 0.1 V."""
        return abs(self.v_err) > max(_SIGMAS * self.se, _MIN_V)


def _lstsq(s: np.ndarray, i: np.ndarray | None, r: np.ndarray, emf=None) -> np.ndarray | None:
    """Real coefficients (V_S, R_i, …) of r ≈ V_S·s + R_i·i + κ·emf + c (complex data).

    κ and c are complex (two real coefficients each), V_S and R_i real. Without ``i`` (None)
    or ``emf`` (None) that term is left out; R_i is then returned as 0. Only V_S and R_i are
    returned.
    """
    zero = np.zeros(s.size)
    one = np.ones(s.size)
    cols = [np.concatenate([s.real, s.imag])]
    if i is not None:
        cols.append(np.concatenate([i.real, i.imag]))
    if emf is not None:
        cols += [np.concatenate([emf.real, emf.imag]), np.concatenate([-emf.imag, emf.real])]
    cols += [np.concatenate([one, zero]), np.concatenate([zero, one])]
    X = np.column_stack(cols)
    y = np.concatenate([r.real, r.imag])
    if not np.isfinite(X).all() or not np.isfinite(y).all():
        return None
    sv = np.linalg.svd(X / np.maximum(np.sqrt((X**2).sum(axis=0)), 1e-300), compute_uv=False)
    if sv[-1] <= 1e-6 * sv[0]:
        return None
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    return np.array([beta[0], beta[1] if i is not None else 0.0])


def fit_inverter_residual(
    u: np.ndarray,
    i: np.ndarray,
    theta_e: np.ndarray,
    omega_e: np.ndarray,
    ts: float,
    motor: MotorParams,
) -> InverterFit | None:
    """Fit the error voltage the log's voltage leaves out (see the module docstring).

    Parameters
    ----------
    u, i : complex ndarray (n,)
        u_α + j u_β (V, average over [t_k, t_k + T_s)) and i_α + j i_β (A, at t_k).
    theta_e, omega_e : ndarray (n,)
        True electrical angle (rad) and speed (rad/s).
    ts : float
        Sample time (s).
    motor : MotorParams
        The motor (R, L, ψ_f).

    Returns
    -------
    InverterFit or None
        None when the log is too short or its current signs do not vary.
    """
    n = i.size
    if n < 32 * _BLOCKS:
        return None
    e, g, c = zoh_step(motor, ts, omega_e)
    k = np.arange(0, n - 1)
    phi = omega_e[k] * np.exp(1j * theta_e[k])
    emf = c[k] * phi / g
    v_res = (i[k + 1] - e * i[k]) / g - emf - u[k]
    i_mid = 0.5 * (i[k] + i[k + 1])
    band = _BAND * float(np.sqrt(np.mean(np.abs(i_mid) ** 2) / 2.0))
    s = sign_pattern(i_mid.real, i_mid.imag, band)
    ok = np.isfinite(v_res) & np.isfinite(s)
    moving = float(np.mean(np.abs(omega_e))) > 0.0
    return _block_fit(s[ok], i_mid[ok], v_res[ok], emf[ok] if moving else None)


def _annihilate_with(r: np.ndarray, others: list[np.ndarray], block: int = 256):
    """x_{k+1} − z x_k for r and each of ``others``, z fitted on r per block.

    Removes from r a vector turning at a steady rate (the back-EMF, and the fundamental of
    everything that turns with it); the same filter on the regressors keeps the regression
    exact.
    """
    n = r.size - 1
    outs = [np.empty(n, dtype=complex) for _ in range(1 + len(others))]
    for s in range(0, n, block):
        e = min(s + block, n)
        a, b = r[s:e], r[s + 1 : e + 1]
        den = float(np.sum(np.abs(a) ** 2))
        z = complex(np.sum(b * np.conj(a)) / den) if den > 0 else 0.0
        for out, x in zip(outs, [r, *others], strict=True):
            out[s:e] = x[s + 1 : e + 1] - z * x[s:e]
    return outs


def fit_inverter_harmonics(
    u: np.ndarray, i: np.ndarray, ts: float, motor: MotorParams
) -> InverterFit | None:
    """The error voltage from the current-sign harmonics alone (no truth columns).

    Without θ and ω the back-EMF stays in the voltage residual v_res,k = (i_{k+1} −
    e^{−aT_s} i_k)/g − u_k. A filter fitted per block of 256 rows that annihilates a vector
    turning at a steady rate removes it, with the fundamental of the current-sign pattern;
    the pattern's harmonics (a six-step wave's −5th, 7th, …) survive, and the filtered
    residual is regressed on the filtered pattern and a constant (not on the current: the
    harmonic currents the error voltage drives would share its coefficient), with plain
    signs.
    Weaker than the truth's fit: a log needs many turns of the current at a steady speed,
    and a speed that changes within a block leaks back-EMF.
    """
    n = i.size
    if n < 32 * _BLOCKS:
        return None
    m = (n // 64) * 64
    means = i[:m].reshape(-1, 64).mean(axis=1)  # the noise averaged out
    big = np.abs(means) > 0.1 * float(np.sqrt(np.mean(np.abs(means) ** 2)))
    step = np.abs(np.angle(means[1:] * np.conj(means[:-1])))
    if float(np.sum(step[big[1:] & big[:-1]])) < 2.0 * math.pi * _MIN_TURNS:
        return None  # a current that does not turn (standstill steps): no harmonics to see
    a = motor.R / motor.L
    e = math.exp(-a * ts)
    g = (1.0 - e) / motor.R
    k = np.arange(0, n - 1)
    v_res = (i[k + 1] - e * i[k]) / g - u[k]
    i_mid = 0.5 * (i[k] + i[k + 1])
    if not (np.isfinite(v_res).all() and np.isfinite(i_mid).all()):
        return None
    # plain signs: the filter differences the pattern, so its shape through zero matters; a
    # ramp there (the ripple's, which the samples do not show) makes the pattern follow the
    # current itself, whose harmonics then pass for an error voltage on exact logs
    hv, hs = _annihilate_with(v_res, [sign_pattern(i_mid.real, i_mid.imag, 0.0)])
    return _block_fit(hs, None, hv)


def _block_fit(
    s: np.ndarray, i: np.ndarray | None, r: np.ndarray, emf: np.ndarray | None = None
) -> InverterFit | None:
    """The whole-log fit and its standard error from :data:`_BLOCKS` blocks."""
    beta = _lstsq(s, i, r, emf)
    if beta is None:
        return None
    m = (s.size // _BLOCKS) * _BLOCKS

    def cut(x):
        return [None] * _BLOCKS if x is None else x[:m].reshape(_BLOCKS, -1)

    parts = [
        _lstsq(a, b, c, d) for a, b, c, d in zip(cut(s), cut(i), cut(r), cut(emf), strict=True)
    ]
    vs = np.array([-p[0] for p in parts if p is not None])
    se = float(np.std(vs, ddof=1) / math.sqrt(vs.size)) if vs.size >= _BLOCKS // 2 else math.inf
    return InverterFit(v_err=-float(beta[0]), se=se, delta_r=-float(beta[1]), rows=int(s.size))


def inverter_finding(
    fit: InverterFit | None,
    *,
    ts: float,
    v_dc: float | None,
    inverter: InverterParams | None,
    voltage_kind: str,
    from_duties: bool = False,
    truth: bool = True,
) -> Finding | None:
    """The ``inverter`` finding of a fit, or None.

    None when nothing significant is left out, or when the inverter file's error voltage
    (nominal or commissioned) is within 20 % (or 6 standard errors, or 0.1 V) of the fitted
    one: the file accounts for it, and the estimator's inverter model can remove it.
    """
    if fit is None or not fit.significant:
        return None
    what = f"an error voltage of {fit.v_err:.3g} ± {fit.se:.2g} V per phase"
    if v_dc:
        t_pwm = inverter.resolved_t_pwm(ts) if inverter is not None else ts
        what += (
            f" (≈ {1e6 * abs(fit.v_err) * t_pwm / v_dc:.3g} µs of dead time at V_dc = "
            f"{v_dc:.4g} V, T_pwm = {1e6 * t_pwm:.4g} µs)"
        )
    nominal = ""
    if inverter is not None and (v_dc or inverter.commissioned):
        v_nom = float(np.mean(inverter.error_model(v_dc, ts, from_duties=from_duties)[0]))
        if abs(fit.v_err - v_nom) <= max(_MATCH * abs(v_nom), _SIGMAS * fit.se, _MIN_V):
            return None  # the inverter file accounts for it
        nominal = (
            f"; the inverter file's model gives {v_nom:.3g} V: check its dead_time, compensated, "
            "device and drops (or commission it: mhe-qp identify inverter)"
        )
    evidence = (
        "the voltage residual of the model follows the phase-current signs"
        if truth
        else "without truth columns, the voltage residual's harmonics follow the phase-current "
        "signs'"
    )
    if voltage_kind in ("measured", "exact"):
        todo = (
            f"the voltage is declared {voltage_kind}, yet it leaves out what the inverter does: "
            'it looks commanded; set voltage = "commanded" in the inverter file'
        )
    else:
        todo = (
            "the logged voltage is the commanded one, not what the inverter applied: "
            "give the inverter file (--inverter, or --dead-time S) so the estimator's inverter "
            "model removes it, or log the measured voltage"
        )
    if fit.v_err > 0:
        claim = f"{what} is missing from the logged voltage"
    else:  # the logged voltage holds more than the inverter takes off: over-compensated
        claim = (
            f"{what.replace(f'{fit.v_err:.3g}', f'{-fit.v_err:.3g}', 1)} too much is in the "
            "logged voltage (a dead-time compensation larger than the inverter's error: its "
            "nominal dead time too long?)"
        )
    return Finding("inverter", f"{evidence}: {claim}{nominal}; {todo}")


def check_current_sign(
    u: np.ndarray,
    i: np.ndarray,
    theta_e: np.ndarray,
    omega_e: np.ndarray,
    ts: float,
    motor: MotorParams,
) -> Finding | None:
    """``current-sign``: the one-step model fits −i much better than i (truth columns)."""
    e, g, c = zoh_step(motor, ts, omega_e)
    k = np.arange(0, i.size - 1)
    phi = omega_e[k] * np.exp(1j * theta_e[k])

    def rms(x: np.ndarray) -> float:
        r = x[k + 1] - e * x[k] - c[k] * phi - g * u[k]
        return float(np.sqrt(np.nanmean(np.abs(r) ** 2)))

    plus, minus = rms(i), rms(-i)
    if minus < 0.3 * plus:
        return Finding(
            "current-sign",
            f"the one-step model fits {plus / minus:.1f}× better with the currents' sign "
            "flipped: the currents are positive into the inverter; log them positive into the "
            "motor (or flip the sensors' sign in the logger)",
        )
    return None


def abc_sum_findings(stats: AbcSum | None) -> list[Finding]:
    """``phase-currents``: i_a + i_b + i_c far from zero, with the sensor to suspect."""
    if stats is None or stats.rows == 0 or not stats.phase_rms > 0:
        return []
    ratio = stats.rms / stats.phase_rms
    if ratio <= _SUM_LIMIT:
        return []
    flipped = [math.sqrt(f / stats.rows) for f in stats.flipped_sq]
    j = int(np.argmin(flipped))
    if flipped[j] < 0.2 * stats.rms:
        cause = (
            f"i_{'abc'[j]} looks reversed (with its sign flipped the sum is {flipped[j]:.3g} A rms)"
        )
    else:
        cause = "a sensor's gain or offset is off, or a column is not a phase current"
    after = " (after the inverter file's i_offset and i_gain)" if stats.corrected else ""
    return [
        Finding(
            "phase-currents",
            f"i_a + i_b + i_c{after} has rms {stats.rms:.3g} A, {100 * ratio:.3g} % of a phase's "
            f"(worst {stats.worst:.3g} A at line {stats.worst_row}): {cause}; the Clarke "
            "transform drops the sum without a trace: fix the sensor before estimating",
        )
    ]
