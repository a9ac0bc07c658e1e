"""The speed-state MHE's model interface and its window QP (Gauss–Newton, DESIGN §7).

:class:`NonlinearModel` is what :class:`mhe_qp.estimators.speed_mhe.SpeedStateMhe` needs of a
model; :class:`QpLayout` is the fixed sparsity of one window's QP and :func:`window_qp` fills
it: decision z = [x_s … x_k; w_s … w_{k−1}], equality constraints for the dynamics linearised
along a trajectory, cost scaled by r so each current residual has unit weight.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from mhe_qp.qp import Ccs, Qp

__all__ = ["NonlinearModel", "QpLayout", "model_dynamics", "window_qp"]


@runtime_checkable
class NonlinearModel(Protocol):
    """What :class:`SpeedStateMhe` needs of a model (``formulations.nonlinear`` makes one).

    The first two states are the measured currents; ``theta_index`` and ``omega_index`` name
    the angle (rad, f 2π-periodic in it) and speed states; ``theta_index = None`` marks a model
    with no periodic state (nothing is wrapped; θ̂ is then reported as NaN).
    """

    horizon: int
    nx: int
    ts: float
    q_diag: tuple[float, ...]
    r_var: float
    p0_diag: tuple[float, ...]
    theta_index: int | None
    omega_index: int

    def initial_state(self, theta0: float, omega0: float) -> np.ndarray:
        """State a reset starts from (nx,)."""
        ...

    def step(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(f(x_i, u_i) (n, nx), ∂f/∂x (n, nx, nx)) for X (n, nx), U (n, 2)."""
        ...


def model_dynamics(model: NonlinearModel) -> tuple:
    """(model, Q, the noisy states' indices, their variances) of a model."""
    q = np.asarray(model.q_diag, dtype=float)
    noisy = np.flatnonzero(q > 0.0)
    return model, np.diag(q), noisy, q[noisy]


class QpLayout:
    """Fixed sparsity of the window QP for n dynamics steps (values filled per solve).

    z = [x_0 … x_n (nx each); w_0 … w_{n−1} (nw each)]. P is diagonal except the prior block;
    A rows i·nx … (i+1)·nx − 1 hold [−A_i, I, −S] (S selects the noisy states).
    """

    def __init__(self, n: int, nx: int, noisy: np.ndarray) -> None:
        nw = noisy.size
        self.n, self.nx, self.nw = n, nx, nw
        self.n_z = nz = (n + 1) * nx + n * nw
        self.m = n * nx
        # P: dense nx×nx block at the top left, then the diagonal
        rows, cols = np.meshgrid(np.arange(nx), np.arange(nx), indexing="ij")
        pr = np.concatenate([rows.ravel(), np.arange(nx, nz)])
        pc = np.concatenate([cols.ravel(), np.arange(nx, nz)])
        self.P_csc, self.P_perm = _pattern(pr, pc, (nz, nz))
        # A: −A_i (nx×nx) at (i·nx, i·nx), I at (i·nx, (i+1)·nx), −S at (i·nx, wcol)
        ar, ac = [], []
        for i in range(n):
            r0, c0 = i * nx, i * nx
            ar.append((r0 + rows).ravel())
            ac.append((c0 + cols).ravel())
        for i in range(n):
            ar.append(i * nx + np.arange(nx))
            ac.append((i + 1) * nx + np.arange(nx))
        w0 = (n + 1) * nx
        for i in range(n):
            ar.append(i * nx + noisy)
            ac.append(w0 + i * nw + np.arange(nw))
        ar_c = np.concatenate(ar) if ar else np.zeros(0, dtype=np.int64)
        ac_c = np.concatenate(ac) if ac else np.zeros(0, dtype=np.int64)
        self.A_csc, self.A_perm = _pattern(ar_c, ac_c, (self.m, nz))
        self._n_jac = n * nx * nx

    def qp(
        self,
        P_block: np.ndarray,
        diag: np.ndarray,
        q: np.ndarray,
        jac: np.ndarray,
        b: np.ndarray,
    ) -> Qp:
        """The Qp of these values.

        ``P_block`` is the prior block (nx × nx), ``diag`` the diagonal of P after it (z[nx:]),
        ``q`` the linear cost, ``jac`` the Jacobians (n, nx, nx), ``b`` the right-hand side.
        """
        pdata = np.concatenate([P_block.ravel(), diag])[self.P_perm]
        n, nx, nw = self.n, self.nx, self.nw
        adata = np.concatenate([-jac.ravel(), np.ones(n * nx), -np.ones(n * nw)])[self.A_perm]
        P = Ccs((self.n_z, self.n_z), self.P_csc[0], self.P_csc[1], pdata)
        A = Ccs((self.m, self.n_z), self.A_csc[0], self.A_csc[1], adata)
        return Qp(P, q, A, b, b, {"formulation": "speed-state", "horizon": n})


def _pattern(
    rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]
) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """CSC (indptr, indices) of entries (rows, cols) and the permutation into CSC order."""
    order = np.lexsort((rows, cols))
    indptr = np.zeros(shape[1] + 1, dtype=np.int64)
    np.add.at(indptr, cols + 1, 1)
    return (np.cumsum(indptr), rows[order].astype(np.int64)), order


def window_qp(
    layout: QpLayout,
    x_prior: np.ndarray,
    P_prior: np.ndarray,
    Y: np.ndarray,
    X_lin: np.ndarray,
    F: np.ndarray,
    A: np.ndarray,
    r_var: float,
    q_noisy: np.ndarray,
    used: np.ndarray | None = None,
) -> Qp:
    """Gauss–Newton QP of one window, cost multiplied by r (same minimiser).

    Parameters
    ----------
    layout : QpLayout
        Sparsity for n = len(Y) − 1 steps.
    x_prior, P_prior : ndarray (nx,), (nx, nx)
        Arrival prior and its covariance.
    Y : ndarray (n+1, 2)
        Measured currents (A).
    X_lin : ndarray (n+1, nx)
        Linearisation trajectory (only its first n states are used).
    F, A : ndarray (n, nx), (n, nx, nx)
        f and ∂f/∂x at X_lin[:n].
    r_var : float
        Measurement variance (A²).
    q_noisy : ndarray (nw,)
        Process-noise variances of the noisy states.
    used : ndarray of bool (n+1,), optional
        Which measurements enter the cost (False: rejected by the gate); default all.
    """
    n, nx = layout.n, layout.nx
    m = np.ones(n + 1) if used is None else np.asarray(used, dtype=float)
    W0 = r_var * np.linalg.inv(P_prior)
    W0 = 0.5 * (W0 + W0.T)
    Wp = W0.copy()
    W0[0, 0] += m[0]
    W0[1, 1] += m[0]
    cx = np.zeros((n, nx))
    cx[:, :2] = m[1:, None]
    diag = np.concatenate([cx.ravel(), np.tile(r_var / q_noisy, n)])
    q = np.zeros(layout.n_z)
    q[:nx] = -Wp @ x_prior
    qx = q[: (n + 1) * nx].reshape(n + 1, nx)
    qx[:, :2] -= Y * m[:, None]
    b = (F - np.einsum("ijk,ik->ij", A, X_lin[:n])).ravel()
    return layout.qp(W0, diag, q, A, b)
