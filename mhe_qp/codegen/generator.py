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
    The estimator of :class:`mhe_qp.estimators.mhe.MheEstimator`, written out: window buffering,
    the QP solve, the branch choice and the type-2 PLL, the status codes. The solve is an
    unrolled LDLᵀ of the 4×4 P (unconstrained formulations, ``condensed``; the loops of
    :func:`mhe_qp.solvers.condensed_chol.chol_solve` for another size), the Riccati
    recursion of :mod:`mhe_qp.codegen.riccati` (equality formulations with the stage
    structure, ``fullspace``, ``paper``, ``noise``: O(N), the default) or a banded LDLᵀ of
    the KKT matrix ordered x₀, λ₀, x₁, λ₁, …, x_N (``kkt="banded"``, the reference:
    half-bandwidth 7 whatever N is, no pivoting needed because every leading block is
    definite on an observable window).

In the float build every libm call is the float one (``sinf``, ``atan2f``, …; no
``<tgmath.h>``, which newlib cannot serve), in CasADi's file too (:func:`float_math`), so a
single-precision FPU (Cortex-M4F) runs it without double-precision helpers.

The C is malloc-free (the caller allocates the fully defined state struct), uses libm only
and builds clean with ``gcc -std=c99 -O2 -Wall -Wextra -Werror -pedantic``. Everything is
written into a temporary directory next to the destination and renamed at the end, so an
error never leaves a half-written directory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from mhe_qp.codegen import abi, cortex_m, riccati
from mhe_qp.codegen.affine import affine_map, affine_rows, ccs, ccs_index
from mhe_qp.codegen.arguments import omega_max
from mhe_qp.codegen.c_names import check_prefix, comment_text
from mhe_qp.codegen.c_text import c_double_literal, float_math, strip_null_tests
from mhe_qp.codegen.condensed import structured_window
from mhe_qp.codegen.errors import CodegenError
from mhe_qp.codegen.fastmath import atan2_subs
from mhe_qp.codegen.package_out import (
    KKT_KERNELS,
    OutputExistsError,
    check_output_dir,
    generation_meta,
    options_command,
    options_key,
    package_subs,
    write_package,
)
from mhe_qp.errors import InvalidParameterError, MheQpError
from mhe_qp.estimators.config import DEFAULT_TS, EstimatorConfig, PllConfig
from mhe_qp.estimators.formulation import QpFormulation
from mhe_qp.model.discrete import discretise_sx
from mhe_qp.model.motor import rpm_to_omega_e

__all__ = [
    "KKT_KERNELS",
    "CodegenError",
    "GeneratedCode",
    "OutputExistsError",
    "UnsupportedFormulationError",
    "check_output_dir",
    "check_prefix",
    "comment_text",
    "estimator_defaults",
    "float_math",
    "generate_c",
    "generation_meta",
    "options_key",
    "strip_null_tests",
    "write_package",
]


class UnsupportedFormulationError(CodegenError, ValueError):
    """The formulation has a structure the C generator does not handle (e.g. inequalities)."""


def estimator_defaults() -> dict[str, object]:
    """The estimator's defaults that the generator uses, from :mod:`mhe_qp.estimators.config`.

    Returns
    -------
    dict
        ``horizon``, ``ts`` (s), ``discretisation`` and the ``[pll]`` fields
        (``speed_bandwidth_hz`` Hz, ``sign_band`` rad/s, ``sign_hold_s`` s, ``angle_output``).
    """
    d = EstimatorConfig()
    return {
        "horizon": d.mhe.horizon,
        "ts": DEFAULT_TS,
        "discretisation": d.discretisation,
        **d.pll.model_dump(),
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
        ``"cholesky"``, ``"riccati"`` or ``"kkt-band-ldl"``.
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
#: The name codegen/speed_mhe.py imports.
_lit = c_double_literal


def _real_lit(x: float, float32: bool) -> str:
    """A ``real_t`` constant: the double literal cast (folded at compile time, no promotion)."""
    del float32  # the cast makes it a float constant in the float build
    return f"((real_t){_lit(x)})"


# --------------------------------------------------------------------------- model
@dataclass
class _Model:
    """The CasADi Functions and the C fragments of one formulation."""

    window: ca.Function
    propagate: ca.Function
    solver: str
    out_names: list[str]
    out_nnz: list[int]
    solve: dict  # template values of the solve (P entries or the KKT assembly)
    first_rows: list[list[str]]
    last_rows: list[list[str]]
    defines: dict[str, int]


def _cholesky_solve(
    P: ca.SX, q: ca.SX, n_z: int, float32: bool, outs: list, names: list[str]
) -> tuple[dict, dict[str, int]]:
    """The unconstrained window's solve (an LDLᵀ of P); P's lower triangle and q join ``outs``."""
    Pl = ca.tril(P)
    outs += [ca.vertcat(*Pl.nonzeros()), ca.densify(q)]
    names += ["P", "q"]
    rows, cols = ccs(Pl)
    solve: dict = {"p_entries": list(zip(rows, cols, strict=True)), "chol_ldl": None}
    if n_z == riccati.NX:
        # P's constant entries (the weights of the current rows) are literals, its zeros
        # drop out of the factorisation: fewer products, and fewer divisions at run time
        packed, const = [], {}
        for a in range(n_z):
            for b in range(a, n_z):
                e = P[b, a]
                if e.is_constant():
                    const[len(packed)] = v = float(ca.evalf(e))
                    packed.append(_real_lit(v, float32))
                else:
                    packed.append(f"s->P[{ccs_index(rows, cols, b, a)}]")
        solve["chol_ldl"] = riccati.ldl_lines(
            packed,
            [[f"-s->q[{j}]" for j in range(n_z)]],
            [[f"z[{j}]" for j in range(n_z)]],
            const,
        )
    return solve, {}


def _equality_solve(
    form: QpFormulation,
    P: ca.SX,
    q: ca.SX,
    A: ca.SX,
    lba: ca.SX,
    params: list,
    kkt: str | None,
    float32: bool,
    outs: list,
    names: list[str],
) -> tuple[str, dict, dict[str, int]]:
    """The equality-constrained window's solver (Riccati or banded KKT), its solve and defines.

    The window outputs the chosen kernel reads are appended to ``outs`` and ``names``.
    """
    N, n_z = form.horizon, form.n_z
    stages = None
    if kkt in (None, "riccati"):
        try:
            stages = riccati.extract_stages(P, A, params, N)
        except riccati.RiccatiStructureError as exc:
            if kkt == "riccati":
                raise UnsupportedFormulationError(
                    f"formulation {form.name!r}: no Riccati kernel ({exc}); use kkt='banded'"
                ) from None
    if stages is not None:
        solver = "riccati"
        q_dense, l_dense = ca.densify(q), ca.densify(lba)
        solve, extra = riccati.riccati_code(
            stages,
            lambda v: _real_lit(v, float32),
            lambda k: None if q_dense[k].is_zero() else f"s->q[{k}]",
            lambda k: None if l_dense[k].is_zero() else f"s->l[{k}]",
        )
        for name, exprs in extra:
            outs.append(ca.vertcat(*exprs))
            names.append(name)
        outs += [q_dense, l_dense]
        names += ["q", "l"]
        defines = {}
    elif n_z != 4 * (N + 1) or A.size1() != 4 * N:
        raise UnsupportedFormulationError(
            f"formulation {form.name!r}: the banded KKT solver needs the decision "
            f"X = [x_(k-N); ...; x_k] (4(N+1) = {4 * (N + 1)} variables) and 4N = {4 * N} "
            f"dynamics rows, got {n_z} variables and {A.size1()} rows"
        )
    else:
        solver = "kkt-band-ldl"
        outs += [ca.vertcat(*P.nonzeros()), ca.densify(q), ca.vertcat(*A.nonzeros()), lba]
        names += ["P", "q", "A", "l"]
        solve, defines = _kkt_assembly(P, A)
    return solver, solve, defines


def _build_model(form: QpFormulation, prefix: str, kkt: str | None, float32: bool) -> _Model:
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
    # a condensed window: P, q and x_k by the block recursion (codegen.condensed), checked
    # against the two Functions above; None keeps CasADi's derivatives of the rolled-out cost
    structured = structured_window(form, Y, U, omega, prior, w) if A.size1() == 0 else None
    if structured is not None:
        P, q, x_s, z_s = structured
        x_last = ca.substitute(x_s, z_s, z)

    outs: list = [prior]
    names = ["prior"]
    st = "s"
    if A.size1() == 0:
        solver = "cholesky"
        solve, defines = _cholesky_solve(P, q, n_z, float32, outs, names)
    else:
        _check_equality(form, lba, uba, [Y, U, omega, xf, pe])
        solver, solve, defines = _equality_solve(
            form, P, q, A, lba, [Y, U, omega, xf, pe], kkt, float32, outs, names
        )
    a_first = affine_map("first", x_first, z, outs, names, n_z, st)
    a_last = affine_map("last", x_last, z, outs, names, n_z, st)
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
        solve,
        affine_rows(a_first),
        affine_rows(a_last),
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


def _kkt_assembly(P: ca.SX, A: ca.SX) -> tuple[dict, dict[str, int]]:
    """Where P, A, −q and l go in the banded KKT matrix ordered x₀, λ₀, x₁, …, x_N."""
    n_z, m = P.size1(), A.size1()
    pv = [8 * (j // 4) + j % 4 for j in range(n_z)]
    pc = [8 * (r // 4) + 4 + r % 4 for r in range(m)]
    entries: list[tuple[int, int, str, int]] = []
    pr, pcol = ccs(P)
    for k, (r, c) in enumerate(zip(pr, pcol, strict=True)):
        i, j = pv[r], pv[c]
        if i >= j:
            entries.append((i, j, "P", k))
    ar, acol = ccs(A)
    for k, (r, c) in enumerate(zip(ar, acol, strict=True)):
        i, j = pc[r], pv[c]
        entries.append((max(i, j), min(i, j), "A", k))
    bw = max(i - j for i, j, _, _ in entries)
    solve = {
        # band storage: row i holds columns i-bw .. i, the diagonal last
        "k_entries": [(i * (bw + 1) + bw - (i - j), mat, k) for i, j, mat, k in entries],
        "r_q": pv,
        "r_l": pc,
    }
    return solve, {"KKT_N": n_z + m, "KKT_BW": bw}


def _type3_subs(pll: dict, ts: float) -> dict[str, str]:
    """Constants of the type-3 loop, each computed as ``MheEstimator`` computes it.

    ``0.5·T_s·T_s`` and ``T_s·3`` are the products the Python evaluates left to right, the
    bandwidths ``2π·f`` (rad/s) with the minimum capped at the maximum, so the double
    build follows the Python bit for bit.
    """
    w_max = 2.0 * math.pi * pll["type3_bandwidth_hz"]
    w_min = min(2.0 * math.pi * pll["type3_min_bandwidth_hz"], w_max)
    return {
        "t3_half_ts2_lit": _lit(0.5 * ts * ts),
        "t3_ts3_lit": _lit(ts * 3.0),
        "t3_w_max_lit": _lit(w_max),
        "t3_w_min_lit": _lit(w_min),
        "t3_full_lit": _lit(pll["type3_full_speed"]),
    }


def _solver_subs(model: _Model) -> dict[str, object]:
    """The template values of the window's solver: kernel, sizes, outputs, solve lines."""
    F, prop = model.window, model.propagate
    return {
        "solver": model.solver,
        "defines": list(model.defines.items()),
        "kkt_n": model.defines.get("KKT_N"),
        "kkt_bw": model.defines.get("KKT_BW"),
        "sz_arg": str(max(F.sz_arg(), prop.sz_arg())),
        "sz_res": str(max(F.sz_res(), prop.sz_res())),
        "sz_iw": str(max(F.sz_iw(), prop.sz_iw())),
        "sz_w": str(max(F.sz_w(), prop.sz_w())),
        "outputs": list(zip(model.out_names, model.out_nnz, strict=True)),
        **model.solve,
        "first_rows": model.first_rows,
        "last_rows": model.last_rows,
    }


def _template_subs(
    form: QpFormulation,
    model: _Model,
    meta: dict,
    prefix: str,
    float32: bool,
    raw: bool,
    command: str,
    key: str,
) -> dict[str, object]:
    """Every value the package's templates read (motor, PLL gains, limits, solver, notes)."""
    real = "float" if float32 else "double"
    wn = 2.0 * math.pi * meta["speed_bandwidth_hz"]  # as MheEstimator: ζ = 1
    kp, ki = 2.0 * wn, wn * wn
    m = form.motor
    wtxt = ", ".join(f"{k} = {v!r}" for k, v in meta["weights"].items())
    rpm = 1000.0
    m4_own, m4_rows = cortex_m.m4f_readme_values(form.name, form.horizon)
    return {
        **package_subs(prefix, key, command or options_command(meta)),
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
        "i_max": repr(meta["i_max"]),
        "u_max": repr(meta["u_max"]),
        "i_max_lit": _lit(meta["i_max"]),
        "u_max_lit": _lit(meta["u_max"]),
        "omega_max_lit": _lit(omega_max(m)),
        "angle_mhe": "1" if meta["angle_output"] == "mhe" else "0",
        "angle_output": "PLL (filtered)" if meta["angle_output"] == "pll" else "newest MHE state",
        "real": real,
        "f": "f" if float32 else "",
        "functions": [abi.prototype(fn, prefix) for fn in abi.FUNCTIONS],
        "rpm": _lit(rpm),
        "omega_e": _lit(rpm_to_omega_e(rpm, m.pole_pairs)),
        "pll": meta["pll"],
        **_type3_subs(meta["pll"], float(form.ts)),
        **atan2_subs(bool(float32)),
        "m4": m4_own,
        "m4_table": m4_rows,
        **_solver_subs(model),
        "state_note": "window, PLL and solver work arrays",
        "raw_note": ", `" + prefix + "_raw.c/.h` (bare QP Functions)" if raw else "",
    }


def _model_or_refusal(form: QpFormulation, prefix: str, kkt: str | None, float32: bool) -> _Model:
    """:func:`_build_model`, a CasADi or shape error as :class:`UnsupportedFormulationError`."""
    try:
        return _build_model(form, prefix, kkt, float32)
    except MheQpError:
        raise
    except (RuntimeError, ValueError, TypeError, NotImplementedError) as exc:
        # CasADi and shape errors of a formulation the generator does not know how to write
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[-1]
        raise UnsupportedFormulationError(
            f"formulation {form.name!r} cannot be generated as C ({type(exc).__name__}: "
            f"{first[:200]})"
        ) from exc


def _package_templates(prefix: str) -> dict[str, str]:
    """Generated file name → its template (:data:`TEMPLATE_DIR`)."""
    return {
        f"{prefix}.h": "estimator.h.j2",
        f"{prefix}.c": "estimator.c.j2",
        "Makefile": "Makefile.j2",
        "CMakeLists.txt": "CMakeLists.txt.j2",
        "example_main.c": "example_main.c.j2",
        "README.md": "README.md.j2",
    }


def generate_c(
    form: QpFormulation,
    out_dir: str | Path,
    *,
    prefix: str = "mhe",
    float32: bool = False,
    pll: PllConfig | None = None,
    raw: bool = False,
    overwrite: bool = False,
    command: str | None = None,
    i_max: float | None = None,
    u_max: float | None = None,
    kkt: str | None = None,
    extra_files: dict[str, str] | None = None,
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
    pll : PllConfig, optional
        The angle output: PLL natural frequency, branch band and hold, θ̂ from the PLL or
        from the newest MHE state (:class:`mhe_qp.estimators.config.PllConfig`; default its
        defaults).
    raw : bool
        Also emit the formulation's bare QP and state Functions (``<prefix>_raw.c/.h``).
    overwrite : bool
        Replace an existing non-empty ``out_dir``.
    command : str, optional
        Command line written into the header comment (default: reconstructed).
    i_max, u_max : float, optional
        Largest plausible |i_α|, |i_β| (A) and |u_α|, |u_β| (V): a sample beyond them gets
        status −1 like a NaN (state untouched). Default:
        :func:`mhe_qp.model.bounds.plausible_limits` of the formulation's motor.
    kkt : {"riccati", "banded"}, optional
        Kernel of an equality-constrained window: the Riccati recursion over the stages
        (:mod:`mhe_qp.codegen.riccati`; needs the OCP structure, e.g. ``fullspace``,
        ``paper``, ``noise``) or the banded LDLᵀ of the KKT matrix (the reference; needs the
        decision X = [x_{k−N}; …; x_k]). Default None: riccati where the structure allows,
        else banded. Unconstrained formulations (``condensed``) ignore it.
    extra_files : dict of str → str, optional
        More files of the package (name → text), e.g. the per-period inverter model's
        ``<prefix>_inverter.c/.h`` (:mod:`mhe_qp.codegen.inverter_period_c`).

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
        hint = (
            "; the speed-state MHE is generated by mhe_qp.codegen.generate_speed_c"
            if hasattr(form, "step_function")
            else ""
        )
        raise InvalidParameterError(f"generate_c needs a built formulation, got {form!r}{hint}")
    meta = generation_meta(
        form,
        prefix=prefix,
        float32=float32,
        pll=pll,
        i_max=i_max,
        u_max=u_max,
        kkt=kkt,
    )
    out = Path(out_dir)
    check_output_dir(out, overwrite=overwrite)
    model = _model_or_refusal(form, prefix, kkt, bool(float32))
    real = "float" if float32 else "double"
    key = options_key(meta)
    subs = _template_subs(form, model, meta, prefix, float32, raw, command or "", key)
    F = model.window

    full_meta = write_package(
        out,
        prefix,
        real=real,
        float32=float32,
        functions=[F, model.propagate],
        templates=_package_templates(prefix),
        subs=subs,
        extra_files=extra_files,
        meta={
            **meta,
            "solver": model.solver,
            "key": key,
            "n_z": int(form.n_z),
            "window_instructions": int(F.n_instructions()),
            "outputs": dict(zip(model.out_names, model.out_nnz, strict=True)),
            **{k.lower(): v for k, v in model.defines.items()},
        },
        raw_functions=[form.qp_function, form.state_function] if raw else None,
        small_trig=True,
    )
    names = tuple(full_meta["files"])
    return GeneratedCode(
        out,
        prefix,
        names,
        (f"{prefix}.c", f"{prefix}_casadi.c"),
        model.solver,
        full_meta,
    )
