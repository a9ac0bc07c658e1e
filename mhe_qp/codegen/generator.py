"""Generate the streaming MHE as dependency-free C99 (issue 3).

What is generated for a built formulation (``CasadiQpFormulation``):

``<prefix>_casadi.c/.h``
    One CasADi Function, generated with ``CodeGenerator(with_header=True)``, that maps the
    window (y_{k−N..k}, u_{k−N−1..k−1}), the speed ω̂, the previous first state and the
    reset prior to everything the step needs: the prior x̃_{k−N} = A_d(ω̂) x̂_{k−N−1} +
    B_d u_{k−N−1} (paper eq. 6), the QP data (P, q, A, l) of ``form.qp_function`` and the
    affine maps z ↦ x_{k−N}, z ↦ x_k of ``form.state_function``. A_d(ω̂) — for ``exact`` its
    cos/sin of ω̂·T_s — is computed once per step inside it (common subexpressions merged).
    A second Function propagates x ↦ A_d x + B_d u for the solver-failure path.
``<prefix>.h/.c``
    The estimator of :class:`mhe_qp.estimator.MheEstimator`, written out: window buffering,
    the QP solve, the branch choice and the type-2 PLL, the status codes. The solve is a
    Cholesky of the dense P (unconstrained formulations, ``condensed``: the same loops as
    :func:`mhe_qp.solvers.condensed_chol.chol_solve`) or a banded LDLᵀ of the KKT matrix
    ordered x₀, λ₀, x₁, λ₁, …, x_N (equality formulations, ``fullspace`` and ``paper``:
    half-bandwidth 7 whatever N is, sized at generation time, no pivoting needed because
    every leading block is definite on an observable window).

The C is malloc-free (the caller allocates the fully defined state struct), uses libm only
and builds clean with ``gcc -std=c99 -O2 -Wall -Wextra -Werror -pedantic``. Everything is
written into a temporary directory next to the destination and renamed at the end, so an
error never leaves a half-written directory.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import math
import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field, fields
from pathlib import Path

import casadi as ca
import numpy as np

from mhe_qp import __version__
from mhe_qp.errors import InvalidParameterError, MheQpError
from mhe_qp.estimator import ANGLE_OUTPUTS, MheEstimator
from mhe_qp.formulation import QpFormulation
from mhe_qp.model import discretise_sx
from mhe_qp.motor import rpm_to_omega_e

__all__ = [
    "CodegenError",
    "GeneratedCode",
    "OutputExistsError",
    "UnsupportedFormulationError",
    "estimator_defaults",
    "generate_c",
]

_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,30}$")
_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while main".split()
)


class CodegenError(MheQpError):
    """C code generation failed for a reason the user can act on."""


class UnsupportedFormulationError(CodegenError, ValueError):
    """The formulation has a structure the C generator does not handle (e.g. inequalities)."""


class OutputExistsError(CodegenError, FileExistsError):
    """The output directory exists and is not empty (pass ``overwrite=True`` / ``--force``)."""


def estimator_defaults() -> dict[str, object]:
    """Keyword defaults of :class:`~mhe_qp.estimator.MheEstimator` (read, not duplicated).

    Returns
    -------
    dict
        Parameter name → default, e.g. ``horizon``, ``ts``, ``discretisation``,
        ``speed_bandwidth_hz`` (Hz) and, when the estimator has it, ``sign_band`` (rad/s).
    """
    sig = inspect.signature(MheEstimator.__init__)
    return {
        name: p.default
        for name, p in sig.parameters.items()
        if p.default is not inspect.Parameter.empty
    }


@dataclass(frozen=True)
class GeneratedCode:
    """What :func:`generate_c` wrote.

    Attributes
    ----------
    out_dir : Path
        The directory.
    prefix : str
        C symbol prefix.
    files : tuple of str
        File names inside ``out_dir``.
    sources : tuple of str
        The C files to compile into the estimator library.
    solver : str
        ``"cholesky"`` or ``"kkt-band-ldl"``.
    meta : dict
        Options and sizes (also written to ``<prefix>_meta.json``).
    """

    out_dir: Path
    prefix: str
    files: tuple[str, ...]
    sources: tuple[str, ...]
    solver: str
    meta: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- helpers
def _lit(x: float) -> str:
    """A C double literal that round-trips ``x`` exactly."""
    x = float(x)
    if not math.isfinite(x):
        raise CodegenError(f"cannot write the non-finite constant {x!r} into C")
    s = repr(x)
    if "e" not in s and "." not in s and "inf" not in s:
        s += ".0"
    return s


def check_prefix(prefix: str) -> str:
    """Return ``prefix`` if it is a usable C identifier prefix, else raise.

    Raises
    ------
    InvalidParameterError
        If it is not a C identifier of at most 31 characters, or a keyword.
    """
    if not isinstance(prefix, str) or not _IDENT.match(prefix) or prefix in _C_KEYWORDS:
        raise InvalidParameterError(
            f"prefix must be a C identifier (letters, digits, '_', at most 31 characters, "
            f"not a keyword), got {prefix!r}"
        )
    return prefix


def _silence_unused(source: str) -> str:
    """Mark every parameter of CasADi's multi-line function definitions as used.

    CasADi's generated functions take ``iw``, ``w``, ``mem`` whether they use them or not,
    which ``-Wextra -Werror`` rejects; a ``(void)name;`` per parameter is the portable fix.
    """
    out = []
    head = re.compile(r"^(?:static |CASADI_SYMBOL_EXPORT )[^;{}()]*\(([^()]*)\) \{$")
    for line in source.splitlines():
        out.append(line)
        m = head.match(line)
        if not m or m.group(1).strip() in ("", "void"):
            continue
        names = [re.findall(r"[A-Za-z_]\w*", p)[-1] for p in m.group(1).split(",")]
        out.append("  " + " ".join(f"(void){n};" for n in names))
    return "\n".join(out) + "\n"


@dataclass
class _Affine:
    """x = M z + v for one 4-vector, with M and v either constant or outputs of the window."""

    rows: list[list[tuple[str, int]]]  # per row: (coefficient C expression, z index)
    offset: list[str | None]  # per row: C expression of v_r, or None when v_r = 0


def _affine(
    name: str, x: ca.SX, z: ca.SX, outs: list, out_names: list, n_z: int, state: str
) -> _Affine:
    M = ca.jacobian(x, z)
    v = ca.substitute(x, z, ca.DM.zeros(n_z))
    sp = M.sparsity()
    rows: list[list[tuple[str, int]]] = [[] for _ in range(x.numel())]
    cols = np.repeat(np.arange(sp.size2()), np.diff(np.asarray(sp.colind())))
    if M.is_constant():
        vals = np.asarray(ca.evalf(M).nonzeros(), dtype=float)
        for r, c, val in zip(sp.row(), cols, vals, strict=True):
            if val != 0.0:
                rows[r].append(("" if val == 1.0 else _lit(val), int(c)))
    else:
        outs.append(ca.vertcat(*M.nonzeros()))
        out_names.append(f"M_{name}")
        for k, (r, c) in enumerate(zip(sp.row(), cols, strict=True)):
            rows[r].append((f"{state}->M_{name}[{k}]", int(c)))
    v = ca.densify(v)
    if v.is_zero():
        offset: list[str | None] = [None] * x.numel()
    elif v.is_constant():
        offset = [_lit(float(t)) for t in np.asarray(ca.evalf(v)).ravel()]
    else:
        outs.append(v)
        out_names.append(f"v_{name}")
        offset = [f"{state}->v_{name}[{r}]" for r in range(x.numel())]
    return _Affine(rows, offset)


def _affine_code(target: str, a: _Affine, z: str = "z") -> str:
    lines = []
    for r, terms in enumerate(a.rows):
        parts = [f"{c} * {z}[{j}]" if c else f"{z}[{j}]" for c, j in terms]
        if a.offset[r] is not None:
            parts.insert(0, a.offset[r])
        lines.append(f"    {target}[{r}] = {' + '.join(parts) if parts else '0'};")
    return "\n".join(lines)


def _ccs(M: ca.SX) -> tuple[list[int], list[int]]:
    sp = M.sparsity()
    cols = np.repeat(np.arange(sp.size2()), np.diff(np.asarray(sp.colind())))
    return [int(r) for r in sp.row()], [int(c) for c in cols]


# --------------------------------------------------------------------------- model
@dataclass
class _Model:
    """The CasADi Functions and the C fragments of one formulation."""

    window: ca.Function
    propagate: ca.Function
    solver: str
    out_names: list[str]
    out_nnz: list[int]
    solve_code: str
    states_code: str
    defines: dict[str, int]


def _build_model(form: QpFormulation, prefix: str) -> _Model:
    N, n_z = form.horizon, form.n_z
    Y = ca.SX.sym("y", 2, N + 1)
    U = ca.SX.sym("u", 2, N + 1)  # column 0 is u_{k−N−1}, then the window's N voltages
    omega = ca.SX.sym("omega")
    xf = ca.SX.sym("x_first_prev", 4)
    pe = ca.SX.sym("prior_reset", 4)
    A_d, B_d = discretise_sx(form.motor, form.ts, omega, form.discretisation)
    # eq. 6; on the first full window x_first_prev = 0, u_old = 0 and prior_reset is the reset
    # prior (adding exact zeros keeps the value bit-identical to the Python estimator's)
    prior = A_d @ xf + B_d @ U[:, 0] + pe
    w = ca.DM(np.asarray(form.weights.to_vector(), dtype=float))
    P, q, A, lba, uba = form.qp_function(Y, U[:, 1:], omega, prior, w)
    z = ca.SX.sym("z", n_z)
    x_first, x_last = form.state_function(z, Y, U[:, 1:], omega, prior, w)

    outs: list = [prior]
    names = ["prior"]
    st = "s"
    if A.size1() == 0:
        solver = "cholesky"
        Pl = ca.tril(P)
        outs += [ca.vertcat(*Pl.nonzeros()), ca.densify(q)]
        names += ["P", "q"]
        rows, cols = _ccs(Pl)
        fill = [f"    real_t Pd[{n_z}][{n_z}];", "    int i, j, k;"]
        fill.append(f"    for (i = 0; i < {n_z}; ++i) for (j = 0; j < {n_z}; ++j) Pd[i][j] = 0;")
        pairs = enumerate(zip(rows, cols, strict=True))
        fill += [f"    Pd[{r}][{c}] = s->P[{k}];" for k, (r, c) in pairs]
        solve_code = "\n".join(fill) + "\n" + _CHOL.replace("NZ", str(n_z))
        defines: dict[str, int] = {}
    else:
        _check_equality(form, lba, uba, [Y, U, omega, xf, pe])
        if n_z != 4 * (N + 1) or A.size1() != 4 * N:
            raise UnsupportedFormulationError(
                f"formulation {form.name!r}: the banded KKT solver needs the decision "
                f"X = [x_(k-N); ...; x_k] (4(N+1) = {4 * (N + 1)} variables) and 4N = {4 * N} "
                f"dynamics rows, got {n_z} variables and {A.size1()} rows"
            )
        solver = "kkt-band-ldl"
        outs += [ca.vertcat(*P.nonzeros()), ca.densify(q), ca.vertcat(*A.nonzeros()), lba]
        names += ["P", "q", "A", "l"]
        solve_code, defines = _kkt_code(P, A, N)
    a_first = _affine("first", x_first, z, outs, names, n_z, st)
    a_last = _affine("last", x_last, z, outs, names, n_z, st)
    states_code = _affine_code("s->x_first", a_first) + "\n" + _affine_code("x_new", a_last)
    outs = [ca.densify(o) for o in outs]
    window = ca.Function(
        f"{prefix}_window",
        [Y, U, omega, xf, pe],
        ca.cse(outs),
        ["y", "u", "omega", "x_first_prev", "prior_reset"],
        names,
    )
    xs, us = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    propagate = ca.Function(
        f"{prefix}_propagate",
        [omega, xs, us],
        [A_d @ xs + B_d @ us],
        ["omega", "x", "u"],
        ["x_next"],
    )
    return _Model(
        window,
        propagate,
        solver,
        names,
        [int(o.numel()) for o in outs],
        solve_code,
        states_code,
        defines,
    )


def _check_equality(form: QpFormulation, lba: ca.SX, uba: ca.SX, params: list) -> None:
    f = ca.Function("chk", params, [lba, uba])
    rng = np.random.default_rng(0)
    for _ in range(2):
        args = [rng.normal(size=p.shape) for p in params]
        lo, up = (np.asarray(v, dtype=float).ravel() for v in f(*args))
        if not (np.all(np.isfinite(lo)) and np.array_equal(lo, up)):
            raise UnsupportedFormulationError(
                f"formulation {form.name!r} has inequality constraints; the generated C solves "
                "unconstrained (Cholesky) and equality-constrained (KKT LDL) windows only"
            )


def _kkt_code(P: ca.SX, A: ca.SX, N: int) -> tuple[str, dict[str, int]]:
    """Assembly, banded LDLᵀ and solve of the KKT matrix in the order x₀, λ₀, x₁, …, x_N."""
    n_z, m = P.size1(), A.size1()
    nk = n_z + m
    pv = [8 * (j // 4) + j % 4 for j in range(n_z)]
    pc = [8 * (r // 4) + 4 + r % 4 for r in range(m)]
    entries: list[tuple[int, int, str]] = []
    pr, pcol = _ccs(P)
    for k, (r, c) in enumerate(zip(pr, pcol, strict=True)):
        i, j = pv[r], pv[c]
        if i >= j:
            entries.append((i, j, f"s->P[{k}]"))
    ar, acol = _ccs(A)
    for k, (r, c) in enumerate(zip(ar, acol, strict=True)):
        i, j = pc[r], pv[c]
        entries.append((max(i, j), min(i, j), f"s->A[{k}]"))
    bw = max(i - j for i, j, _ in entries)
    lines = [
        "    int i, j, k;",
        "    for (i = 0; i < NK * (BW + 1); ++i) s->K[i] = 0;",
    ]
    lines += [f"    s->K[{i * (bw + 1) + bw - (i - j)}] = {e};" for i, j, e in entries]
    lines += [f"    s->r[{pv[j]}] = -s->q[{j}];" for j in range(n_z)]
    lines += [f"    s->r[{pc[r]}] = s->l[{r}];" for r in range(m)]
    lines.append(_LDL)
    lines += [f"    z[{j}] = s->r[{pv[j]}];" for j in range(n_z)]
    code = "\n".join(lines).replace("NK", "CG_KKT_N").replace("BW", "CG_KKT_BW")
    return code, {"KKT_N": nk, "KKT_BW": bw}


_CHOL = r"""    /* z = -P^-1 q by Cholesky P = L L^T, the loops of condensed_chol.chol_solve */
    {
        real_t Lm[NZ][NZ], b[NZ], wv[NZ], acc, sd, d;
        for (j = 0; j < NZ; ++j) {
            acc = 0;
            for (k = 0; k < j; ++k) acc += Lm[j][k] * Lm[j][k];
            sd = Pd[j][j] - acc;
            if (!(sd > 0)) return 1;
            d = sqrt(sd);
            Lm[j][j] = d;
            for (i = j + 1; i < NZ; ++i) {
                acc = 0;
                for (k = 0; k < j; ++k) acc += Lm[i][k] * Lm[j][k];
                Lm[i][j] = (Pd[i][j] - acc) / d;
            }
        }
        for (i = 0; i < NZ; ++i) b[i] = -s->q[i];
        for (i = 0; i < NZ; ++i) {
            acc = 0;
            for (k = 0; k < i; ++k) acc += Lm[i][k] * wv[k];
            wv[i] = (b[i] - acc) / Lm[i][i];
        }
        for (i = NZ - 1; i >= 0; --i) {
            acc = 0;
            for (k = i + 1; k < NZ; ++k) acc += Lm[k][i] * z[k];
            z[i] = (wv[i] - acc) / Lm[i][i];
        }
    }"""

_LDL = r"""    /* banded LDL^T, no pivoting: row i of L holds columns i-BW .. i (diagonal = D) */
    for (i = 0; i < NK; ++i) {
        real_t *Li = s->K + i * (BW + 1), d;
        int j0 = i > BW ? i - BW : 0;
        d = Li[BW];
        for (j = j0; j < i; ++j) {
            const real_t *Lj = s->K + j * (BW + 1);
            real_t acc = Li[BW - (i - j)];
            for (k = j0; k < j; ++k) acc -= Li[BW - (i - k)] * Lj[BW - (j - k)];
            /* acc = L(i,j) D(j); Li[BW-(i-k)] for k < j already holds L(i,k) D(k) */
            Li[BW - (i - j)] = acc;
        }
        for (j = j0; j < i; ++j) {
            real_t t = Li[BW - (i - j)], lij = t / s->K[j * (BW + 1) + BW];
            d -= t * lij;
            Li[BW - (i - j)] = lij;
        }
        if (!(fabs(d) > 0) || !isfinite(d)) return 1;
        Li[BW] = d;
    }
    for (i = 0; i < NK; ++i) { /* L y = r */
        const real_t *Li = s->K + i * (BW + 1);
        int j0 = i > BW ? i - BW : 0;
        real_t acc = s->r[i];
        for (k = j0; k < i; ++k) acc -= Li[BW - (i - k)] * s->r[k];
        s->r[i] = acc;
    }
    for (i = 0; i < NK; ++i) s->r[i] /= s->K[i * (BW + 1) + BW];
    for (i = NK - 1; i >= 0; --i) { /* L^T x = y */
        int k1 = i + BW < NK - 1 ? i + BW : NK - 1;
        real_t acc = s->r[i];
        for (k = i + 1; k <= k1; ++k) acc -= s->K[k * (BW + 1) + BW - (k - i)] * s->r[k];
        s->r[i] = acc;
    }"""


# --------------------------------------------------------------------------- C text
_HEADER = r"""/* ${prefix}.h -- moving-horizon estimator of PMSM rotor position and speed.
 *
 * Generated by mhe-qp ${version} (CasADi ${casadi_version}); options hash ${key}.
 * Do not edit: regenerate with
 *   ${command}
 *
 * Formulation   ${formulation}, horizon N = ${N}, discretisation ${discretisation}
 * Weights       ${weights}
 * Motor         R = ${R} ohm, L = ${L} H, psi_f = ${psi_f} Wb, ${pole_pairs} pole pairs
 *               (estimator model; infinite inertia)
 * Sample time   T_s = ${ts} s
 * Speed PLL     type 2, natural frequency ${bw_hz} Hz, damping 1 (kp = ${kp} 1/s,
 *               ki = ${ki} 1/s^2); angle branch by continuity, corrected by the sign
 *               of omega after ${sign_hold} samples when |phi|, |omega| > ${sign_band} rad/s;
 *               theta_e from the ${angle_output}
 * Solver        ${solver}; arithmetic ${real}
 *
 * Call ${prefix}_step once per control period at t_k with i_k = (i_alpha, i_beta) sampled at
 * t_k (A) and the average voltage (u_alpha, u_beta) applied over [t_(k-1), t_k) (V).
 * Angles are electrical (rad, wrapped to (-pi, pi]); speeds are electrical (rad/s);
 * rpm = omega * 60 / (2 pi ${pole_pairs}).
 * Return value: 0 valid estimate; > 0 window still filling (samples missing);
 * ${PREFIX}_STATUS_INVALID_INPUT (-1) non-finite input: the state is untouched and *theta_e,
 * *omega_e receive the last valid estimate; ${PREFIX}_STATUS_SOLVER_FAILED (-2) the window
 * could not be solved: the estimate is propagated by the model and the PLL.
 * No malloc, no globals (one state per motor), C99 + libm, reentrant.
 */
#ifndef ${PREFIX}_H
#define ${PREFIX}_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef ${real} ${prefix}_real;

#define ${PREFIX}_HORIZON ${N}
#define ${PREFIX}_TS ${ts_lit}
#define ${PREFIX}_STATUS_OK 0
#define ${PREFIX}_STATUS_INVALID_INPUT (-1)
#define ${PREFIX}_STATUS_SOLVER_FAILED (-2)
${defines}
/* Internal sizes (CasADi work arrays of the window function). */
#define ${PREFIX}_SZ_ARG ${sz_arg}
#define ${PREFIX}_SZ_RES ${sz_res}
#define ${PREFIX}_SZ_IW ${sz_iw}
#define ${PREFIX}_SZ_W ${sz_w}

/* Estimator state: allocate it (static, stack or struct member), then ${prefix}_init. */
typedef struct {
    ${prefix}_real y[2 * (${N} + 1)][2]; /* currents, ring stored twice: window contiguous */
    ${prefix}_real u[2 * (${N} + 1)][2]; /* voltages u_(k-N-1) .. u_(k-1), likewise */
    int iy, iu;                          /* ring positions */
    int count;                           /* samples seen, saturated at N + 1 */
    int have_first;                      /* x_first holds a window estimate */
    ${prefix}_real theta0, omega0;       /* reset values (rad, rad/s) */
    ${prefix}_real y0[2];                /* first current after reset (A) */
    ${prefix}_real x_first[4];           /* x_(k-N) of the last window */
    ${prefix}_real x_k[4];               /* newest state [i_a, i_b, phi1, phi2] */
    ${prefix}_real omega;                /* PLL speed (rad/s), inside A_d(omega) */
    ${prefix}_real theta_pll;            /* PLL angle (rad) */
    int disagree;                        /* samples the branch has disagreed with sign(omega) */
    ${prefix}_real theta_e, omega_e;     /* last valid estimate */
    /* window function outputs and work */
${outputs}
    ${prefix}_real w[${PREFIX}_SZ_W > 0 ? ${PREFIX}_SZ_W : 1];
    int iw[${PREFIX}_SZ_IW > 0 ? ${PREFIX}_SZ_IW : 1];
} ${prefix}_state;

/* Forget the past; theta0 (rad) and omega0 (rad/s) are the electrical angle and speed at
 * the next sample. */
void ${prefix}_init(${prefix}_state *s, ${prefix}_real theta0, ${prefix}_real omega0);

/* One period: see the top of this file. */
int ${prefix}_step(${prefix}_state *s, const ${prefix}_real i_ab[2],
                   const ${prefix}_real u_ab_prev[2], ${prefix}_real *theta_e,
                   ${prefix}_real *omega_e);

/* Offline use: n steps over row-major arrays i_ab[n][2], u_ab_prev[n][2]; writes
 * theta_out[n], omega_out[n], status_out[n] (any may be NULL). Returns n. */
long ${prefix}_run(${prefix}_state *s, long n, const ${prefix}_real *i_ab,
                   const ${prefix}_real *u_ab_prev, ${prefix}_real *theta_out,
                   ${prefix}_real *omega_out, int *status_out);

/* sizeof(${prefix}_state), for bindings that allocate it opaquely. */
size_t ${prefix}_state_size(void);

#ifdef __cplusplus
}
#endif

#endif /* ${PREFIX}_H */
"""

_SOURCE = r"""/* ${prefix}.c -- generated by mhe-qp ${version}; see ${prefix}.h. */
#include "${prefix}.h"
#include "${prefix}_casadi.h"

#include <math.h>
#include <tgmath.h> /* sqrt, atan2, fmod, fabs for ${real} */

typedef ${prefix}_real real_t;

#define CG_PI ((real_t)3.141592653589793)
#define CG_TWO_PI ((real_t)6.283185307179586)
#define CG_HALF_PI ((real_t)1.5707963267948966)
#define CG_TS ((real_t)${ts_lit})
#define CG_TS_KP ((real_t)(${ts_lit} * ${kp_lit}))
#define CG_TS_KI ((real_t)(${ts_lit} * ${ki_lit}))
#define CG_SIGN_BAND ((real_t)${sign_band_lit})
#define CG_SIGN_HOLD ${sign_hold}
#define CG_ANGLE_MHE ${angle_mhe}
#define CG_N ${N}
#define CG_M (${N} + 1)
${local_defines}
/* (-pi, pi], as mhe_qp.estimator.wrap_angle */
static real_t mhe_wrap(real_t a)
{
    real_t w = fmod(a + CG_PI, CG_TWO_PI);
    if (w <= 0) w += CG_TWO_PI;
    return w - CG_PI;
}

/* Branch choice and type-2 PLL, as MheEstimator._advance_pll; have_psi = 0 coasts.
 * psi = atan2(phi2, phi1) of the newest state, mag = |phi|. */
static void mhe_pll(${prefix}_state *s, int have_psi, real_t psi, real_t mag)
{
    real_t w = s->omega, pred = s->theta_pll + CG_TS * w, e, theta_m = psi;
    int backwards;
    if (!have_psi) {
        s->theta_pll = mhe_wrap(pred);
        s->theta_e = s->theta_pll;
        s->omega_e = w;
        return;
    }
    e = mhe_wrap(theta_m - pred);
    backwards = fabs(e) > CG_HALF_PI; /* the branch closest to the prediction is psi + pi */
    if (backwards) {
        theta_m = psi + CG_PI;
        e = mhe_wrap(theta_m - pred);
    }
    if (mag > CG_SIGN_BAND && fabs(w) > CG_SIGN_BAND && backwards != (w < 0)) {
        if (++s->disagree >= CG_SIGN_HOLD) { /* wrong branch: flip it, PLL angle too */
            theta_m += CG_PI;
            pred += CG_PI;
            e = mhe_wrap(theta_m - pred);
            s->disagree = 0;
        }
    } else {
        s->disagree = 0;
    }
    s->omega = w + CG_TS_KI * e;
    s->theta_pll = mhe_wrap(pred + CG_TS_KP * e);
    s->theta_e = (CG_ANGLE_MHE && mag > CG_SIGN_BAND) ? mhe_wrap(theta_m) : s->theta_pll;
    s->omega_e = s->omega;
}

/* The window's QP: z from the window function's outputs; 0 on success. */
static int mhe_solve(${prefix}_state *s, real_t z[${n_z}])
{
${solve_code}
    for (i = 0; i < ${n_z}; ++i)
        if (!isfinite(z[i])) return 1;
    return 0;
}

void ${prefix}_init(${prefix}_state *s, real_t theta0, real_t omega0)
{
    int i;
    for (i = 0; i < 2 * CG_M; ++i) s->y[i][0] = s->y[i][1] = s->u[i][0] = s->u[i][1] = 0;
    for (i = 0; i < 4; ++i) s->x_first[i] = 0;
    s->iy = s->iu = 0;
    s->count = 0;
    s->have_first = 0;
    s->theta0 = theta0;
    s->omega0 = omega0;
    s->y0[0] = s->y0[1] = 0;
    s->theta_pll = mhe_wrap(theta0);
    s->disagree = 0;
    s->omega = omega0;
    s->theta_e = mhe_wrap(theta0);
    s->omega_e = omega0;
    s->x_k[0] = s->x_k[1] = 0;
    s->x_k[2] = omega0 * cos(theta0);
    s->x_k[3] = omega0 * sin(theta0);
}

int ${prefix}_step(${prefix}_state *s, const real_t i_ab[2], const real_t u_ab_prev[2],
                   real_t *theta_e, real_t *omega_e)
{
    const real_t ia = i_ab[0], ib = i_ab[1], ua = u_ab_prev[0], ub = u_ab_prev[1];
    const casadi_real *arg[${PREFIX}_SZ_ARG];
    casadi_real *res[${PREFIX}_SZ_RES];
    real_t zero4[4] = {0, 0, 0, 0}, reset4[4] = {0, 0, 0, 0}, z[${n_z}], x_new[4];
    int i;
    if (!(isfinite(ia) && isfinite(ib) && isfinite(ua) && isfinite(ub))) {
        *theta_e = s->theta_e;
        *omega_e = s->omega_e;
        return ${PREFIX}_STATUS_INVALID_INPUT;
    }
    if (s->count > 0) { /* the oldest voltage stays as u_(k-N-1) */
        s->u[s->iu][0] = s->u[s->iu + CG_M][0] = ua;
        s->u[s->iu][1] = s->u[s->iu + CG_M][1] = ub;
        s->iu = s->iu + 1 == CG_M ? 0 : s->iu + 1;
    } else {
        s->y0[0] = ia;
        s->y0[1] = ib;
    }
    s->y[s->iy][0] = s->y[s->iy + CG_M][0] = ia;
    s->y[s->iy][1] = s->y[s->iy + CG_M][1] = ib;
    s->iy = s->iy + 1 == CG_M ? 0 : s->iy + 1;
    if (s->count < CG_M) ++s->count;
    if (s->count <= CG_N) {
        if (s->count > 1) mhe_pll(s, 0, 0, 0); /* init's theta0 is the angle at sample 1 */
        *theta_e = s->theta_e;
        *omega_e = s->omega_e;
        return CG_M - s->count;
    }
    if (!s->have_first) { /* first full window: prior from init and y_(k-N) */
        reset4[0] = s->y0[0];
        reset4[1] = s->y0[1];
        reset4[2] = s->omega0 * cos(s->theta0);
        reset4[3] = s->omega0 * sin(s->theta0);
    }
    arg[0] = &s->y[s->iy][0];
    arg[1] = &s->u[s->iu][0];
    arg[2] = &s->omega;
    arg[3] = s->have_first ? s->x_first : zero4;
    arg[4] = reset4;
${res_code}
    ${prefix}_window(arg, res, s->iw, s->w, 0);
    if (mhe_solve(s, z) != 0) { /* propagate: prior becomes the first state */
        real_t uk[2];
        uk[0] = ua;
        uk[1] = ub;
        for (i = 0; i < 4; ++i) s->x_first[i] = s->prior[i];
        s->have_first = 1;
        arg[0] = &s->omega;
        arg[1] = s->x_k;
        arg[2] = uk;
        res[0] = x_new;
        ${prefix}_propagate(arg, res, s->iw, s->w, 0);
        for (i = 0; i < 4; ++i) s->x_k[i] = x_new[i];
        mhe_pll(s, 0, 0, 0);
        *theta_e = s->theta_e;
        *omega_e = s->omega_e;
        return ${PREFIX}_STATUS_SOLVER_FAILED;
    }
${states_code}
    s->have_first = 1;
    for (i = 0; i < 4; ++i) s->x_k[i] = x_new[i];
    mhe_pll(s, 1, atan2(x_new[3], x_new[2]), sqrt(x_new[2] * x_new[2] + x_new[3] * x_new[3]));
    *theta_e = s->theta_e;
    *omega_e = s->omega_e;
    return ${PREFIX}_STATUS_OK;
}

long ${prefix}_run(${prefix}_state *s, long n, const real_t *i_ab, const real_t *u_ab_prev,
                   real_t *theta_out, real_t *omega_out, int *status_out)
{
    long k;
    for (k = 0; k < n; ++k) {
        real_t th, om;
        int st = ${prefix}_step(s, i_ab + 2 * k, u_ab_prev + 2 * k, &th, &om);
        if (theta_out) theta_out[k] = th;
        if (omega_out) omega_out[k] = om;
        if (status_out) status_out[k] = st;
    }
    return n;
}

size_t ${prefix}_state_size(void) { return sizeof(${prefix}_state); }
"""

_MAKEFILE = """# Makefile -- generated by mhe-qp ${version}; builds lib${prefix}.a and the example.
CC ?= cc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -Werror -pedantic
LDLIBS = -lm
SRC = ${prefix}.c ${prefix}_casadi.c
OBJ = $$(SRC:.c=.o)

all: lib${prefix}.a example_main

lib${prefix}.a: $$(OBJ)
\t$$(AR) rcs $$@ $$(OBJ)

%.o: %.c ${prefix}.h ${prefix}_casadi.h
\t$$(CC) $$(CFLAGS) -c $$< -o $$@

example_main: example_main.c lib${prefix}.a
\t$$(CC) $$(CFLAGS) example_main.c lib${prefix}.a $$(LDLIBS) -o $$@

run: example_main
\t./example_main

clean:
\trm -f $$(OBJ) lib${prefix}.a example_main

.PHONY: all run clean
"""

_CMAKE = """# CMakeLists.txt -- generated by mhe-qp ${version}.
cmake_minimum_required(VERSION 3.10)
project(${prefix} C)
set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
add_library(${prefix} STATIC ${prefix}.c ${prefix}_casadi.c)
target_include_directories(${prefix} PUBLIC $${CMAKE_CURRENT_SOURCE_DIR})
find_library(M_LIB m)
if(M_LIB)
  target_link_libraries(${prefix} PUBLIC $${M_LIB})
endif()
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(${prefix} PRIVATE -Wall -Wextra -Werror -pedantic)
endif()
add_executable(${prefix}_example example_main.c)
target_link_libraries(${prefix}_example PRIVATE ${prefix})
"""

_EXAMPLE = r"""/* example_main.c -- generated by mhe-qp ${version}.
 * Simulates the estimator's own motor at a constant ${rpm} rpm under a random voltage (exact
 * ZOH model plus noise), runs ${prefix}_step every period and prints the angle error.
 * Exit code 0 when the final error is below 5 electrical degrees. */
#include <math.h>
#include <stdio.h>

#include "${prefix}.h"

#define PI 3.141592653589793

static double wrap(double a)
{
    double w = fmod(a + PI, 2.0 * PI);
    if (w <= 0) w += 2.0 * PI;
    return w - PI;
}

static unsigned long rng_state = 12345UL;
static double uniform(void) /* in [-1, 1) */
{
    rng_state = (rng_state * 1103515245UL + 12345UL) & 0x7fffffffUL;
    return (double)rng_state / 1073741824.0 - 1.0;
}

int main(void)
{
    const double R = ${R}, L = ${L}, psi_f = ${psi_f}, ts = ${ts};
    const double omega = ${omega_e}; /* electrical rad/s */
    const int n = 4000;
    const int sub = 20;
    double theta = 0.3, i_a = 0.0, i_b = 0.0, err = 0.0;
    ${prefix}_state est;
    ${prefix}_real i_ab[2], u_prev[2] = {0, 0}, th_hat = 0, om_hat = 0;
    int k, j, status = 0;
    ${prefix}_init(&est, 0, 0);
    for (k = 0; k < n; ++k) {
        /* steady-state voltage for i_q = 2 A plus a +-5 V excitation held over the period */
        double c = cos(theta), s = sin(theta), h = ts / sub;
        double u_a = -(R * 2.0 + omega * psi_f) * s + 5.0 * uniform();
        double u_b = (R * 2.0 + omega * psi_f) * c + 5.0 * uniform();
        i_ab[0] = (${prefix}_real)i_a;
        i_ab[1] = (${prefix}_real)i_b;
        status = ${prefix}_step(&est, i_ab, u_prev, &th_hat, &om_hat);
        if (status == 0) err = wrap((double)th_hat - theta);
        for (j = 0; j < sub; ++j) { /* forward Euler sub-steps of the continuous model */
            double di_a = (-R * i_a + psi_f * omega * sin(theta) + u_a) / L;
            double di_b = (-R * i_b - psi_f * omega * cos(theta) + u_b) / L;
            i_a += h * di_a;
            i_b += h * di_b;
            theta += h * omega;
        }
        u_prev[0] = (${prefix}_real)u_a;
        u_prev[1] = (${prefix}_real)u_b;
    }
    printf("${prefix}: N = %d, %d steps at %.0f rpm: status %d, speed %.2f rad/s "
           "(true %.2f), angle error %.3f electrical degrees\n",
           ${PREFIX}_HORIZON, n, ${rpm}, status, (double)om_hat, omega, err * 180.0 / PI);
    return (status == 0 && fabs(err) < 5.0 * PI / 180.0) ? 0 : 1;
}
"""

_README = """# ${prefix}: generated moving-horizon estimator (C99)

Generated by mhe-qp ${version} with

    ${command}

| setting | value |
|---|---|
| formulation | `${formulation}` (solver: ${solver}) |
| horizon N | ${N} |
| discretisation | ${discretisation} |
| weights | ${weights} |
| motor | R = ${R} ohm, L = ${L} H, psi_f = ${psi_f} Wb, ${pole_pairs} pole pairs |
| sample time | ${ts} s |
| speed PLL | ${bw_hz} Hz natural frequency, damping 1 |
| arithmetic | `${real}` |

## Use

```c
#include "${prefix}.h"

static ${prefix}_state est;              /* one per motor; no malloc */
${prefix}_init(&est, 0.0, 0.0);          /* electrical angle (rad), speed (rad/s) */

/* in the ${ts_us} us interrupt, after the ADC: */
${prefix}_real i_ab[2] = {i_alpha, i_beta};     /* A, sampled at t_k */
${prefix}_real u_prev[2] = {u_alpha, u_beta};   /* V, average over [t_(k-1), t_k) */
${prefix}_real theta_e, omega_e;
int status = ${prefix}_step(&est, i_ab, u_prev, &theta_e, &omega_e);
/* status 0: valid; > 0: window filling; -1: non-finite input (state untouched,
   last valid estimate returned); -2: window not solvable (model + PLL propagation) */
```

`${prefix}_run(&est, n, i_ab, u_prev, theta, omega, status)` runs n steps over arrays
(offline estimation). Everything the estimator needs is in `${prefix}_state`
(${state_note}); no globals, so several motors need several states.

## Build

    make            # lib${prefix}.a and example_main (-std=c99 -O2 -Wall -Wextra -Werror -pedantic)
    make run        # the example: ${rpm} rpm, prints the final angle error
    cmake -S . -B build && cmake --build build

Files: `${prefix}.h` (API, parameters), `${prefix}.c` (estimator, solver, PLL),
`${prefix}_casadi.c/.h` (CasADi-generated window data: prior, QP, state maps),
`example_main.c`, `${prefix}_meta.json` (options and sizes)${raw_note}.
Link with libm. Angles and speeds are electrical; rpm = omega * 60 / (2 pi p).
"""


def _options_command(meta: dict) -> str:
    parts = [
        "mhe-qp codegen",
        f"--formulation {meta['formulation']}",
        f"--horizon {meta['horizon']}",
        f"--prefix {meta['prefix']}",
        f"--discretisation {meta['discretisation']}",
        f"--ts {meta['ts']!r}",
    ]
    parts += [f"--{k.replace('_', '-')} {v!r}" for k, v in meta["weights"].items()]
    if meta["float32"]:
        parts.append("--float")
    return " ".join(parts)


def _weights_dict(form: QpFormulation) -> dict[str, float]:
    w = form.weights
    try:
        names = [f.name for f in fields(w)]
    except TypeError:  # not a dataclass: positional names
        names = [f"w{i}" for i in range(len(w.to_vector()))]
    return dict(zip(names, (float(v) for v in w.to_vector()), strict=True))


def options_key(meta: dict) -> str:
    """Short hash of generation options plus the generator's own source (cache key)."""
    h = hashlib.sha256(json.dumps(meta, sort_keys=True).encode())
    h.update(Path(__file__).read_bytes())
    h.update(ca.__version__.encode())
    return h.hexdigest()[:16]


def _check_angle_output(value: str) -> str:
    if value not in ANGLE_OUTPUTS:
        raise InvalidParameterError(
            f"angle_output must be one of {', '.join(ANGLE_OUTPUTS)}, got {value!r}"
        )
    return str(value)


def generation_meta(
    form: QpFormulation,
    *,
    prefix: str = "mhe",
    float32: bool = False,
    speed_bandwidth_hz: float | None = None,
    sign_band: float | None = None,
    angle_output: str | None = None,
) -> dict:
    """The options that determine the generated code (JSON-serialisable).

    Parameters are those of :func:`generate_c`; ``None`` takes the estimator's default.
    """
    d = estimator_defaults()
    bw = float(d["speed_bandwidth_hz"] if speed_bandwidth_hz is None else speed_bandwidth_hz)
    sb = sign_band if sign_band is not None else d.get("sign_band", 0.0)
    if not (math.isfinite(bw) and bw > 0):
        raise InvalidParameterError(f"speed_bandwidth_hz must be positive, got {bw!r}")
    if not (math.isfinite(float(sb)) and float(sb) >= 0):
        raise InvalidParameterError(f"sign_band must be >= 0, got {sb!r}")
    m = form.motor
    return {
        "formulation": form.name,
        "horizon": int(form.horizon),
        "discretisation": form.discretisation,
        "ts": float(form.ts),
        "weights": _weights_dict(form),
        "motor": {f.name: getattr(m, f.name) for f in fields(m)},
        "prefix": check_prefix(prefix),
        "float32": bool(float32),
        "speed_bandwidth_hz": bw,
        "sign_band": float(sb),
        "sign_hold": max(1, round(float(d["sign_hold_s"]) / float(form.ts))),
        "angle_output": _check_angle_output(
            d["angle_output"] if angle_output is None else angle_output
        ),
        "mhe_qp_version": __version__,
        # the formulation's mathematics itself, so that an edited formulation or model never
        # gets a stale library from the cache (the options alone do not change)
        "functions_sha256": hashlib.sha256(
            (form.qp_function.serialize() + form.state_function.serialize()).encode()
        ).hexdigest(),
    }


def generate_c(
    form: QpFormulation,
    out_dir: str | Path,
    *,
    prefix: str = "mhe",
    float32: bool = False,
    speed_bandwidth_hz: float | None = None,
    sign_band: float | None = None,
    angle_output: str | None = None,
    raw: bool = False,
    overwrite: bool = False,
    command: str | None = None,
) -> GeneratedCode:
    """Write the C estimator of a built formulation into ``out_dir``.

    Parameters
    ----------
    form : QpFormulation
        A built formulation (``condensed``, ``fullspace``, ``paper``, or any unconstrained /
        equality-constrained one with the X = [x_{k−N}; …; x_k] layout).
    out_dir : str or Path
        Destination directory (created; must be empty or absent unless ``overwrite``).
    prefix : str
        C symbol and file prefix.
    float32 : bool
        Generate single precision (``float``) instead of ``double``.
    speed_bandwidth_hz : float, optional
        PLL natural frequency (Hz); default: :class:`~mhe_qp.estimator.MheEstimator`'s.
    sign_band : float, optional
        Speed (electrical rad/s) above which the sign of ω̂ corrects the angle branch;
        default: the estimator's.
    angle_output : {"pll", "mhe"}, optional
        θ̂ from the PLL or from the newest MHE state; default: the estimator's.
    raw : bool
        Also emit the formulation's bare QP and state Functions (``<prefix>_raw.c/.h``).
    overwrite : bool
        Replace an existing non-empty ``out_dir``.
    command : str, optional
        Command line written into the header comment (default: reconstructed).

    Returns
    -------
    GeneratedCode

    Raises
    ------
    UnsupportedFormulationError
        For inequality-constrained formulations or another decision layout.
    OutputExistsError
        If ``out_dir`` is a non-empty directory and ``overwrite`` is False.
    InvalidParameterError
        On a bad prefix or bandwidth.
    """
    if not isinstance(form, QpFormulation):
        raise InvalidParameterError(f"generate_c needs a built formulation, got {form!r}")
    meta = generation_meta(
        form,
        prefix=prefix,
        float32=float32,
        speed_bandwidth_hz=speed_bandwidth_hz,
        sign_band=sign_band,
        angle_output=angle_output,
    )
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise OutputExistsError(f"{out} exists and is not empty; choose another --out or --force")
    model = _build_model(form, prefix)
    real = "float" if float32 else "double"
    key = options_key(meta)
    wn = 2.0 * math.pi * meta["speed_bandwidth_hz"]  # as MheEstimator: ζ = 1
    kp, ki = 2.0 * wn, wn * wn
    F = model.window
    sz_arg = max(F.sz_arg(), model.propagate.sz_arg())
    sz_res = max(F.sz_res(), model.propagate.sz_res())
    sz_iw = max(F.sz_iw(), model.propagate.sz_iw())
    sz_w = max(F.sz_w(), model.propagate.sz_w())
    PREFIX = prefix.upper()
    out_lines = [
        f"    {prefix}_real {n}[{k}];" for n, k in zip(model.out_names, model.out_nnz, strict=True)
    ]
    defines = "".join(f"#define {PREFIX}_{k} {v}\n" for k, v in model.defines.items())
    local_defines = "".join(f"#define CG_{k} {v}\n" for k, v in model.defines.items())
    if model.solver == "kkt-band-ldl":
        out_lines.append(
            f"    {prefix}_real K[{PREFIX}_KKT_N * ({PREFIX}_KKT_BW + 1)]; /* banded LDL */"
        )
        out_lines.append(f"    {prefix}_real r[{PREFIX}_KKT_N];")
    m = form.motor
    wtxt = ", ".join(f"{k} = {v!r}" for k, v in meta["weights"].items())
    rpm = 1000.0
    subs = {
        "prefix": prefix,
        "PREFIX": PREFIX,
        "version": __version__,
        "casadi_version": ca.__version__,
        "key": key,
        "command": command or _options_command(meta),
        "formulation": form.name,
        "N": str(form.horizon),
        "n_z": str(form.n_z),
        "discretisation": form.discretisation,
        "weights": wtxt,
        "R": _lit(m.R),
        "L": _lit(m.L),
        "psi_f": _lit(m.psi_f),
        "pole_pairs": str(m.pole_pairs),
        "ts": repr(float(form.ts)),
        "ts_lit": _lit(form.ts),
        "ts_us": f"{form.ts * 1e6:g}",
        "bw_hz": repr(meta["speed_bandwidth_hz"]),
        "kp": f"{kp:.6g}",
        "ki": f"{ki:.6g}",
        "kp_lit": _lit(kp),
        "ki_lit": _lit(ki),
        "sign_band": repr(meta["sign_band"]),
        "sign_band_lit": _lit(meta["sign_band"]),
        "sign_hold": str(meta["sign_hold"]),
        "angle_mhe": "1" if meta["angle_output"] == "mhe" else "0",
        "angle_output": "PLL (filtered)" if meta["angle_output"] == "pll" else "newest MHE state",
        "solver": model.solver,
        "real": real,
        "defines": defines,
        "local_defines": local_defines,
        "sz_arg": str(sz_arg),
        "sz_res": str(sz_res),
        "sz_iw": str(sz_iw),
        "sz_w": str(sz_w),
        "outputs": "\n".join(out_lines),
        "solve_code": model.solve_code,
        "states_code": model.states_code,
        "res_code": "\n".join(f"    res[{i}] = s->{n};" for i, n in enumerate(model.out_names)),
        "rpm": _lit(rpm),
        "omega_e": _lit(rpm_to_omega_e(rpm, m.pole_pairs)),
        "state_note": "window, PLL and solver work arrays",
        "raw_note": ", `" + prefix + "_raw.c/.h` (bare QP Functions)" if raw else "",
    }

    def render(t: str) -> str:
        from string import Template

        return Template(t).substitute(subs)

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        cg_opts = {"with_header": True, "casadi_real": real, "casadi_int": "int"}
        cg = ca.CodeGenerator(f"{prefix}_casadi.c", cg_opts)
        cg.add(F)
        cg.add(model.propagate)
        cg.generate(str(tmp) + os.sep)
        src = tmp / f"{prefix}_casadi.c"
        src.write_text(_silence_unused(src.read_text()))
        files = {
            f"{prefix}.h": render(_HEADER),
            f"{prefix}.c": render(_SOURCE),
            "Makefile": render(_MAKEFILE),
            "CMakeLists.txt": render(_CMAKE),
            "example_main.c": render(_EXAMPLE),
            "README.md": render(_README),
        }
        for name, text in files.items():
            (tmp / name).write_text(text)
        if raw:
            rg = ca.CodeGenerator(f"{prefix}_raw.c", cg_opts)
            rg.add(form.qp_function)
            rg.add(form.state_function)
            rg.generate(str(tmp) + os.sep)
            raw_src = tmp / f"{prefix}_raw.c"
            raw_src.write_text(_silence_unused(raw_src.read_text()))
        full_meta = {
            **meta,
            "solver": model.solver,
            "key": key,
            "n_z": int(form.n_z),
            "window_instructions": int(F.n_instructions()),
            "outputs": dict(zip(model.out_names, model.out_nnz, strict=True)),
            **{k.lower(): v for k, v in model.defines.items()},
        }
        (tmp / f"{prefix}_meta.json").write_text(json.dumps(full_meta, indent=2) + "\n")
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    names = tuple(sorted(p.name for p in out.iterdir()))
    return GeneratedCode(
        out,
        prefix,
        names,
        (f"{prefix}.c", f"{prefix}_casadi.c"),
        model.solver,
        full_meta,
    )
