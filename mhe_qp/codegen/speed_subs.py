"""The template values of the speed-state MHE's C (:mod:`mhe_qp.codegen.speed_mhe`).

The inverter model's, the trust signal's, the forward stage's sin and cos and the command
line written into the header, from the generation metadata.
"""

from __future__ import annotations

import math
import shlex

from mhe_qp.codegen.arguments import omega_max
from mhe_qp.codegen.fastmath import SMALL_ANGLE, horner, small_sin_cos
from mhe_qp.codegen.generator import _lit
from mhe_qp.codegen.speed_kernels import packed_index
from mhe_qp.estimators.inverter_model import EXCITATION_FLOOR
from mhe_qp.estimators.speed_mhe import PSI_HOLD_SCALE
from mhe_qp.estimators.trust import MISFIT_CLIP, OMEGA_STILL

__all__ = [
    "command_of",
    "inverter_meta",
    "inverter_subs",
    "model_subs",
    "options_subs",
    "runtime_subs",
    "trig_subs",
    "trust_subs",
]


def inverter_meta(model) -> dict | None:
    """The model's inverter model as JSON (None without one)."""
    inv = getattr(model, "inverter", None)
    return None if inv is None else inv.as_dict()


def inverter_subs(model, nx: int) -> dict:
    """The template's values of the inverter model (``v_err_state``: V_err estimated)."""
    inv = getattr(model, "inverter", None)
    iv = getattr(model, "v_err_index", None)
    load = 4 + bool(model.flux_state)
    subs = {"load_index": load, "v_err_state": iv is not None}
    if inv is None:
        return {**subs, "inverter_text": "none: the logged voltage is the applied one"}
    what = (
        f"V_err estimated (state {iv}, prior {inv.v_err!r} V, variance {inv.p0_v_err!r} V^2, "
        f"random walk {inv.q_v_err!r} V^2 per phase zero crossing)"
        if iv is not None
        else f"V_err = {inv.v_err!r} V"
    )
    subs["inverter_text"] = (
        f"u - V_err s(i_abc) in alpha-beta, s(i) = i/sqrt(i^2 + {inv.i_smooth!r}^2); {what}; "
        f"r_inv = {inv.r_inv!r} ohm in R"
    )
    if iv is not None:
        subs.update(
            v_err_index=iv,
            v_err0=_lit(inv.v_err),
            p_vv=packed_index(iv, iv, nx),
            q_v_err=_lit(inv.q_v_err),
            e_floor=_lit(EXCITATION_FLOOR),
            i_smooth2=_lit(inv.i_smooth * inv.i_smooth),
        )
    return subs


def trust_subs(trust: dict, nx: int, *, runtime: bool = False) -> dict:
    """The template's values of the trust signal (:class:`~.trust.TrustSettings`'s fields).

    ``runtime``: the low-speed limit is set at run time (:func:`runtime_subs`).
    """
    w_low = None if runtime else trust["omega_low"]
    return {
        "trust_window": str(trust["window"]),
        "trust_threshold": _lit(trust["threshold"]),
        "trust_clip": _lit(trust["clip"]),
        "trust_w_low": "" if w_low is None else _lit(w_low),
        "trust_w_low_hyst": "" if w_low is None else _lit(w_low * trust["hysteresis"]),
        "trust_misfit_clip": _lit(MISFIT_CLIP),
        "trust_omega_still": _lit(OMEGA_STILL),
        "trust_p_theta": packed_index(2, 2, nx),
        "trust_p_omega": packed_index(3, 3, nx),
    }


def command_of(meta: dict) -> str:
    """The ``mhe-qp codegen`` command that writes the package of ``meta`` (for its header).

    The run-time weights build has none (no command writes it; the binding builds it).
    """
    if meta.get("runtime_weights"):
        return "none: the run-time weights build of mhe_qp.codegen.binding (runtime_weights)"
    parts = [
        "mhe-qp codegen --formulation nonlinear",
        f"--horizon {meta['horizon']}",
        f"--prefix {meta['prefix']}",
        f"--discretisation {meta['discretisation']}",
        f"--ts {meta['ts']!r}",
    ]
    # every model option written out: the defaults may change, the package may not
    q, p0 = meta["q_diag"], meta["p0_diag"]
    opts = {
        "flux_state": "true" if meta["flux_state"] else "false",
        "load_state": "true" if meta["load_state"] else "false",
        "q_diag": repr(list(q[:4])),
        "p0_diag": repr(list(p0[:4])),
        "r_var": repr(meta["r_var"]),
    }
    extra = [k for k, flag in (("psi", "flux_state"), ("load", "load_state")) if meta[flag]]
    for i, k in enumerate(extra, start=4):  # their q and p0 follow the four base entries
        opts[f"q_{k}"], opts[f"p0_{k}"] = repr(q[i]), repr(p0[i])
    opts["gate"] = repr(meta["gate"] or 0.0)
    opts["gate_max_skips"] = str(meta["gate_max_skips"])
    opts["iterations"] = str(meta["iterations"])
    if meta["flux_state"]:
        opts["psi_hold_s"] = repr(meta["psi_hold"] * meta["ts"])
    opts["mirror_start_s"] = repr(meta.get("mirror_start", 0) * meta["ts"])
    if meta.get("mirror_start"):
        opts["mirror_margin"] = repr(meta.get("mirror_margin", 0.0))
    opts["startup_s"] = repr(meta.get("startup", 0) * meta["ts"])
    if meta.get("startup"):
        opts["startup_q_omega"] = repr(meta["startup_q_omega"])
    parts += [f"--set {shlex.quote(f'nonlinear.{k}={v}')}" for k, v in opts.items()]
    inv = meta.get("inverter")
    if inv is not None:
        mode = "estimate" if inv["estimate"] else "fixed"
        vals = {"mode": f'"{mode}"', **{k: repr(v) for k, v in inv.items() if k != "estimate"}}
        parts += [f"--set {shlex.quote(f'inverter_model.{k}={v}')}" for k, v in vals.items()]
    if meta["float32"]:
        parts.append("--float")
    return " ".join(parts)


def trig_subs(on: bool, float32: bool) -> dict:
    """The constants of the template's ``mhe_sincos`` (``c_trig``: the forward stage's cos, sin).

    π/2 in parts of few significant bits (fdlibm's 33-bit ``pio2_1`` and its tail in double,
    Cephes' three-part split in float), so that k·part is exact for |a| < ``trig_max``; on
    [−π/4, π/4] the minimax polynomials of :data:`_MINIMAX` (degree 13 and 14 in double, 7 and
    8 in float; their errors below a tenth of an ulp); for |ωT_s| < :data:`SMALL_ANGLE` the
    Taylor polynomials without the reduction (:func:`mhe_qp.codegen.fastmath.small_sin_cos`).
    """
    if not on:
        return {"c_trig": False}
    if float32:
        pio2 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)
        trig_max = 8192.0
    else:
        pio2 = (1.57079632673412561417, 6.07710050650619224932e-11)
        trig_max = 65536.0
    minimax_sin, minimax_cos = _MINIMAX["float" if float32 else "double"]
    small_sin, small_cos = small_sin_cos(float32)
    return {
        "c_trig": True,
        "pio2": [_lit(c) for c in pio2],
        "trig_max": _lit(trig_max),
        "two_over_pi": _lit(2.0 / math.pi),
        "sin_poly": horner(minimax_sin),
        "cos_poly": horner(minimax_cos),
        "small_max": _lit(SMALL_ANGLE),
        "small_sin_poly": small_sin,
        "small_cos_poly": small_cos,
    }


#: sin r = r + r z S(z), cos r = 1 − z (1/2 − z C(z)), z = r², on [−π/4, π/4]: the coefficients
#: of S and C, minimax (fdlibm's __kernel_sin and __kernel_cos in double, Cephes' sinf and
#: cosf in float). Their errors there, against long double: sin 0.035 ulp (relative), cos
#: 0.009 ulp in double; 0.064 and 0.002 ulp in float (the Taylor polynomials of the same
#: error would need two more terms each).
_MINIMAX = {
    "double": (
        (
            -1.66666666666666324348e-01,
            8.33333333332248946124e-03,
            -1.98412698298579493134e-04,
            2.75573137070700676789e-06,
            -2.50507602534068634195e-08,
            1.58969099521155010221e-10,
        ),
        (
            4.16666666666666019037e-02,
            -1.38888888888741095749e-03,
            2.48015872894767294178e-05,
            -2.75573143513906633035e-07,
            2.08757232129817482790e-09,
            -1.13596475577881948265e-11,
        ),
    ),
    "float": (
        (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4),
        (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5),
    ),
}


def runtime_subs(meta: dict, nx: int) -> dict:
    """The template's values where the weights are set at run time (``runtime_weights``).

    ``rt``: the kernels take ``prm`` = (q_0 … q_{nx−1}, r) of the core (``prm_su``, the
    start-up model's, q_ω replaced by ``startup_q_omega``), the restart adds them, the
    low-speed limit is the state's ``w_low``; the texts say so instead of numbers.
    """
    diag = [packed_index(j, j, nx) for j in range(nx)]
    return {
        "rt": True,
        "rt_hysteresis": _lit(meta["trust"]["hysteresis"]),
        "rt_startup_q_omega": _lit(meta["startup_q_omega"]) if meta["startup"] else "",
        "q_text": "set at run time",
        "r_var": "(set at run time)",
        "q_lit": [(k, f"s->prm[{j}]") for j, k in enumerate(diag)],
        "q_lit_su": [(k, f"s->prm_su[{j}]") for j, k in enumerate(diag)] if meta["startup"] else [],
        "trust_w_low": "s->w_low",
        "trust_w_low_hyst": "s->w_low_hyst",
    }


def options_subs(meta: dict, nx: int, *, runtime: bool = False) -> dict:
    """The template's values of the options and the trust signal.

    Start-up model, gate, ψ_f hold, mirror start; ``runtime``: the trust signal's low-speed
    limit set at run time.
    """
    gate_v = meta["gate"]
    return {
        "startup": meta["startup"],
        "startup_q_omega": repr(meta["startup_q_omega"]),
        "startup_text": (
            f"the first {meta['startup']} valid samples after init on the speed random walk, "
            f"q_omega = {meta['startup_q_omega']!r} (rad/s)^2 per step, no torque coupling"
            if meta["startup"]
            else "none"
        ),
        "gate": gate_v is not None,
        "gate2_lit": _lit(gate_v * gate_v) if gate_v is not None else "",
        "gate_max_skips": meta["gate_max_skips"],
        "psi_hold": meta["psi_hold"],
        "mirror_start": meta["mirror_start"],
        "mirror_margin_lit": _lit(meta["mirror_margin"]),
        "mirror_margin": meta["mirror_margin"],
        "psi_hold_scale": _lit(PSI_HOLD_SCALE),
        **trust_subs(meta["trust"], nx, runtime=runtime),
        "trust_hold": str(max(int(meta["psi_hold"]), 2 * int(meta["trust"]["window"]))),
        "gate_text": (
            "none"
            if gate_v is None
            else f"innovation gate {gate_v!r} (Mahalanobis), at most "
            f"{meta['gate_max_skips']} consecutive rejections"
        ),
    }


def model_subs(meta: dict, model, nx: int) -> dict:
    """The template's values of the model: motor, states, inverter, T_s, plausibility limits."""
    m = model.motor
    gate_v = meta["gate"]
    return {
        "R": _lit(m.R),
        "L": _lit(m.L),
        "psi_f": _lit(m.psi_f),
        "J": repr(float(m.J)),
        "flux_state": meta["flux_state"],
        "load_state": meta["load_state"],
        **inverter_subs(model, nx),
        "psi_cross": [str(packed_index(min(4, b), max(4, b), nx)) for b in range(nx) if b != 4],
        "state_text": "["
        + ", ".join(
            ["i_alpha", "i_beta", "theta", "omega"]
            + ["psi_f"] * meta["flux_state"]
            + ["T_L"] * meta["load_state"]
            + ["V_err"] * (getattr(model, "v_err_index", None) is not None)
        )
        + "]",
        "differs": "; ".join(
            text
            for text, on in (
                ("it has no innovation gate", gate_v is None),
                ("it has no psi_f state", not meta["flux_state"]),
                ("it has no load-torque state", not meta["load_state"]),
                ("it has no psi_f hold", meta["flux_state"] and not meta["psi_hold"]),
                ("it has no mirror start", gate_v is not None and not meta["mirror_start"]),
                ("it has no start-up model", not meta["startup"]),
            )
            if on
        ),
        "pole_pairs": str(m.pole_pairs),
        "ts": repr(float(model.ts)),
        "ts_lit": _lit(model.ts),
        "ts_us": f"{model.ts * 1e6:g}",
        "i_max": repr(meta["i_max"]),
        "u_max": repr(meta["u_max"]),
        "i_max_lit": _lit(meta["i_max"]),
        "u_max_lit": _lit(meta["u_max"]),
        "omega_max_lit": _lit(omega_max(m)),
    }
