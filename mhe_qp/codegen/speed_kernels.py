"""The numerical kernels of the speed-state MHE's C, as CasADi Functions (issue 9 item 6, issue 10).

The window QP of :class:`mhe_qp.speed_mhe.SpeedStateMhe` (Gauss–Newton, linearised at X_lin),

    min ½‖x_0 − x̄‖²_{P̄⁻¹} + ½Σ_i m_i‖y_i − C x_i‖²_{1/r} + ½Σ_i ‖w_i‖²_{Q⁻¹}
    s.t. x_{i+1} = F_i + A_i (x_i − X_lin,i) + w_i,   F_i = f(X_lin,i, u_i), A_i = ∂f/∂x,

is an OCP QP with noise on every state (Q diagonal, > 0), m_i ∈ {0, 1} the innovation gate.
Its minimiser is computed by the forward (dual) Riccati recursion — a Kalman filter along the
window — and the backward Rauch–Tung–Striebel pass, O(N) in 4×4 (5×5 with ψ_f) blocks:

    forward   x⁻_0 = x̄, P⁻_0 = P̄; update with y_0 → x_0|0, P_0|0; per stage i:
              G_i = P_i|i A_iᵀ, x⁻_{i+1} = F_i + A_i (x_i|i − X_lin,i), P⁻_{i+1} = A_i G_i + Q,
              P⁻_{i+1} = L D Lᵀ, update with y_{i+1} (if m_{i+1}) → x_{i+1|i+1}, P_{i+1|i+1};
    backward  x̂_n = x_n|n;  x̂_i = x_i|i + G_i (P⁻_{i+1})⁻¹ (x̂_{i+1} − x⁻_{i+1}).

In exact arithmetic this is the QP's minimiser (the KKT system's solution; the noise w_i is not
needed by the estimator and is not formed); only the covariances of the filter are kept, never
an inverse. Each stage is one generated Function: the model step f and its Jacobian (sin, cos of
θ and ωT_s) with the measurement update, CSE'd and with the sparsity of ∂f/∂x and the constants
(e^{−aT_s}, T_s) folded at generation time. Covariances are packed upper triangles, row by row.

The arrival EKF (N samples behind the window) and the innovation gate are Functions of the same
pieces: :func:`predict` (time update), :func:`update` (measurement update), :func:`gate`.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["kernel_functions", "n_packed", "packed_index"]


def n_packed(nx: int) -> int:
    """Entries of a packed symmetric nx × nx matrix."""
    return nx * (nx + 1) // 2


def packed_index(a: int, b: int, nx: int) -> int:
    """Index of (a, b) in the packed upper triangle (row by row)."""
    a, b = min(a, b), max(a, b)
    return a * nx - a * (a - 1) // 2 + (b - a)


def _unpack(p: ca.SX, nx: int) -> ca.SX:
    M = ca.SX(nx, nx)
    for a in range(nx):
        for b in range(nx):
            M[a, b] = p[packed_index(a, b, nx)]
    return M


def _pack(M: ca.SX, nx: int) -> ca.SX:
    """The upper triangle of M (which the caller knows is symmetric)."""
    return ca.vertcat(*[M[a, b] for a in range(nx) for b in range(a, nx)])


def _measurement_update(x: ca.SX, P: ca.SX, y: ca.SX, m: ca.SX, r: float, nx: int):
    """x, P after y = C x + v (C = [I₂ 0], var r), weighted by m ∈ {0, 1} (0 leaves them)."""
    s00, s01, s11 = P[0, 0] + r, P[0, 1], P[1, 1] + r
    det = s00 * s11 - s01 * s01
    i00, i01, i11 = s11 / det, -s01 / det, s00 / det
    nu0, nu1 = y[0] - x[0], y[1] - x[1]
    K = ca.SX(nx, 2)
    for a in range(nx):
        K[a, 0] = m * (P[a, 0] * i00 + P[a, 1] * i01)
        K[a, 1] = m * (P[a, 0] * i01 + P[a, 1] * i11)
    x_new = ca.vertcat(*[x[a] + (K[a, 0] * nu0 + K[a, 1] * nu1) for a in range(nx)])
    P_new = ca.SX(nx, nx)
    for a in range(nx):
        for b in range(a, nx):
            P_new[a, b] = P[a, b] - (K[a, 0] * P[0, b] + K[a, 1] * P[1, b])
            P_new[b, a] = P_new[a, b]
    return x_new, P_new


def _ldl(P: ca.SX, nx: int):
    """P = L D Lᵀ: the strict lower L row by row, 1/D and D (the pivots, checked in C)."""
    L = [[None] * nx for _ in range(nx)]
    d, dinv = [], []
    for j in range(nx):
        dj = P[j, j]
        for k in range(j):
            dj = dj - L[j][k] * L[j][k] * d[k]
        d.append(dj)
        dinv.append(1 / dj)
        for i in range(j + 1, nx):
            acc = P[i, j]
            for k in range(j):
                acc = acc - L[i][k] * L[j][k] * d[k]
            L[i][j] = acc * dinv[j]
    low = [L[i][j] for i in range(nx) for j in range(i)]
    return ca.vertcat(*low), ca.vertcat(*dinv), ca.vertcat(*d)


def _ldl_solve(low: ca.SX, dinv: ca.SX, b: ca.SX, nx: int) -> ca.SX:
    L = {}
    k = 0
    for i in range(nx):
        for j in range(i):
            L[(i, j)] = low[k]
            k += 1
    z = [None] * nx
    for i in range(nx):
        acc = b[i]
        for j in range(i):
            acc = acc - L[(i, j)] * z[j]
        z[i] = acc
    z = [z[i] * dinv[i] for i in range(nx)]
    for i in range(nx - 1, -1, -1):
        acc = z[i]
        for j in range(i + 1, nx):
            acc = acc - L[(j, i)] * z[j]
        z[i] = acc
    return ca.vertcat(*z)


def kernel_functions(model, prefix: str) -> dict[str, ca.Function]:
    """The CasADi Functions the generated ``<prefix>.c`` calls (names ``<prefix>_k<kernel>``).

    Parameters
    ----------
    model : formulations.nonlinear.NonlinearModel
        Every entry of ``q_diag`` > 0.
    prefix : str
        C prefix.

    Returns
    -------
    dict of ca.Function
        ``model`` (x, u) → f; ``predict`` (x, P, u) → (f, A P Aᵀ + Q); ``update``
        (x, P, y, m) → (x, P) measured; ``gate`` (y, x, P) → (d², P measured);
        ``fwd`` (x_i|i, P_i|i, X_lin,i, u_i, y_{i+1}, m_{i+1}) → (G_i, x⁻_{i+1}, L, 1/D, D of
        P⁻_{i+1}, x_{i+1|i+1}, P_{i+1|i+1}); ``bwd`` (x̂_{i+1}, x⁻_{i+1}, L, 1/D, G_i, x_i|i)
        → x̂_i.
    """
    nx, npk = model.nx, n_packed(model.nx)
    Q = [float(q) for q in model.q_diag]
    r = float(model.r_var)
    x, xl = ca.SX.sym("x", nx), ca.SX.sym("x_lin", nx)
    u, y, m = ca.SX.sym("u", 2), ca.SX.sym("y", 2), ca.SX.sym("m")
    Pp = ca.SX.sym("P", npk)
    P = _unpack(Pp, nx)

    def f_and_A(z):
        fz, Az = model.step_function(z, u)  # the model's own step and Jacobian, inlined
        return fz, Az

    def propagate(A, Pm):
        G = ca.mtimes(Pm, A.T)
        Pn = ca.mtimes(A, G)
        for a in range(nx):
            Pn[a, a] = Pn[a, a] + Q[a]
        return G, Pn

    out = {}
    fx, Ax = f_and_A(x)
    out["model"] = ca.Function(f"{prefix}_kmodel", [x, u], [fx], ["x", "u"], ["f"])
    _, Pn = propagate(Ax, P)
    out["predict"] = ca.Function(
        f"{prefix}_kpredict", [x, Pp, u], [fx, _pack(Pn, nx)], ["x", "P", "u"], ["f", "P_next"]
    )
    xu, Pu = _measurement_update(x, P, y, m, r, nx)
    out["update"] = ca.Function(
        f"{prefix}_kupdate",
        [x, Pp, y, m],
        [xu, _pack(Pu, nx)],
        ["x", "P", "y", "m"],
        ["x_upd", "P_upd"],
    )
    # gate: Mahalanobis d² of y − C x against S = C P Cᵀ + r I₂, and P measured
    s00, s01, s11 = P[0, 0] + r, P[0, 1], P[1, 1] + r
    nu0, nu1 = y[0] - x[0], y[1] - x[1]
    det = s00 * s11 - s01 * s01
    d2 = (s11 * nu0 * nu0 - 2 * s01 * nu0 * nu1 + s00 * nu1 * nu1) / det
    _, Pg = _measurement_update(x, P, y, ca.SX(1), r, nx)
    out["gate"] = ca.Function(
        f"{prefix}_kgate", [y, x, Pp], [d2, _pack(Pg, nx)], ["y", "x", "P"], ["d2", "P_upd"]
    )
    # one forward stage of the window
    fl, Al = f_and_A(xl)
    G, Pm = propagate(Al, P)
    xm = fl + ca.mtimes(Al, x - xl)
    low, dinv, piv = _ldl(Pm, nx)
    xn, Pn2 = _measurement_update(xm, Pm, y, m, r, nx)
    out["fwd"] = ca.Function(
        f"{prefix}_kfwd",
        [x, Pp, xl, u, y, m],
        ca.cse([ca.vec(G), xm, low, dinv, piv, xn, _pack(Pn2, nx)]),
        ["x", "P", "x_lin", "u", "y", "m"],
        ["G", "x_pred", "L", "dinv", "d", "x_next", "P_next"],
    )
    # one backward (RTS) stage
    xs, xp = ca.SX.sym("xs_next", nx), ca.SX.sym("x_pred", nx)
    lo = ca.SX.sym("L", nx * (nx - 1) // 2)
    di = ca.SX.sym("dinv", nx)
    Gs = ca.SX.sym("G", nx * nx)
    t = _ldl_solve(lo, di, xs - xp, nx)
    xb = x + ca.mtimes(ca.reshape(Gs, nx, nx), t)
    out["bwd"] = ca.Function(
        f"{prefix}_kbwd",
        [xs, xp, lo, di, Gs, x],
        [xb],
        ["xs_next", "x_pred", "L", "dinv", "G", "x"],
        ["xs"],
    )
    return out
