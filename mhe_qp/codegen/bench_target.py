"""``mhe-qp bench-c --target cortex-m4f``: the float estimator on an emulated Cortex-M4F."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from mhe_qp.codegen.bench_tools import (
    generate_any,
    model_stream,
    speed_options_of,
    work_directory,
)
from mhe_qp.codegen.binding import make_c_estimator
from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.formulation import QpFormulation

__all__ = ["run_target_bench"]


def _target_row(
    form,
    fname: str,
    N: int,
    target: str,
    steps: int,
    rpm: float,
    work: Path,
    say: Callable[[str], None],
) -> dict:
    """One formulation × horizon on the emulated target against the host's double build."""
    from mhe_qp.codegen import cortex_m

    opts = speed_options_of(form)
    opts = None if opts is None else opts.for_model(form)[0]
    phase = max(opts.mirror_start, opts.startup) if opts is not None else 0
    if phase and steps <= phase + N + 1:
        raise InvalidParameterError(
            f"steps = {steps} ends inside the speed-state MHE's start-up phases "
            f"({phase} samples, nonlinear.mirror_start_s and startup_s) and window "
            f"fill: give more than {phase + N + 1} steps, or --set "
            "nonlinear.mirror_start_s=0 --set nonlinear.startup_s=0"
        )
    i_ab, u_prev, _ = model_stream(form.motor, rpm, steps, ts=form.ts, seed=1)
    say(f"{target}: cross-compiling and emulating {fname} N = {N}")
    pfx = "m4"
    gen = generate_any(form, work / f"{fname}_N{N}", pfx, True)
    xb = cortex_m.cross_compile(gen.out_dir, gen.sources, pfx)
    emu = cortex_m.CortexM4(xb, pfx)
    emu.reset(0.0, 0.0)
    th, st, ins = emu.run(i_ab, u_prev)
    host = make_c_estimator(form, float32=False, cache=work / "cache", speed=speed_options_of(form))
    th_d, _, st_d = host.run(i_ab, u_prev)
    ok = (st == 0) & (st_d == 0)
    steady = (st == 0) & (np.arange(st.size) >= phase)
    dev = np.abs(np.angle(np.exp(1j * (th - th_d))))[ok]
    # also over the stream's second half: the estimator started at θ = ω = 0
    # against a rotor at speed, and a start-up transient can part the two
    late = np.abs(np.angle(np.exp(1j * (th - th_d))))[steps // 2 :][ok[steps // 2 :]]
    return {
        "target": target,
        "formulation": fname,
        "horizon": int(N),
        "real": "float",
        "instructions_per_step": float(ins[steady].mean()),
        "instructions_max": int(ins.max()),
        "text_bytes": xb.text_bytes,
        "linked_text_bytes": xb.linked_text_bytes,
        "state_bytes": int(emu.state_bytes),
        "max_abs_diff_deg": float(np.degrees(dev.max())) if dev.size else None,
        "second_half_max_abs_diff_deg": (float(np.degrees(late.max())) if late.size else None),
        "steps": int(steps),
        "solver": gen.solver,
    }


def run_target_bench(
    build: Callable[[str, int], QpFormulation],
    formulations: Sequence[str],
    horizons: Sequence[int],
    *,
    target: str = "cortex-m4f",
    steps: int = 2000,
    rpm: float = 1000.0,
    work_dir: Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Run the float estimator on an emulated Cortex-M4F (:mod:`mhe_qp.codegen.cortex_m`).

    Each formulation × horizon is generated in float, cross-compiled, run on a
    ``steps``-sample :func:`model_stream` in the emulator, and compared with the host's
    double build on the same stream.

    Returns
    -------
    dict
        ``{"rows": [{"target", "formulation", "horizon", "real", "instructions_per_step",
        "instructions_max", "text_bytes", "linked_text_bytes", "state_bytes",
        "max_abs_diff_deg", "second_half_max_abs_diff_deg", "steps"}], "method": ...}``;
        ``instructions_per_step`` is the mean over the steps with a full window (status 0)
        after the speed-state MHE's start-up phases (``mirror_start``, twice as dear, and
        ``startup``, on the start-up model's kernels; their steps are in
        ``instructions_max``, the largest over the stream);
        ``max_abs_diff_deg`` the largest |θ_float − θ_double| (electrical °) over the stream,
        ``second_half_…`` the same over its second half (after the start-up transient).

    Raises
    ------
    InvalidParameterError
        On an unknown target or too few steps.
    TargetUnavailableError
        Without the cross compiler or the emulator.
    """
    from mhe_qp.codegen import cortex_m

    if target != "cortex-m4f":
        raise InvalidParameterError(f"target must be 'host' or 'cortex-m4f', got {target!r}")
    if steps < 50:
        raise InvalidParameterError(f"steps must be >= 50, got {steps}")
    missing = cortex_m.target_available()
    if missing:
        raise cortex_m.TargetUnavailableError(missing)
    say = progress or (lambda _msg: None)
    with work_directory(work_dir, "mhe-m4-") as work:
        rows = []
        for fname in formulations:
            for N in horizons:
                form = build(fname, N)
                rows.append(_target_row(form, fname, N, target, steps, rpm, work, say))
        return {
            "rows": rows,
            "target": target,
            "flags": list(cortex_m.CORTEX_M4F_FLAGS),
            "method": "unicorn Cortex-M4 code hook: instructions executed per <prefix>_step "
            "call, libm (newlib) included; mean over the steps with a full window",
            "stream": {"rpm": rpm, "samples": steps, "model": "exact ZOH + noise"},
        }
