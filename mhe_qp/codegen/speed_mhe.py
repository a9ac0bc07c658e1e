"""Generate the speed-state MHE (``mhe.formulation = "nonlinear"``) as C99 (issues 9 and 10).

What is generated for a built :class:`formulations.nonlinear.NonlinearModel`:

``<prefix>_casadi.c/.h``
    Kernels of :mod:`mhe_qp.codegen.speed_kernels`, generated with
    ``CodeGenerator(with_header=True)``: the model step f(x, u) (its Jacobian written out
    for ``exact`` and checked against the model's ``step_function`` when generated; the
    ``step_function`` itself, inlined, for ``euler``), the EKF time update and the gate. The
    window's kernels (measurement update, one forward and one backward stage of the solve)
    are written into ``<prefix>.c`` by :func:`~mhe_qp.codegen.speed_kernels.kernel_c`: the
    same operations, scheduled for fewer register spills.
``<prefix>.h/.c``
    :class:`mhe_qp.estimators.speed_mhe.SpeedStateMhe` written out (template ``speed_mhe.c.j2``):
    sample 0
    sets the measured states, the window grows to N + 1 samples, the arrival EKF runs N samples
    behind it, one Gauss–Newton QP per sample (``iterations``) linearised at the previous
    solution shifted by one sample, the innovation gate, θ rebased by 2π with the window, the
    status codes and the I_MAX/U_MAX plausibility check of the other packages.

The API (``<prefix>_init``, ``_step``, ``_run``, ``_state_size``) is :mod:`mhe_qp.codegen.abi`'s,
so :class:`mhe_qp.codegen.binding.CEstimator` loads it as it loads the QP packages. The float
build calls only float libm functions (:func:`~mhe_qp.codegen.generator.float_math`).
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict
from pathlib import Path

import casadi as ca

from mhe_qp.codegen import abi, cortex_m
from mhe_qp.codegen.arguments import sample_limits
from mhe_qp.codegen.generator import (
    GeneratedCode,
    UnsupportedFormulationError,
    _lit,
    check_output_dir,
    check_prefix,
    options_key,
    write_package,
)
from mhe_qp.codegen.speed_kernels import kernel_c, kernel_functions, n_packed, packed_index
from mhe_qp.codegen.speed_subs import (
    command_of,
    inverter_meta,
    model_subs,
    options_subs,
    runtime_subs,
    trig_subs,
)
from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.speed_mhe import NonlinearModel, SpeedOptions
from mhe_qp.estimators.trust import speed_trust_settings
from mhe_qp.model.motor import rpm_to_omega_e
from mhe_qp.version import VERSION

__all__ = ["generate_speed_c", "is_speed_model", "speed_generation_meta"]

#: Kernels (their CasADi instruction counts in the meta).
_KERNELS = ("model", "predict", "update", "gate", "fwd", "bwd")
#: Those generated into ``<prefix>_casadi.c`` by CasADi; the others are written into
#: ``<prefix>.c`` by :func:`kernel_c`.
_CASADI_KERNELS = ("gate",)
#: How :func:`kernel_c` writes the kernels: (C name, Function, output parameters, options) per
#: target, chosen by instruction counts (gcc -O3 on x86-64, -O2 on the Cortex-M4F): x86-64
#: (SSE's 16 registers, memory operands) reads inputs where used, the forward stage in its
#: kernel_c order with x⁻, P⁻ in the work array; other targets (the Cortex-M4F: 32 single
#: registers, loads separate instructions) read each input once (restrict) in CasADi's order.
#: Every style gives CasADi's results bit for bit.
_FWD_OUT = ["A", "e_next", "K_next", "P_next", "s_piv", "x_next"]
_KERNEL_STYLES = {
    "x86": (
        ("mhe_upd", "update", None, {"reload": True}),
        ("mhe_fwd", "fwd_c", _FWD_OUT, {"reload": True, "qualifier": "CG_NOINLINE "}),
        ("mhe_bwd", "bwd_c", ["xs", "lam"], {"restrict": True, "qualifier": "CG_NOINLINE "}),
        ("mhe_pred", "predict", None, {}),
        ("mhe_model", "model", None, {}),
    ),
    "other": (
        ("mhe_upd", "update", None, {"restrict": True}),
        ("mhe_fwd", "fwd", _FWD_OUT, {"restrict": True, "work": True}),
        ("mhe_bwd", "bwd_c", ["xs", "lam"], {"restrict": True}),
        ("mhe_pred", "predict", None, {"restrict": True}),
        ("mhe_model", "model", None, {"restrict": True}),
    ),
}
_X86 = "defined(__x86_64__) || defined(_M_X64) || defined(__i386__) || defined(_M_IX86)"


#: The kernels that depend on the model's dynamics: a start-up model has its own, their names
#: suffixed ``_su`` (the measurement update and the gate are the same).
_DYNAMIC = ("mhe_fwd", "mhe_bwd", "mhe_pred", "mhe_model")


def _kernel_style_c(fns: dict, f: str, style: str, *, gate: bool, suffix: str = "") -> str:
    """The kernels' C in one of the :data:`_KERNEL_STYLES` (``suffix``: the dynamic ones only)."""
    return "\n".join(
        kernel_c(fns[key], c_name + suffix, outs or list(fns[key].name_out()), f=f, **opts)
        for c_name, key, outs, opts in _KERNEL_STYLES[style]
        # the gated window's newest state comes with its covariance (mhe_pred)
        if not (gate and c_name == "mhe_model") and (not suffix or c_name in _DYNAMIC)
    )


def _kernels_c(fns: dict, f: str, *, gate: bool, startup: dict | None = None) -> str:
    """The kernels' C for ``<prefix>.c``: :data:`_KERNEL_STYLES`, chosen by the preprocessor.

    ``startup``: the start-up model's Functions, whose dynamic kernels follow (``_su``).
    """
    parts = []
    for k in ("x86", "other"):
        text = _kernel_style_c(fns, f, k, gate=gate)
        if startup is not None:
            text += "\n" + _kernel_style_c(startup, f, k, gate=gate, suffix="_su")
        parts.append(text)
    return f"#if {_X86}\n{parts[0]}#else\n{parts[1]}#endif\n"


#: mhe_gate passes 3 inputs and 2 outputs.
_MIN_ARG, _MIN_RES = 3, 2


def is_speed_model(obj: object) -> bool:
    """Whether ``obj`` is a built speed-state model (``formulations.nonlinear.build``)."""
    return all(hasattr(obj, a) for a in ("step_function", "q_diag", "r_var", "p0_diag", "nx"))


def _check_model(model) -> None:
    if not is_speed_model(model):
        raise InvalidParameterError(
            f"generate_speed_c needs a built speed-state model (formulations.nonlinear.build), "
            f"got {model!r}"
        )
    load = bool(getattr(model, "load_state", False))
    v_err = getattr(model, "v_err_index", None) is not None
    expected = 4 + bool(model.flux_state) + load + v_err
    if model.theta_index != 2 or model.omega_index != 3 or model.nx != expected:
        raise UnsupportedFormulationError(
            "the C of the speed-state MHE needs the state "
            "[i_a, i_b, theta, omega(, psi_f)(, T_L)(, V_err)]"
        )
    bad = [i for i, q in enumerate(model.q_diag) if not q > 0.0]
    if bad:
        raise UnsupportedFormulationError(
            f"the C of the speed-state MHE needs process noise on every state (its kernel is "
            f"the noise-on-every-state Riccati recursion); q_diag[{bad[0]}] = "
            f"{model.q_diag[bad[0]]!r}: give it a small positive variance"
        )


def speed_generation_meta(
    model,
    *,
    prefix: str = "mhe",
    float32: bool = False,
    i_max: float | None = None,
    u_max: float | None = None,
    options: SpeedOptions | None = None,
    runtime_weights: bool = False,
) -> dict:
    """The options that determine the generated code (JSON-serialisable).

    Parameters are those of :func:`generate_speed_c`.

    Raises
    ------
    InvalidParameterError
        On a bad prefix or limit, options that are not a
        :class:`~mhe_qp.estimators.speed_mhe.SpeedOptions`, or a ψ_f hold without the ψ_f state.
    UnsupportedFormulationError
        On a model the generator does not handle (a state without process noise).
    """
    return _generation_meta(
        model,
        prefix=prefix,
        float32=float32,
        i_max=i_max,
        u_max=u_max,
        options=options,
        runtime_weights=runtime_weights,
    )[0]


def _generation_meta(
    model,
    *,
    prefix: str = "mhe",
    float32: bool = False,
    i_max: float | None = None,
    u_max: float | None = None,
    options: SpeedOptions | None = None,
    runtime_weights: bool = False,
) -> tuple[dict, NonlinearModel | None]:
    """:func:`speed_generation_meta` and the start-up model (built once, for the key too).

    With ``runtime_weights`` the weights the code takes at run time (Q, r and the trust
    signal's low-speed limit, which follows from them) are None: they are not in the code.
    """
    _check_model(model)
    m = model.motor
    limits = sample_limits(m, i_max, u_max)
    opt = SpeedOptions() if options is None else options
    if not isinstance(opt, SpeedOptions):
        raise InvalidParameterError(f"options must be a SpeedOptions, got {options!r}")
    opt.check_model(bool(model.flux_state))
    opt, su = opt.for_model(model)  # the start-up model's step is in the key too
    steps = model.step_function.serialize() + ("" if su is None else su.step_function.serialize())
    src = b"".join(
        Path(__file__).with_name(n).read_bytes()
        for n in ("speed_mhe.py", "speed_kernels.py", "speed_subs.py")
    )
    trust = asdict(speed_trust_settings(model, opt.gate))
    rt = bool(runtime_weights)
    if rt:
        trust["omega_low"] = None
    meta = {
        "formulation": "nonlinear",
        "horizon": int(model.horizon),
        "discretisation": model.discretisation,
        "ts": float(model.ts),
        "flux_state": bool(model.flux_state),
        "load_state": bool(getattr(model, "load_state", False)),
        "inverter": inverter_meta(model),
        "nx": int(model.nx),
        "q_diag": None if rt else [float(q) for q in model.q_diag],
        "r_var": None if rt else float(model.r_var),
        "p0_diag": [float(p) for p in model.p0_diag],
        "motor": {k: getattr(m, k) for k in ("R", "L", "psi_f", "pole_pairs", "J", "rated_rpm")},
        "prefix": check_prefix(prefix),
        "float32": bool(float32),
        "i_max": limits["i_max"],
        "u_max": limits["u_max"],
        **opt.as_dict(),
        # the trust signal's constants (DESIGN §9), from the model and the gate
        "trust": trust,
        "mhe_qp_version": VERSION,
        "functions_sha256": hashlib.sha256(steps.encode() + src).hexdigest(),
    }
    if rt:  # only then: the constant build's key and metadata are as they were
        meta["runtime_weights"] = True
    return meta, su


def _package_subs(model, meta, fns, fns_su, su_model, prefix, float32, command) -> dict:
    """The template values of :func:`generate_speed_c`'s package."""
    rt = bool(meta.get("runtime_weights"))
    real = "float" if float32 else "double"
    key = options_key(meta)
    nx, N = model.nx, model.horizon
    kern = [fns[k] for k in _CASADI_KERNELS]
    kernels_c = _kernels_c(
        fns, "f" if float32 else "", gate=meta["gate"] is not None, startup=fns_su
    )
    sets = [fns] if fns_su is None else [fns, fns_su]
    fwd_w = max(
        sum(fn.nnz_out(i) for i, n in enumerate(fn.name_out()) if n.startswith("w_"))
        for fn in (k["fwd_c"] for k in sets)
    )
    m = model.motor
    m4_own, m4_rows = cortex_m.m4f_readme_values("nonlinear", N)
    rpm = 1000.0
    subs = {
        "prefix": prefix,
        "PREFIX": prefix.upper(),
        "version": VERSION,
        "casadi_version": ca.__version__,
        "key": key,
        "command": command or command_of(meta),
        "formulation": "nonlinear",
        "N": str(N),
        "nx": nx,
        "np": n_packed(nx),
        "na": max(int(k["bwd"].numel_in(1)) for k in sets),
        "iterations": meta["iterations"],
        "discretisation": model.discretisation,
        "rt": False,
        "q_text": "" if rt else ", ".join(repr(q) for q in meta["q_diag"]),
        "p0_text": ", ".join(repr(p) for p in meta["p0_diag"]),
        "r_var": repr(meta["r_var"]),
        "p0": [(packed_index(j, j, nx), _lit(p)) for j, p in enumerate(meta["p0_diag"])],
        "q_lit": [(packed_index(j, j, nx), _lit(q)) for j, q in enumerate(meta["q_diag"] or ())],
        "q_lit_su": [
            (packed_index(j, j, nx), _lit(q))
            for j, q in enumerate(su_model.q_diag if su_model is not None and not rt else ())
        ],
        **options_subs(meta, nx, runtime=rt),
        **model_subs(meta, model, nx),
        "real": real,
        "f": "f" if float32 else "",
        "sz_arg": str(max(_MIN_ARG, *(k.sz_arg() for k in kern))),
        "sz_res": str(max(_MIN_RES, *(k.sz_res() for k in kern))),
        "sz_iw": str(max(k.sz_iw() for k in kern)),
        "sz_w": str(max(fwd_w, *(k.sz_w() for k in kern))),
        "kernels_c": kernels_c,
        "functions": [abi.prototype(fn, prefix) for fn in abi.FUNCTIONS],
        "rpm": _lit(rpm),
        "omega_e": _lit(rpm_to_omega_e(rpm, m.pole_pairs)),
        "m4": m4_own,
        "m4_table": m4_rows,
        "solver": "kalman-rts",
        **trig_subs(model.discretisation == "exact", float32),
    }
    if rt:
        subs.update(runtime_subs(meta, nx))
    return subs


def generate_speed_c(
    model,
    out_dir: str | Path,
    *,
    prefix: str = "mhe",
    float32: bool = False,
    overwrite: bool = False,
    command: str | None = None,
    i_max: float | None = None,
    u_max: float | None = None,
    options: SpeedOptions | None = None,
    runtime_weights: bool = False,
    extra_files: dict[str, str] | None = None,
) -> GeneratedCode:
    """Write the C speed-state MHE of a built model into ``out_dir``.

    Parameters
    ----------
    model : formulations.nonlinear.NonlinearModel
        Built with ``formulations.nonlinear.build`` (every process-noise variance > 0).
    out_dir : str or Path
        Destination directory (created; must be empty or absent unless ``overwrite``).
    prefix : str
        C symbol and file prefix.
    float32 : bool
        Single precision (``float``) instead of ``double``.
    overwrite : bool
        Replace a package an earlier codegen wrote in ``out_dir``.
    command : str, optional
        Command line written into the header comment (default: reconstructed).
    i_max, u_max : float, optional
        Largest plausible |i_α|, |i_β| (A) and |u_α|, |u_β| (V) (status −1 beyond them);
        default :func:`mhe_qp.model.bounds.plausible_limits` of the model's motor.
    options : SpeedOptions, optional
        Gate, ψ_f hold, mirror start and its margin, start-up model, iterations, as
        :class:`~mhe_qp.estimators.speed_mhe.SpeedStateMhe`'s
        (:class:`~mhe_qp.estimators.speed_mhe.SpeedOptions`;
        the state holds both starts with a mirror start, and the start-up model's kernels
        are generated beside the model's); default: none, the bare real-time iteration.
    runtime_weights : bool
        Q (``q_diag``) and r (``r_var``) set at run time by ``<prefix>_set_weights`` (before
        the first step), not compiled in: one build serves every weight (what ``tune`` varies);
        the model's own weights are not in the code. Default: compiled in as constants (the
        deployed package).
    extra_files : dict of str → str, optional
        More files of the package (name → text), e.g. the per-period inverter model's
        ``<prefix>_inverter.c/.h`` (:mod:`mhe_qp.codegen.inverter_period_c`).

    Returns
    -------
    GeneratedCode

    Raises
    ------
    UnsupportedFormulationError
        For a model with a state without process noise.
    OutputExistsError
        If ``out_dir`` must not be written.
    InvalidParameterError
        On a bad prefix or option.
    """
    meta, su_model = _generation_meta(
        model,
        prefix=prefix,
        float32=float32,
        i_max=i_max,
        u_max=u_max,
        options=options,
        runtime_weights=runtime_weights,
    )
    out = Path(out_dir)
    check_output_dir(out, overwrite=overwrite)
    rt = bool(runtime_weights)
    fns = kernel_functions(model, prefix, joseph=float32, runtime=rt)  # see kernel_functions
    fns_su = (
        None if su_model is None else kernel_functions(su_model, prefix, joseph=float32, runtime=rt)
    )
    subs = _package_subs(model, meta, fns, fns_su, su_model, prefix, float32, command)
    real, key, kern = subs["real"], subs["key"], [fns[k] for k in _CASADI_KERNELS]

    full_meta = write_package(
        out,
        prefix,
        real=real,
        float32=float32,
        functions=list(kern),
        templates={
            f"{prefix}.h": "speed_mhe.h.j2",
            f"{prefix}.c": "speed_mhe.c.j2",
            "Makefile": "Makefile.j2",
            "CMakeLists.txt": "CMakeLists.txt.j2",
            "example_main.c": "example_main.c.j2",
            "README.md": "speed_README.md.j2",
        },
        subs=subs,
        extra_files=extra_files,
        meta={
            **meta,
            "solver": "kalman-rts",
            "key": key,
            "kernel_instructions": {k: int(fns[k].n_instructions()) for k in _KERNELS},
            **(
                {}
                if fns_su is None
                else {
                    "startup_kernel_instructions": {
                        k: int(fns_su[k].n_instructions())
                        for k in ("model", "predict", "fwd", "bwd")
                    }
                }
            ),
        },
    )
    return GeneratedCode(
        out,
        prefix,
        tuple(full_meta["files"]),
        (f"{prefix}.c", f"{prefix}_casadi.c"),
        "kalman-rts",
        full_meta,
    )
