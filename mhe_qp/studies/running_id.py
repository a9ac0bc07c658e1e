"""ψ_f and R from a running log without θ, jointly with the estimator's speed.

No encoder: the estimator (the configuration's, with the nominal motor) gives ω̂; the
back-EMF of the stator equation (DESIGN §2),

    e_k(R) = u_k − R (i_k + i_{k+1})/2 − L (i_{k+1} − i_k)/T_s,     |e| = |ω| ψ_f,

does not need θ: only its magnitude is used. Over windows of ``window_s`` (default 20 ms),
E_w(R) = mean |e_k(R)| and Ω_w = mean |ω̂_k|; (R, ψ_f) minimise Σ_w (E_w(R) − ψ_f Ω_w)² by
Gauss–Newton from the nominal values (L is the motor file's: a standstill value). Windows
are used only with enough excitation: |ω̂| above ``min_speed_frac`` of the rated speed over
the whole window and no reversal in it.

Confidence intervals: 95 %, ±1.96 σ̂ √diag((JᵀJ)⁻¹) with σ̂² the residual variance over the
windows (windows of 20 ms are taken as independent). A parameter is *identifiable* when its
interval is within ±``max_rel_ci`` (default 5 %) of its value. R is informed only when the
current's magnitude changes against the speed (a load or speed change; the relative spread of
|ī|/Ω̂ over the windows must reach :data:`MIN_SPREAD`, 10 %, since the speed's ripple and the
noise alone can fake a well-conditioned fit): at one constant
current and speed R i and the back-EMF cannot be told apart, the 2×2 problem is singular
and R is reported as not identifiable; ψ_f is then fitted alone with R fixed at the motor
file's value (and says so).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mhe_qp.errors import InvalidDataError

__all__ = ["ParamEstimate", "RunningFit", "fit_running"]

_Z95 = 1.959963984540054
#: Least relative spread of |i|/ω over the windows for R to be fitted (-).
MIN_SPREAD = 0.10


@dataclass(frozen=True)
class ParamEstimate:
    """One parameter of :func:`fit_running`.

    Attributes
    ----------
    name : str
        ``R`` or ``psi_f``.
    value : float or None
        The estimate (Ω or Wb); None when not identifiable.
    ci95 : float
        Half-width of the 95 % interval (Ω or Wb; ∞ when singular).
    identifiable : bool
        Whether ``ci95`` is within the relative bound.
    note : str
        How it was fitted, or why it is not reported.
    """

    name: str
    value: float | None
    ci95: float
    identifiable: bool
    note: str


@dataclass(frozen=True)
class RunningFit:
    """Result of :func:`fit_running`: the parameters and the windows used."""

    R: ParamEstimate
    psi_f: ParamEstimate
    windows: int
    windows_total: int
    residual_rms_v: float


def _windows(e0, ib, om, n_w, w_min):
    m = e0.shape[0] // n_w
    sl = slice(0, m * n_w)
    om_w = om[sl].reshape(m, n_w)
    ok = (np.abs(om_w).min(axis=1) > w_min) & (
        np.sign(om_w).min(axis=1) == np.sign(om_w).max(axis=1)
    )
    return m, ok, e0[sl].reshape(m, n_w), ib[sl].reshape(m, n_w), np.abs(om_w).mean(axis=1)


def _residual(e0w, ibw, om_w, R: float, psi: float):
    """(residual per window, Jacobian over (R, ψ_f)) of E_w(R) − ψ_f Ω_w."""
    e = e0w - R * ibw
    ae = np.abs(e)
    dE = (-(np.conj(e) * ibw).real / np.maximum(ae, 1e-12)).mean(axis=1)
    return ae.mean(axis=1) - psi * om_w, np.column_stack([dE, -om_w])


def _joint(e0w, ibw, om_w, R: float, psi: float):
    """Gauss–Newton on (R, ψ_f): R, ψ_f, the residual and the 95 % half-widths (∞: singular)."""
    for _ in range(20):
        r, J = _residual(e0w, ibw, om_w, R, psi)
        step, *_ = np.linalg.lstsq(J, -r, rcond=None)
        R, psi = R + float(step[0]), psi + float(step[1])
        if np.abs(step).max() < 1e-12 * max(1.0, abs(R)):
            break
    r, J = _residual(e0w, ibw, om_w, R, psi)
    s2 = float(r @ r) / max(r.size - 2, 1)
    sv = np.linalg.svd(J / np.sqrt((J**2).sum(axis=0)), compute_uv=False)
    if not sv[-1] > 0 or sv[0] / sv[-1] > 1e8:
        return R, psi, r, np.full(2, math.inf)
    return R, psi, r, _Z95 * np.sqrt(s2 * np.diag(np.linalg.inv(J.T @ J)))


def _psi_alone(
    e0w: np.ndarray, ibw: np.ndarray, om_w: np.ndarray, R0: float, joint: tuple, max_rel_ci: float
) -> tuple[ParamEstimate, ParamEstimate, np.ndarray]:
    """ψ_f fitted with R fixed at the motor file's ``R0`` (Ω), when the joint fit cannot give R.

    ``joint`` is the joint fit's (R Ω, R's 95 % half-width Ω, the |i|/ω spread), which say why R
    is not identifiable. Returns R's and ψ_f's estimates and the residual per window (V).
    """
    R, ci_r, spread = joint
    E = (np.abs(e0w - R0 * ibw)).mean(axis=1)  # ψ_f alone, R fixed at the motor file's
    psi = float(E @ om_w / (om_w @ om_w))
    r = E - psi * om_w
    ci_psi = _Z95 * math.sqrt(float(r @ r) / max(r.size - 1, 1) / float(om_w @ om_w))
    why = (
        f"|i|/ω spread {spread:.0%} < {MIN_SPREAD:.0%}"
        if spread < MIN_SPREAD
        else "a singular problem"
        if not math.isfinite(ci_r)
        else f"95 % CI ±{ci_r / abs(R):.0%}"
    )
    r_est = ParamEstimate(
        "R",
        None,
        float(ci_r),
        False,
        f"not identifiable from this log ({why}): the current does not change against the "
        "speed; record a load or speed change, or identify R at standstill",
    )
    psi_est = ParamEstimate(
        "psi_f",
        psi,
        ci_psi,
        bool(ci_psi <= max_rel_ci * abs(psi)),
        f"fitted with R fixed at {R0:g} Ω",
    )
    return r_est, psi_est, r


def fit_running(
    i: np.ndarray,
    u: np.ndarray,
    omega_hat: np.ndarray,
    ts: float,
    *,
    R0: float,
    L: float,
    psi0: float,
    rated_omega_e: float,
    window_s: float = 0.02,
    min_speed_frac: float = 0.05,
    max_rel_ci: float = 0.05,
) -> RunningFit:
    """Fit ψ_f and R on a running log without θ (module docstring).

    Parameters
    ----------
    i, u : ndarray (n, 2)
        i_α, i_β at t_k (A); u_α, u_β averaged over [t_k, t_{k+1}) (V).
    omega_hat : ndarray (n,)
        The estimator's electrical speed (rad/s).
    ts : float
        Sample time (s).
    R0, L, psi0 : float
        The motor file's R (Ω), L (H), ψ_f (Wb): L is used, R0 and ψ0 start the fit.
    rated_omega_e : float
        Rated electrical speed (rad/s), for the excitation threshold.
    window_s : float
        Window length (s).
    min_speed_frac : float
        Windows need |ω̂| above this share of the rated speed throughout.
    max_rel_ci : float
        Relative half-width of the 95 % interval within which a parameter is reported.

    Raises
    ------
    InvalidDataError
        If fewer than 10 windows have enough speed (the log says nothing about ψ_f).
    """
    i = np.asarray(i, float)
    u = np.asarray(u, float)
    ic = i[:, 0] + 1j * i[:, 1]
    uc = u[:, 0] + 1j * u[:, 1]
    ib = 0.5 * (ic[:-1] + ic[1:])
    e0 = uc[:-1] - L * np.diff(ic) / ts  # e(R) = e0 − R ī
    n_w = max(2, round(window_s / ts))
    m, ok, e0w, ibw, om_w = _windows(
        e0, ib, np.asarray(omega_hat, float)[:-1], n_w, min_speed_frac * rated_omega_e
    )
    if ok.sum() < 10:
        raise InvalidDataError(
            f"identify running: {int(ok.sum())} of {m} windows of {window_s * 1e3:g} ms turn "
            f"faster than {min_speed_frac:.0%} of the rated speed; need at least 10 (record "
            "the motor running)"
        )
    e0w, ibw, om_w = e0w[ok], ibw[ok], om_w[ok]
    R, psi, r, ci = _joint(e0w, ibw, om_w, float(R0), float(psi0))
    # R needs |i|/ω to change between windows; noise and speed ripple alone fake a fit
    x = np.abs(ibw).mean(axis=1) / om_w
    spread = float(x.std() / x.mean()) if x.mean() > 0 else 0.0
    r_ok = bool(ci[0] <= max_rel_ci * abs(R)) and R > 0 and spread >= MIN_SPREAD
    if r_ok:
        psi_est = ParamEstimate(
            "psi_f",
            psi,
            float(ci[1]),
            bool(ci[1] <= max_rel_ci * abs(psi)),
            "fitted jointly with R",
        )
        r_est = ParamEstimate("R", R, float(ci[0]), True, "fitted jointly with psi_f")
    else:
        r_est, psi_est, r = _psi_alone(e0w, ibw, om_w, float(R0), (R, ci[0], spread), max_rel_ci)
        psi = psi_est.value
    if not psi_est.identifiable:
        psi_est = ParamEstimate(
            "psi_f",
            None,
            psi_est.ci95,
            False,
            f"not identifiable from this log (95 % CI ±{psi_est.ci95 / abs(psi):.0%})",
        )
    return RunningFit(r_est, psi_est, int(ok.sum()), int(m), math.sqrt(float(r @ r) / r.size))
