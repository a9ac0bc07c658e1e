"""The covariance updates of the speed-state MHE: its arrival EKF, gate, ψ_f hold and flip.

:class:`ArrivalUpdates` is a part of :class:`mhe_qp.estimators.speed_mhe.SpeedStateMhe` (a
base class holding no state of its own): the arrival EKF that runs N samples behind the window
(time update, V_err excitation, measurement update), the innovation gate with its head
covariance, the start-up hold of ψ_f and the (θ, ψ_f) → (θ + π, −ψ_f) flip. Each method reads
and writes the estimator's own attributes (``_x_filt``, ``_P_filt``, ``_x_bar``, ``_P_bar``,
``_P_head``, ``_X``).
"""

from __future__ import annotations

import math

import numpy as np

from mhe_qp.estimators.inverter_model import excitation

__all__ = ["PSI_HOLD_SCALE", "ArrivalUpdates"]

#: Variance of ψ_f while it is held, relative to its prior's (``psi_hold``): small enough that
#: the window cannot move ψ_f either (with the prior's own variance, an ungated N = 10 window
#: diverged on bench-c's start-up), large enough for the window QP's prior weight.
PSI_HOLD_SCALE = 1e-6


class ArrivalUpdates:
    """The arrival EKF, gate, ψ_f hold and flip of :class:`~.speed_mhe.SpeedStateMhe`."""

    def _predict_arrival(self, u: np.ndarray) -> None:
        """Time update of the arrival EKF: filtered at s − 1 → prediction at s."""
        F, A = self._dyn.step(self._x_filt[None, :], u[None, :])
        self._x_bar = F[0]
        P = A[0] @ self._P_filt @ A[0].T + self._Q
        self._P_bar = 0.5 * (P + P.T)

    def _excite_arrival(self, y_s: np.ndarray, y_next: np.ndarray) -> None:
        """V_err's random walk over the arrival's step s → s + 1 runs on the sign changes.

        Its variance grows by q_v_err · max(e, floor) (:mod:`~.inverter_model`), the model's
        Q holding the floor's part.
        """
        inv, i = self._inv, self._iv
        P = self._P_bar.copy()
        P[i, i] += inv.q_excess(excitation(y_s, y_next, inv.i_smooth))
        self._P_bar = P

    def _update_arrival(self, y: np.ndarray, used: bool) -> None:
        """Measurement update of the arrival EKF with y_s: prediction at s → filtered at s."""
        P, x = self._P_bar, self._x_bar
        if not used:  # the gate rejected y_s: the prediction stands
            self._x_filt, self._P_filt = x.copy(), P
            return
        S = P[:2, :2] + self._r * np.eye(2)
        K = np.linalg.solve(S, P[:2, :]).T
        x = x + K @ (y - x[:2])  # θ unwrapped: on the window's track (see step)
        P = P - K @ P[:2, :]
        self._x_filt, self._P_filt = x, 0.5 * (P + P.T)

    def _hold_psi(self) -> None:
        """One sample of the start-up hold of ψ_f (``psi_hold``); the last one releases it."""
        i = self._ipsi
        if self._hold_left == 1 and not self.trust.release_ok(self.psi_hold):
            self._hold_left = 2  # released once the start-up transient is over
        self._hold_left -= 1
        mats = ("_P_filt", "_P_bar", "_P_head")
        if self._hold_left == 0:  # released: the prior's variance, ψ_f learned from here
            for name in mats:
                P = getattr(self, name)
                if P is not None:
                    P = P.copy()
                    P[i, i] = self.model.p0_diag[i]
                    setattr(self, name, P)
            return
        psi = self.model.motor.psi_f
        self._X = self._X.copy()
        for x in (self._X, self._x_filt, self._x_bar):
            if x is not None:
                x[..., i] = psi
        for name in mats:
            P = getattr(self, name)
            if P is not None:
                P = P.copy()
                P[i, :] = 0.0
                P[:, i] = 0.0
                P[i, i] = PSI_HOLD_SCALE * self.model.p0_diag[i]
                setattr(self, name, P)

    def _flip(self) -> None:
        """(θ, ψ_f) → (θ + π, −ψ_f) in the window, the arrival EKF and the gate's covariance.

        The two explain the same currents (and, with the load-torque state, the same torque),
        so the window's cost is unchanged; a negative flux is the branch θ + π of the rotor.
        """
        ith, ipsi = self._ith, self._ipsi
        sign = np.ones(self.nx)
        sign[ipsi] = -1.0
        self._X = self._X.copy()
        for x in (self._X, self._x_filt, self._x_bar):
            if x is None:
                continue
            x[..., ith] += math.pi
            x[..., ipsi] = -x[..., ipsi]
        S = np.outer(sign, sign)
        self._P_filt = self._P_filt * S
        if self._P_bar is not None:
            self._P_bar = self._P_bar * S
        if self._P_head is not None:
            self._P_head = self._P_head * S
        self.n_flips += 1

    def _gate(self, y: np.ndarray, x_pred: np.ndarray, P_pred: np.ndarray) -> bool:
        """Innovation gate on y_k (as :class:`~.ekf.Ekf`'s); advances the head covariance.

        The head covariance is an EKF covariance recursion at the window's newest state,
        linearised along the MHE's own prediction; ν = y_k − C x_{k|k−1}, S = C P Cᵀ + r I₂.
        """
        S = P_pred[:2, :2] + self._r * np.eye(2)
        nu = y - x_pred[:2]
        d2 = float(nu @ np.linalg.solve(S, nu))
        self._d2 = d2
        g2 = self.gate * self.gate
        self._score += d2 if d2 < g2 else g2  # as the C's (a NaN d² counts g²)
        if d2 > self.gate * self.gate and self._skips < self.gate_max_skips:
            self._skips += 1
            self.n_gated += 1
            self._P_head = P_pred
            return False
        self._skips = 0
        K = np.linalg.solve(S, P_pred[:2, :]).T
        P = P_pred - K @ P_pred[:2, :]
        self._P_head = 0.5 * (P + P.T)
        return True
