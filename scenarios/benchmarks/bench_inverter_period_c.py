"""Instructions of the generated per-period inverter model on the Cortex-M4F, per sample.

``python -m mhe_qp.scenarios.benchmarks.bench_inverter_period_c [--steps 400]``

Generates ``<prefix>_inverter.c`` in float (:mod:`mhe_qp.codegen.inverter_period_c`) from a
commissioned inverter file, cross-compiles it with the estimator's flags
(:data:`mhe_qp.codegen.cortex_m.CORTEX_M4F_FLAGS`, strict warnings) behind a small wrapper
with the estimator's entry points, and counts the instructions of each call in unicorn's
Cortex-M4 (:class:`mhe_qp.codegen.cortex_m.CortexM4`) over a stream of a rotating current
vector (duties from a rotating voltage at V_dc = 300 V). Prints the median and the largest
count, and the ratio to the default speed-state MHE's step at N = 2 as ``mhe-qp bench-c
--target cortex-m4f --formulations nonlinear --horizons 2`` counts it
(:data:`mhe_qp.codegen.cortex_m.MEASURED_M4F`). Needs ``arm-none-eabi-gcc`` and unicorn.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from mhe_qp.codegen.cortex_m import MEASURED_M4F, CortexM4, cross_compile
from mhe_qp.codegen.inverter_period_c import write_inverter_c
from mhe_qp.model.inverter import InverterParams

__all__ = ["main"]

#: A commissioned file (an IGBT stage at 300 V, as the switching battery's fits give).
INVERTER = InverterParams(
    period_dead_time=2.1e-6,
    period_c_node=1.8e-9,
    period_v_drop=0.9,
    period_r=0.03,
    period_inductance=4e-3,
    i_offset=(0.03, -0.02, 0.01),
)

_WRAPPER = """\
#include "bench_inverter.h"
static bench_inverter_state S;
int bench_state_size(void) { return (int)sizeof S; }
void bench_init(void *st, float th, float w) { (void)st; (void)th; (void)w;
    bench_inverter_reset(&S); }
int bench_step(void *st, const float *i_ab, const float *u, float *out)
{
    const float vdc = 300.0f, k = 1.0f / 300.0f;
    float d[3], uo[2], io[2];
    (void)st;
    d[0] = 0.5f + u[0] * k;
    d[1] = 0.5f + (-0.5f * u[0] + 0.8660254f * u[1]) * k;
    d[2] = 0.5f + (-0.5f * u[0] - 0.8660254f * u[1]) * k;
    bench_inverter_apply(&S, d, vdc, i_ab, uo, io);
    out[0] = uo[0];
    return 0;
}
"""


def count(steps: int = 400) -> np.ndarray:
    """Instructions of each of ``steps`` calls (wrapper included)."""
    with tempfile.TemporaryDirectory(prefix="mheq-inv-m4-") as tmp:
        out = Path(tmp)
        write_inverter_c(out, INVERTER, "bench", ts=1e-4, reals="float")
        (out / "bench_wrap.c").write_text(_WRAPPER)
        build = cross_compile(out, ("bench_inverter.c", "bench_wrap.c"), "bench")
        m4 = CortexM4(build, "bench")
        m4.reset()
        k = np.arange(steps)
        ph = 2 * np.pi * 0.004 * k
        i_ab = np.column_stack([1.5 * np.cos(ph + 0.3), 1.5 * np.sin(ph + 0.3)])
        u = np.column_stack([100.0 * np.cos(ph), 100.0 * np.sin(ph)])
        _, _, ins = m4.run(i_ab, u)
    return ins


def main(argv: list[str] | None = None) -> None:
    """Print the counts (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400, help="calls counted (default 400)")
    a = ap.parse_args(argv)
    ins = count(a.steps)
    step = MEASURED_M4F["nonlinear"][2]
    med = float(np.median(ins[1:]))
    print(f"per-period inverter model, float, Cortex-M4F: median {med:.0f} instructions per call, ")
    print(f"max {int(ins.max())} (first call {int(ins[0])}), over {a.steps} calls")
    print(f"default speed-state MHE step at N = 2 (MEASURED_M4F): {step}; ratio {med / step:.1%}")


if __name__ == "__main__":
    main()
