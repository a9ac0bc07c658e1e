"""Instructions per step of the speed-state MHE's C: weights compiled in vs set at run time.

    python -m scenarios.benchmarks.tune_runtime_count [--steps 20000] [--calls 200000]

The default speed-state MHE (the default configuration's ``[nonlinear]``, T_s = 100 µs) is
generated twice, as the deployed package (Q and r compiled in as constants) and as the
run-time weights build that ``tune`` uses (``runtime_weights``, Q and r set by
``<prefix>_set_weights`` after ``<prefix>_init``), each in double and float. Each is compiled
with ``mhe-qp bench-c``'s harness and flags (``-O3 -ffp-contract=off``) and run on bench-c's
stream (the estimator's model at 1000 rpm, seed 1): instructions per ``<prefix>_step``
(callgrind, as bench-c counts them; needs valgrind) and the median ns of a step. Both forms
give the same estimates; the printed check (the sum of θ̂ over the counted steps) shows it.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from mhe_qp.codegen.bench import STREAM_SAMPLES, STREAM_SEED, BenchConfig
from mhe_qp.codegen.bench_harness import HOST_HARNESS
from mhe_qp.codegen.bench_tools import (
    callgrind_per_step,
    compile_or_raise,
    model_stream,
    run_json,
)
from mhe_qp.codegen.build import find_compiler
from mhe_qp.codegen.speed_mhe import generate_speed_c
from mhe_qp.estimators.config import EstimatorConfig
from mhe_qp.estimators.factory import nonlinear_model_options, speed_options
from mhe_qp.estimators.registry import formulation_info
from mhe_qp.estimators.trust import speed_trust_settings

PFX = "b"


def _harness(runtime: bool, model, gate: float | None) -> str:
    """bench-c's harness; the run-time build's weights set after init (the model's own)."""
    if not runtime:
        return HOST_HARNESS.replace("PFX", PFX)
    q = ", ".join(f"{float(v)!r}" for v in model.q_diag)
    w_low = speed_trust_settings(model, gate).omega_low
    call = (
        f"PFX_init(&s, 0, 0);\n    {{ static const PFX_real q[] = {{ {q} }};\n"
        f"      PFX_set_weights(&s, q, (PFX_real){float(model.r_var)!r}, "
        f"(PFX_real){float(w_low)!r}); }}"
    )
    return HOST_HARNESS.replace("PFX_init(&s, 0, 0);", call).replace("PFX", PFX)


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20_000, help="steps under callgrind")
    ap.add_argument("--calls", type=int, default=200_000, help="timed steps")
    a = ap.parse_args(argv)
    c = EstimatorConfig().resolved()
    ts = c.resolved_ts(1e-4)
    info = formulation_info(c.mhe.formulation)
    model = info.build(c.mhe.horizon, motor=c.motor, ts=ts, discretisation=c.discretisation,
                       **nonlinear_model_options(c.nonlinear))  # fmt: skip
    opts = speed_options(c.nonlinear, ts)
    cflags = BenchConfig().cflags
    cc = find_compiler()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        i_ab, u_prev, _ = model_stream(c.motor, 1000.0, STREAM_SAMPLES, ts=ts, seed=STREAM_SEED)
        stream = work / "stream.bin"
        stream.write_bytes(np.hstack([i_ab, u_prev]).astype(np.float64).tobytes())
        print(f"{'build':<28} {'instructions/step':>18} {'median ns':>10} {'check':>12}")
        for real in ("double", "float"):
            for runtime in (False, True):
                name = f"{'run-time' if runtime else 'compiled-in'} weights, {real}"
                out = work / name.replace(" ", "_").replace(",", "")
                gen = generate_speed_c(model, out, prefix=PFX, float32=real == "float",
                                       options=opts, runtime_weights=runtime)  # fmt: skip
                (out / "harness.c").write_text(_harness(runtime, model, opts.gate))
                compile_or_raise(
                    [cc, *cflags, "harness.c", *gen.sources, "-lm", "-o", "harness"], out
                )
                exe = out / "harness"
                t = run_json([str(exe), "time", str(a.calls), str(stream)], out)
                ins = callgrind_per_step(exe, stream, a.steps, f"{PFX}_step", out)
                shown = "n/a (no valgrind)" if ins is None else f"{ins:.0f}"
                print(f"{name:<28} {shown:>18} {t['median_ns']:10.1f} {t['check']:12.6g}")


if __name__ == "__main__":
    main()
