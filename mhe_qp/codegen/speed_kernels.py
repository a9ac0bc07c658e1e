"""The numerical kernels of the speed-state MHE's C, as CasADi Functions (issue 9 item 6, issue 10).

The window QP of :class:`mhe_qp.estimators.speed_mhe.SpeedStateMhe` (Gauss–Newton, linearised at
X_lin),

    min ½‖x_0 − x̄‖²_{P̄⁻¹} + ½Σ_i m_i‖y_i − C x_i‖²_{1/r} + ½Σ_i ‖w_i‖²_{Q⁻¹}
    s.t. x_{i+1} = F_i + A_i (x_i − X_lin,i) + w_i,   F_i = f(X_lin,i, u_i), A_i = ∂f/∂x,

is an OCP QP with noise on every state (Q diagonal, > 0), m_i ∈ {0, 1} the innovation gate.
Its minimiser is computed by the forward (dual) Riccati recursion — a Kalman filter along the
window — and a backward modified Bryson–Frazier pass, O(N) in nx × nx blocks:

    forward   x⁻_0 = x̄, P⁻_0 = P̄; update with y_0 → x_0|0, P_0|0; per stage i:
              x⁻_{i+1} = F_i + A_i (x_i|i − X_lin,i), P⁻_{i+1} = A_i P_i|i A_iᵀ + Q,
              update with y_{i+1} (if m_{i+1}): S, K_{i+1}, e_{i+1} = m S⁻¹ ν
              → x_{i+1|i+1}, P_{i+1|i+1};
    backward  x̂_n = x_n|n, λ_n = Cᵀ e_n; per stage i = n − 1 … 0:
              μ = A_iᵀ λ_{i+1}, x̂_i = x_i|i + P_i|i μ, λ_i = μ − Cᵀ (K_iᵀ μ − e_i).

λ_{i+1} is (P⁻_{i+1})⁻¹ (x̂_{i+1} − x⁻_{i+1}), so x̂ are the Rauch–Tung–Striebel smoother's
states; in exact arithmetic this is the QP's minimiser (the KKT system's solution; the noise w_i
is not needed by the estimator and is not formed). Only the 2 × 2 innovation covariance S is
inverted, never a predicted covariance. Each stage is one generated Function: the model step f
and its Jacobian (sin, cos of θ and ωT_s, an input of the ``exact`` forward stage that the C
computes with its own reduction and polynomials) with the measurement update, CSE'd and with the
sparsity of ∂f/∂x and the constants (e^{−aT_s}, T_s) folded at generation time (the backward
stage takes only the entries of A_i that are not constants). A P Aᵀ is formed as its upper
triangle. Covariances are packed upper triangles, row by row.

The arrival EKF (N samples behind the window) and the innovation gate are Functions of the same
pieces: :func:`predict` (time update), :func:`update` (measurement update), :func:`gate`.
Their C is written by :func:`~mhe_qp.codegen.speed_kernels_c.kernel_c` (re-exported here).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import casadi as ca
import numpy as np

from mhe_qp.codegen.speed_kernels_c import RUNTIME_INPUT, kernel_c

__all__ = ["RUNTIME_INPUT", "kernel_c", "kernel_functions", "n_packed", "packed_index"]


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


def _measurement_update(
    x: ca.SX, P: ca.SX, y: ca.SX, m: ca.SX, r: float, nx: int, *, joseph: bool = False
):
    """x, P after y = C x + v (C = [I₂ 0], var r), weighted by m ∈ {0, 1} (0 leaves them).

    Also returns the gain K (nx × 2, times m), e = m S⁻¹ ν (the smoother's measurement term)
    and S₀₀, det S of S = C P Cᵀ + r I₂ (both > 0 for a definite S, checked in C).

    ``joseph``: P in the Joseph form (I − K C) P (I − K C)ᵀ + r K Kᵀ, written M − (M Cᵀ − r K) Kᵀ
    with M = (I − K C) P. M Cᵀ − r K is 0 in exact arithmetic; its rounding is the first-order
    correction that keeps P where P − K C P cancels (C P Cᵀ ≫ r, as from P₀ at start-up: in
    single precision the plain form loses the covariance's small directions there).
    """
    s00, s01, s11 = P[0, 0] + r, P[0, 1], P[1, 1] + r
    det = s00 * s11 - s01 * s01
    md = m / det
    i00, i01, i11 = s11 * md, -s01 * md, s00 * md  # m S⁻¹
    nu0, nu1 = y[0] - x[0], y[1] - x[1]
    K = ca.SX(nx, 2)
    for a in range(nx):
        K[a, 0] = P[a, 0] * i00 + P[a, 1] * i01
        K[a, 1] = P[a, 0] * i01 + P[a, 1] * i11
    x_new = ca.vertcat(*[x[a] + (K[a, 0] * nu0 + K[a, 1] * nu1) for a in range(nx)])

    def m_ab(a: int, b: int) -> ca.SX:
        return P[a, b] - (K[a, 0] * P[0, b] + K[a, 1] * P[1, b])

    res = [[m_ab(a, c) - r * K[a, c] for c in range(2)] for a in range(nx)] if joseph else None
    P_new = ca.SX(nx, nx)
    for a in range(nx):
        for b in range(a, nx):
            P_new[a, b] = m_ab(a, b)
            if res is not None:
                P_new[a, b] -= res[a][0] * K[b, 0] + res[a][1] * K[b, 1]
            P_new[b, a] = P_new[a, b]
    e = ca.vertcat(i00 * nu0 + i01 * nu1, i01 * nu0 + i11 * nu1)
    piv = ca.vertcat(s00, det)
    return x_new, P_new, K, e, piv


def _exact_step_and_jacobian(
    model, x: ca.SX, u: ca.SX, trig: ca.SX | None = None
) -> tuple[ca.SX, ca.SX]:
    """f(x, u) and A = ∂f/∂x of the ``exact`` model step, the derivatives written out.

    ``trig`` = (cos θ, sin θ, cos ωT_s, sin ωT_s) given by the caller (the generated C computes
    them, see ``mhe_sincos``); None: cos and sin of x here.

    f is :func:`formulations.nonlinear.step_expressions`' (the same operations); A is its
    Jacobian from the complex form: with M(ω) = (e^{jωT_s} − E)/(a + jω) and
    p = e^{jθ} M, ∂p/∂θ = j p and ∂M/∂ω = j (T_s e^{jωT_s} − M)/(a + jω) (the AD Jacobian
    repeats the quotient rule through both parts). Checked against the model's
    ``step_function`` by :func:`_check_step`.
    """
    motor, ts = model.motor, model.ts
    flux, load = model.flux_state, bool(getattr(model, "load_state", False))
    mech = load and bool(getattr(model, "mechanical", True))  # ω from the torque
    ia, ib, th, w = x[0], x[1], x[2], x[3]
    psi = x[4] if flux else motor.psi_f
    ua, ub, R, jd, iv, v_err = _applied_voltage(model, x, ia, ib, u)
    L = motor.L
    a = R / L
    b = psi / L
    if trig is None:
        ct, st, cw, sw = ca.cos(th), ca.sin(th), ca.cos(w * ts), ca.sin(w * ts)
    else:
        ct, st, cw, sw = trig[0], trig[1], trig[2], trig[3]
    E = math.exp(-a * ts)
    G = (1.0 - E) / R
    p_re, p_im, r_re, r_im = _rotated_response(a, w, ts, E, (ct, st, cw, sw))
    ia_n = E * ia + G * ua + b * w * p_im
    ib_n = E * ib + G * ub - b * w * p_re
    A = _current_jacobian(model, E, b, w, (p_re, p_im, r_re, r_im))
    if jd is not None:
        _inverter_jacobian(A, jd, E, G, iv)
    t_load = x[5 if flux else 4] if load else None
    w_n = _mechanical_step(A, model, ia, ib, w, psi, ct, st, t_load) if mech else w
    out = [ia_n, ib_n, th + w * ts, w_n]
    if flux:
        out.append(psi)
    if load:
        out.append(t_load)
    if iv is not None:
        out.append(v_err)
    return ca.vertcat(*out), A


def _applied_voltage(model, x: ca.SX, ia: ca.SX, ib: ca.SX, u: ca.SX):
    """The applied voltage u − Δu(i) and the series resistance R (+ r_inv) of the step.

    Returns (u_α, u_β, R (Ω), the derivatives of Δu from :func:`_inverter_terms` or None,
    the index of the V_err state or None, V_err (V; None without the inverter model)).
    """
    R = model.motor.R
    inv = getattr(model, "inverter", None)
    iv = getattr(model, "v_err_index", None)
    ua, ub, jd, v_err = u[0], u[1], None, None
    if inv is not None:  # the applied voltage u − Δu(i) and the series resistance r_inv
        v_err = x[iv] if iv is not None else inv.v_err
        du_a, du_b, jd = _inverter_terms(ia, ib, v_err, inv.i_smooth)
        ua, ub = ua - du_a, ub - du_b
        R = R + inv.r_inv
    return ua, ub, R, jd, iv, v_err


def _rotated_response(a: float, w: ca.SX, ts: float, E: float, cs: tuple):
    """The rotated responses p = e^{jθ} M, r = e^{jθ} q: M = (e^{jωT_s} − E)/(a + jω), M' = j q.

    ``a`` = R/L (1/s), ``w`` = ω (rad/s), ``ts`` = T_s (s), ``E`` = e^{−aT_s}, ``cs`` =
    (cos θ, sin θ, cos ωT_s, sin ωT_s). Returns (Re p, Im p, Re r, Im r) (s).
    """
    ct, st, cw, sw = cs
    den = a * a + w * w
    m_re = ((cw - E) * a + sw * w) / den
    m_im = (sw * a - (cw - E) * w) / den
    p_re = ct * m_re - st * m_im
    p_im = st * m_re + ct * m_im
    # ∂M/∂ω = j q, q = (T_s e^{jωT_s} − M)/(a + jω); e^{jθ} ∂M/∂ω = j e^{jθ} q = r
    d_re, d_im = ts * cw - m_re, ts * sw - m_im
    q_re = (d_re * a + d_im * w) / den
    q_im = (d_im * a - d_re * w) / den
    r_re = -(ct * q_im + st * q_re)
    r_im = ct * q_re - st * q_im
    return p_re, p_im, r_re, r_im


def _current_jacobian(model, E: float, b: ca.SX, w: ca.SX, pr: tuple) -> ca.SX:
    """A = ∂f/∂x without the inverter's and the torque's terms (nx × nx, structurally sparse).

    ``E`` = e^{−aT_s}, ``b`` = ψ/L (Wb/H), ``w`` = ω (rad/s), ``pr`` = (Re p, Im p, Re r,
    Im r) of :func:`_rotated_response`. The current rows, θ's, and 1 on the other diagonal.
    """
    nx, ts, L = model.nx, model.ts, model.motor.L
    p_re, p_im, r_re, r_im = pr
    bw = b * w
    A = ca.SX(nx, nx)
    A[0, 0] = E
    A[1, 1] = E
    A[0, 2] = bw * p_re
    A[1, 2] = bw * p_im
    A[0, 3] = b * p_im + bw * r_im
    A[1, 3] = -(b * p_re + bw * r_re)
    A[2, 2] = 1.0
    A[2, 3] = ts
    A[3, 3] = 1.0
    for k in range(4, nx):
        A[k, k] = 1.0
    if model.flux_state:
        A[0, 4] = w * p_im / L
        A[1, 4] = -(w * p_re / L)
    return A


def _inverter_jacobian(A: ca.SX, jd: tuple, E: float, G: float, iv: int | None) -> None:
    """Add −G ∂Δu/∂(i_α, i_β, V_err) to the current rows of A (in place).

    ``jd`` = ((j_αα, j_αβ, j_ββ), ∂Δu/∂V) of :func:`_inverter_terms`, ``G`` = (1 − E)/R
    (1/Ω), ``iv`` the V_err state's index (None: V_err fixed). Δu depends on nothing else.
    """
    (j_aa, j_ab, j_bb), (c_a, c_b) = jd
    A[0, 0] = E - G * j_aa
    A[1, 1] = E - G * j_bb
    A[0, 1] = A[1, 0] = -(G * j_ab)
    if iv is not None:
        A[0, iv] = -(G * c_a)
        A[1, iv] = -(G * c_b)


def _mechanical_step(
    A: ca.SX, model, ia: ca.SX, ib: ca.SX, w: ca.SX, psi, ct: ca.SX, st: ca.SX, t_load: ca.SX
) -> ca.SX:
    """ω after one step of the torque balance, its row of A written in place.

    ω_next = ω + T_s p (1.5 p ψ i_q − T_L)/J with i_q = −i_α sin θ + i_β cos θ (``ct``, ``st``
    = cos θ, sin θ; ``psi`` the ψ_f state or the motor's ψ_f (Wb), ``t_load`` T_L (N m)).
    """
    motor, ts, flux = model.motor, model.ts, model.flux_state
    p = motor.pole_pairs
    iq = -ia * st + ib * ct
    w_n = w + ts * p * (1.5 * p * psi * iq - t_load) / motor.J
    c = ts * p * 1.5 * p / motor.J
    cpsi = c * psi
    A[3, 0] = -(cpsi * st)
    A[3, 1] = cpsi * ct
    A[3, 2] = -(cpsi * (ia * ct + ib * st))
    if flux:
        A[3, 4] = c * iq
    A[3, 5 if flux else 4] = -(ts * p / motor.J)
    return w_n


def _inverter_terms(ia: ca.SX, ib: ca.SX, v: ca.SX | float, i0: float):
    """Δu_αβ of :func:`~mhe_qp.estimators.inverter_model.delta_u_ab` and its derivatives.

    Per phase r = 1/√(i² + i_0²), s = i r, ds/di = i_0² r³; through the Clarke transforms
    ∂Δu/∂i_αβ = V [[(2 d_a + (d_b + d_c)/2)/3, (d_c − d_b)/(2√3)], [same, (d_b + d_c)/2]]
    (symmetric) and ∂Δu/∂V = Clarke(s). Returns (Δu_α, Δu_β, ((j_αα, j_αβ, j_ββ), ∂Δu/∂V)).
    """
    h = 0.5 * math.sqrt(3.0)
    s, d = [], []
    for c in (ia, -0.5 * ia + h * ib, -0.5 * ia - h * ib):
        r = 1.0 / ca.sqrt(c * c + i0 * i0)
        s.append(c * r)
        d.append((i0 * i0) * (r * r * r))
    c_a = (2.0 * s[0] - s[1] - s[2]) / 3.0
    c_b = (s[1] - s[2]) / math.sqrt(3.0)
    j_aa = v * ((2.0 * d[0] + 0.5 * (d[1] + d[2])) / 3.0)
    j_ab = v * ((d[2] - d[1]) / (2.0 * math.sqrt(3.0)))
    j_bb = v * (0.5 * (d[1] + d[2]))
    return v * c_a, v * c_b, ((j_aa, j_ab, j_bb), (c_a, c_b))


def _check_step(model, step: ca.Function) -> None:
    """Raise if ``step`` (x, u) → (f, A) is not the model's ``step_function`` (rel. 1e-10)."""
    rng = np.random.default_rng(0)
    nx = model.nx
    for _ in range(8):
        x = rng.normal(size=nx) * [5.0, 5.0, 3.0, 800.0, *[0.1] * (nx - 4)]
        uu = rng.normal(size=2) * 50.0
        for got, want in zip(step(x, uu), model.step_function(x, uu), strict=True):
            got, want = np.asarray(got), np.asarray(want)
            if not np.allclose(got, want, rtol=1e-10, atol=1e-10 * np.abs(want).max()):
                raise AssertionError(
                    "the kernels' step and Jacobian differ from the model's step_function"
                )


def kernel_functions(
    model, prefix: str, *, joseph: bool = False, runtime: bool = False
) -> dict[str, ca.Function]:
    """The CasADi Functions the generated ``<prefix>.c`` calls (names ``<prefix>_k<kernel>``).

    Parameters
    ----------
    model : formulations.nonlinear.NonlinearModel
        Every entry of ``q_diag`` > 0.
    prefix : str
        C prefix.
    joseph : bool
        The arrival EKF's and the gate's measurement updates (``update``, ``gate``) in the
        Joseph form (:func:`_measurement_update`), as the float build has them: the same
        covariance in exact arithmetic, at about 410 more instructions a step on the
        Cortex-M4F (10 % at N = 2). From P₀, their current variances are 10²–10⁴ × r, and in
        single precision the plain form's P − K C P cancels: on bench-c's start-up at
        1000 rpm from θ0 = 0, where the gate lets in samples 14–110 σ off, it left P̄'s
        correlations 17 % wrong, and θ̂ 17° from the double build's (0.21° in the Joseph
        form). The window's forward stages keep the plain form (their P is small by then).
    runtime : bool
        Q and r an input, ``prm`` = (q_0 … q_{nx−1}, r), the last of ``predict``, ``update``,
        ``gate``, ``fwd`` and ``fwd_c`` (the kernels of the run-time weights build,
        :data:`RUNTIME_INPUT`); default: compiled in as constants.

    Returns
    -------
    dict of ca.Function
        ``model`` (x, u) → f; ``predict`` (x, P, u) → (f, A P Aᵀ + Q) (both with the trig
        input as ``fwd``'s); ``update``
        (x, P, y, m) → (x, P measured, K, e, (S₀₀, det S)); ``gate`` (y, x, P) → (d²,
        P measured); ``fwd`` (x_i|i, P_i|i, X_lin,i, u_i, y_{i+1}, m_{i+1}, and with
        ``exact`` the cos, sin of θ and ωT_s at X_lin,i) → (the non-constant entries of A_i,
        e_{i+1}, K_{i+1}, P_{i+1|i+1}, (S₀₀, det S), x_{i+1|i+1});
        ``bwd`` (λ_{i+1}, A_i's entries, P_i|i, x_i|i, K_i, e_i) → (x̂_i, λ_i).
    """
    nx = model.nx
    Q, r, prm = _weights(model, runtime)
    x, xl = ca.SX.sym("x", nx), ca.SX.sym("x_lin", nx)
    u, y, m = ca.SX.sym("u", 2), ca.SX.sym("y", 2), ca.SX.sym("m")
    Pp = ca.SX.sym("P", n_packed(nx))
    exact = model.discretisation == "exact"
    if exact:
        zs = ca.SX.sym("z", nx)
        fz, Az = _exact_step_and_jacobian(model, zs, u)
        _check_step(model, ca.Function("step", [zs, u], [fz, Az]))
    # with ``exact``, cos and sin of θ and ωT_s at x (X_lin,i in fwd) are an input
    trig = ca.SX.sym("trig", 4)
    s = _Symbols(
        nx, x, xl, u, y, m, Pp, _unpack(Pp, nx), Q, r,
        ([prm], [RUNTIME_INPUT]) if prm is not None else ([], []),
        ([trig], ["trig"]) if exact else ([], []),
    )  # fmt: skip

    def f_and_A(z: ca.SX) -> tuple[ca.SX, ca.SX]:
        if exact:
            return _exact_step_and_jacobian(model, z, u, trig)
        fz, Az = model.step_function(z, u)  # the model's own step and Jacobian, inlined
        return fz, Az

    out = _arrival_kernels(s, f_and_A(x), prefix, joseph)
    Al = f_and_A(xl)
    out.update(_forward_kernels(s, Al, prefix))
    out.update(_backward_kernels(s, Al[1], prefix))
    return out


class _Symbols(NamedTuple):
    """The kernels' symbolic inputs and weights (``p_in``, ``tr_in``: (symbols, names))."""

    nx: int
    x: ca.SX
    xl: ca.SX
    u: ca.SX
    y: ca.SX
    m: ca.SX
    Pp: ca.SX
    P: ca.SX
    Q: list
    r: ca.SX | float
    p_in: tuple[list, list]
    tr_in: tuple[list, list]


def _weights(model, runtime: bool) -> tuple[list, ca.SX | float, ca.SX | None]:
    """(Q's diagonal, r, the run-time input ``prm`` or None): constants, or entries of ``prm``."""
    nx = model.nx
    prm = ca.SX.sym(RUNTIME_INPUT, nx + 1) if runtime else None
    if prm is None:
        Q: list = [float(q) for q in model.q_diag]
        r = float(model.r_var)
    else:
        Q, r = [prm[j] for j in range(nx)], prm[nx]
    return Q, r, prm


def _propagate(A: ca.SX, Pm: ca.SX, Q: list, nx: int) -> ca.SX:
    """A Pm Aᵀ + Q: the upper triangle formed once, mirrored (a symmetric expression)."""
    G = ca.mtimes(Pm, A.T)
    Pn = ca.SX(nx, nx)
    for a in range(nx):
        for b in range(a, nx):
            Pn[a, b] = ca.mtimes(A[a, :], G[:, b]) + (Q[a] if a == b else 0.0)
            Pn[b, a] = Pn[a, b]
    return Pn


def _arrival_kernels(s: _Symbols, fA: tuple, prefix: str, joseph: bool) -> dict[str, ca.Function]:
    """The arrival EKF's and the gate's kernels: ``model``, ``predict``, ``update``, ``gate``.

    ``fA``: the step f and its Jacobian A at ``s.x``.
    """
    nx, x, Pp, P, u, y, m, r = s.nx, s.x, s.Pp, s.P, s.u, s.y, s.m, s.r
    (tr_in, tr_name), (p_in, p_name) = s.tr_in, s.p_in
    fx, Ax = fA
    out = {}
    out["model"] = ca.Function(
        f"{prefix}_kmodel", [x, u, *tr_in], ca.cse([fx]), ["x", "u", *tr_name], ["f"]
    )
    Pn = _propagate(Ax, P, s.Q, nx)
    out["predict"] = ca.Function(
        f"{prefix}_kpredict",
        [x, Pp, u, *tr_in, *p_in],
        ca.cse([fx, _pack(Pn, nx)]),
        ["x", "P", "u", *tr_name, *p_name],
        ["f", "P_next"],
    )
    xu, Pu, Ku, eu, pu = _measurement_update(x, P, y, m, r, nx, joseph=joseph)
    out["update"] = ca.Function(
        f"{prefix}_kupdate",
        [x, Pp, y, m, *p_in],
        ca.cse([xu, _pack(Pu, nx), ca.vec(Ku), eu, pu]),
        ["x", "P", "y", "m", *p_name],
        ["x_upd", "P_upd", "K", "e", "s_piv"],
    )
    # gate: Mahalanobis d² of y − C x against S = C P Cᵀ + r I₂, and P measured
    s00, s01, s11 = P[0, 0] + r, P[0, 1], P[1, 1] + r
    nu0, nu1 = y[0] - x[0], y[1] - x[1]
    det = s00 * s11 - s01 * s01
    d2 = (s11 * nu0 * nu0 - 2 * s01 * nu0 * nu1 + s00 * nu1 * nu1) / det
    _, Pg, _, _, _ = _measurement_update(x, P, y, ca.SX(1), r, nx, joseph=joseph)
    out["gate"] = ca.Function(
        f"{prefix}_kgate",
        [y, x, Pp, *p_in],
        [d2, _pack(Pg, nx)],
        ["y", "x", "P", *p_name],
        ["d2", "P_upd"],
    )
    return out


def _varying(Al: ca.SX, nx: int) -> list[tuple[int, int]]:
    """The (row, column) of the entries of A_i that are not constants, column by column."""
    return [(a, b) for b in range(nx) for a in range(nx) if not Al[a, b].is_constant()]


def _forward_kernels(s: _Symbols, fA: tuple, prefix: str) -> dict[str, ca.Function]:
    """One forward stage of the window: ``fwd`` and ``fwd_c`` (``fA``: f, A at ``s.xl``).

    The entries of A_i that are not constants go out for the backward pass. With ``exact``,
    cos and sin of θ and ωT_s at X_lin,i are an input.
    """
    nx, x, xl, P = s.nx, s.x, s.xl, s.P
    (tr_in, tr_name), (p_in, p_name) = s.tr_in, s.p_in
    fl, Al = fA
    fwd_in = [x, s.Pp, xl, s.u, s.y, s.m, *tr_in, *p_in]
    fwd_names = ["x", "P", "x_lin", "u", "y", "m", *tr_name, *p_name]
    Pm = _propagate(Al, P, s.Q, nx)
    xm = fl + ca.mtimes(Al, x - xl)
    xn, Pn2, Kn, en, pn = _measurement_update(xm, Pm, s.y, s.m, s.r, nx)
    a_nz = ca.vertcat(*[Al[a, b] for a, b in _varying(Al, nx)])
    out = {}
    # the outputs in this order (CasADi computes them in it): gcc -O3 then spills less in
    # this, the largest kernel (-10 % of its instructions on x86-64 against x_next first).
    # live_variables stays on: off, it schedules a little better but declares a work array of
    # one entry per operation (583 reals in every state for no use)
    out["fwd"] = ca.Function(
        f"{prefix}_kfwd",
        fwd_in,
        ca.cse([a_nz, en, ca.vec(Kn), _pack(Pn2, nx), pn, xn]),
        fwd_names,
        ["A", "e_next", "K_next", "P_next", "s_piv", "x_next"],
    )
    # the same stage as the template's C writes it (kernel_c): the outputs in the order that
    # schedules best (e and x first: the model, A, S and K in their wake), x⁻ and P⁻ stored in
    # the work array w as they are formed and read back from it (x86-64 -O3: 892 instructions
    # against 992 for CasADi's C of "fwd"; gcc spills less with them in memory)
    out["fwd_c"] = ca.Function(
        f"{prefix}_kfwd",
        fwd_in,
        ca.cse([en, xn, a_nz, ca.vec(Kn), _pack(Pn2, nx), pn, _pack(Pm, nx), xm]),
        fwd_names,
        ["e_next", "x_next", "A", "K_next", "P_next", "s_piv", "w_P_pred", "w_x_pred"],
    )
    return out


def _backward_kernels(s: _Symbols, Al: ca.SX, prefix: str) -> dict[str, ca.Function]:
    """One backward stage (modified Bryson–Frazier): ``bwd`` and ``bwd_c``.

    μ = A_iᵀ λ_{i+1}, x̂_i = x_i|i + P_i|i μ, λ_i = μ − Cᵀ(K_iᵀ μ − e_i); ``Al``: A_i with
    the structure (and constants) of the window's stages, its other entries an input.
    """
    nx, x, P = s.nx, s.x, s.P
    varying = _varying(Al, nx)
    lam = ca.SX.sym("lam_next", nx)
    a_s = ca.SX.sym("A", len(varying))
    Ab = ca.SX(nx, nx)
    for a in range(nx):
        for b in range(nx):
            Ab[a, b] = Al[a, b]  # the constants (0 where structurally zero)
    for k, (a, b) in enumerate(varying):
        Ab[a, b] = a_s[k]
    Ks, es = ca.SX.sym("K", nx * 2), ca.SX.sym("e", 2)
    mu = ca.mtimes(Ab.T, lam)
    xb = x + ca.mtimes(P, mu)
    Km = ca.reshape(Ks, nx, 2)
    c = ca.mtimes(Km.T, mu) - es
    lam_i = ca.vertcat(mu[0] - c[0], mu[1] - c[1], mu[2:])
    bwd_in = ([lam, a_s, s.Pp, x, Ks, es], ["lam_next", "A", "P", "x", "K", "e"])
    out = {}
    out["bwd"] = ca.Function(
        f"{prefix}_kbwd", bwd_in[0], ca.cse([xb, lam_i]), bwd_in[1], ["xs", "lam"]
    )
    # as kernel_c writes it: λ_i first (x86-64 -O3: 175 instructions against 182 x̂ first)
    out["bwd_c"] = ca.Function(
        f"{prefix}_kbwd", bwd_in[0], ca.cse([lam_i, xb]), bwd_in[1], ["lam", "xs"]
    )
    return out
