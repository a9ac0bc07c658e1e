"""Generated C of the active-flux EKF: agreement with the Python and instructions per step.

Run: ``python -m scenarios.benchmarks.salient_codegen`` (``--steps``: callgrind steps,
default 20,000).

Agreement: the C package (:mod:`mhe_qp.codegen.salient_ekf`, compiled with the binding's
flags ``-std=c99 -O2 -fPIC -ffp-contract=off``) and the Python estimator the factory builds
(four :class:`~mhe_qp.estimators.ekf_salient.EkfSalient` copies in a
:class:`~mhe_qp.estimators.multistart.MultiStart`) on the same salient MTPA log (L_q/L_d = 2.5,
600 → 1500 rpm, load 0.5 → 3 N·m, the rotor at 2 rad, 0.3 s at 10 kHz): the largest |θ̂_C − θ̂_py|
(rad) over the whole log and after 0.06 s (once the start is chosen), for double and float.

Instructions: ``<prefix>_step`` under ``valgrind --tool=callgrind`` (inclusive of libm) with the
harness of ``mhe-qp bench-c`` (:data:`mhe_qp.codegen.bench_harness.HOST_HARNESS`, ``-O3
-ffp-contract=off``; the difference of a 2·steps and a steps run, over steps, after 1,000
warm-up steps, so after the choice of the start). The surface rows are the speed-state packages
``mhe-qp bench-c`` measures on the paper's motor: the EKF (N = 0, no ψ_f or load state,
Q = diag(3e-4, 3e-4, 1e-8, 5), no gate: the EKF's model and update in the speed-state MHE's
code) and the default speed-state MHE at N = 2 (ψ_f and load states, gate, mirror start).
The HFI tracker's row (:mod:`mhe_qp.codegen.salient_hfi`, ``<prefix>_step`` only) is counted on
a standstill log with 20 V injection under 3 N·m.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np

from mhe_qp.codegen.bench_harness import HOST_HARNESS
from mhe_qp.codegen.bench_tools import (
    callgrind_per_step,
    compile_or_raise,
    generate_any,
    model_stream,
)
from mhe_qp.codegen.binding import find_compiler
from mhe_qp.codegen.salient_binding import make_salient_c_estimator
from mhe_qp.codegen.salient_ekf import generate_salient_c
from mhe_qp.codegen.salient_hfi import generate_hfi_c
from mhe_qp.drive.salient_drive import SalientCase, simulate_salient
from mhe_qp.estimators.config import EstimatorConfig
from mhe_qp.estimators.ekf_salient import EkfSalient
from mhe_qp.estimators.factory import nonlinear_model_options, speed_options
from mhe_qp.estimators.multistart import MultiStart
from mhe_qp.model.motor import MotorParams

#: The log's motor (L_q/L_d = 2.5).
IPM = MotorParams(
    R=0.5, L=3.5e-3, L_d=2e-3, L_q=5e-3, psi_f=0.08, pole_pairs=3, J=5e-4, rated_rpm=3000.0
)
TS = 1e-4
CFLAGS = ("-std=c99", "-O3", "-ffp-contract=off")


def salient_log(duration: float = 0.3, seed: int = 3) -> tuple[np.ndarray, np.ndarray, dict]:
    """(i_k, u_{k−1}, the log): the MTPA run of the module docstring."""
    case = SalientCase(
        IPM,
        duration=duration,
        speed_rpm=((0.0, 600.0), (0.1, 1500.0)),
        load_nm=((0.0, 0.5), (0.05, 3.0)),
        seed=seed,
        theta0=2.0,
    )
    r = simulate_salient(case)
    i_ab = np.column_stack([r["i_alpha"], r["i_beta"]])
    u = np.column_stack([r["u_alpha"], r["u_beta"]])
    return i_ab, np.vstack([np.zeros((1, 2)), u[:-1]]), r


def python_estimate(i_ab: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
    """θ̂ (rad) of the estimator the factory builds, sample by sample."""
    est = MultiStart(lambda: EkfSalient(IPM, TS), samples=500, skip=100)
    est.reset(0.0, 0.0)
    return np.array([est.step(i_ab[k], u_prev[k])[0] for k in range(len(i_ab))])


def agreement(cache: Path) -> dict[str, tuple[float, float]]:
    """Per arithmetic: (max |θ̂_C − θ̂_py| rad over the log, the same after 0.06 s)."""
    i_ab, u_prev, _ = salient_log()
    th_py = python_estimate(i_ab, u_prev)
    out = {}
    for real in ("double", "float"):
        est = make_salient_c_estimator(IPM, TS, float32=real == "float", cache=cache)
        th = est.run(i_ab, u_prev)[0]
        d = np.abs(np.angle(np.exp(1j * (th - th_py))))
        out[real] = (float(d.max()), float(d[round(0.06 / TS) :].max()))
    return out


def _count(gen, stream: Path, steps: int) -> float | None:
    (gen.out_dir / "harness.c").write_text(HOST_HARNESS.replace("PFX", gen.prefix))
    compile_or_raise(
        [find_compiler(), *CFLAGS, "harness.c", *gen.sources, "-lm", "-o", "harness"],
        gen.out_dir,
    )
    exe = gen.out_dir / "harness"
    return callgrind_per_step(exe, stream, steps, f"{gen.prefix}_step", gen.out_dir)


def _surface_model(horizon: int, **update):
    """The speed-state model bench-c builds with ``--set nonlinear.KEY=VALUE`` of ``update``."""
    from mhe_qp.formulations import get_builder

    nl = EstimatorConfig().nonlinear.model_copy(update=update)
    model = get_builder("nonlinear")(horizon, **nonlinear_model_options(nl))
    model.c_options = speed_options(nl, model.ts)
    return model


def instructions(work: Path, steps: int) -> dict[str, float | None]:
    """Instructions per step of each package (None without valgrind)."""
    i_ab, u_prev, _ = salient_log()
    sal_stream = work / "salient.bin"
    sal_stream.write_bytes(np.hstack([i_ab, u_prev]).astype(np.float64).tobytes())
    si, su, _ = model_stream(MotorParams(), 1000.0, 20_000, seed=1)
    surf_stream = work / "surface.bin"
    surf_stream.write_bytes(np.hstack([si, su]).astype(np.float64).tobytes())
    rows: dict[str, float | None] = {}
    for real in ("double", "float"):
        gen = generate_salient_c(IPM, TS, work / f"salient_{real}", float32=real == "float")
        rows[f"active-flux EKF (salient) {real}"] = _count(gen, sal_stream, steps)
    r = simulate_salient(
        SalientCase(IPM, duration=0.3, speed_rpm=((0.0, 0.0),), load_nm=((0.0, 3.0),),
                    injection_v=20.0, theta0=0.7, seed=2)
    )  # fmt: skip
    u = np.column_stack([r["u_alpha"], r["u_beta"]])
    inj = np.column_stack([r["i_alpha"], r["i_beta"], np.vstack([np.zeros((1, 2)), u[:-1]])])
    inj_stream = work / "injection.bin"
    inj_stream.write_bytes(inj.astype(np.float64).tobytes())
    for real in ("double", "float"):
        gen = generate_hfi_c(IPM, TS, work / f"hfi_{real}", float32=real == "float")
        rows[f"HFI tracker (salient) {real}"] = _count(gen, inj_stream, steps)
    ekf = _surface_model(
        0, flux_state=False, load_state=False, q_diag=(3e-4, 3e-4, 1e-8, 5.0), gate=0.0
    )
    for name, model in (("EKF (surface, N = 0)", ekf), ("MHE (surface, N = 2)", _surface_model(2))):
        for real in ("double", "float"):
            gen = generate_any(model, work / f"{name[:3]}_{real}", "b", real == "float")
            rows[f"{name} {real}"] = _count(gen, surf_stream, steps)
    return rows


def main(argv: list[str] | None = None) -> None:
    """Print the agreement and the instruction counts."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=20_000, help="callgrind steps (default 20000)")
    args = p.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="salient-codegen-"))
    try:
        for real, (whole, settled) in agreement(work / "cache").items():
            print(
                f"C vs Python, {real}: max |dtheta| {whole:.3g} rad over the log, "
                f"{settled:.3g} rad after 0.06 s"
            )
        rows = instructions(work, args.steps)
        for name, ins in rows.items():
            print(f"{name:38s} {'n/a (no valgrind)' if ins is None else f'{ins:,.0f}'} instr/step")
        for real in ("double", "float"):
            sal, ekf = (
                rows[f"active-flux EKF (salient) {real}"],
                rows[f"EKF (surface, N = 0) {real}"],
            )
            mhe = rows[f"MHE (surface, N = 2) {real}"]
            if sal and ekf and mhe:
                print(
                    f"{real}: salient EKF / surface EKF = {sal / ekf:.2f}, "
                    f"/ surface MHE N = 2 = {sal / mhe:.2f}"
                )
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
