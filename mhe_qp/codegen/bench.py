"""``mhe-qp bench-c``: time the generated C estimator and OSQP's generated C on the same windows.

For each formulation × horizon × arithmetic the estimator is generated, compiled with
``-O3`` together with a small C harness, and ``<prefix>_step`` is timed call by call with
``clock_gettime(CLOCK_MONOTONIC)`` over a long stream (median, p99 and mean ns, with the
median cost of an empty timer pair subtracted). Instructions per step come from
``valgrind --tool=callgrind --toggle-collect=<prefix>_step`` (inclusive of libm) when
valgrind exists. OSQP's embedded code generation (``OSQP.codegen(parameters="vectors")``)
of the ``fullspace`` window QP is timed in the same run, each call an
``osqp_update_data_vec`` of q, l, u followed by ``osqp_solve``, warm-started. The float
build's angle is compared with the double build's over a 10⁶-step stream.

The stream is the estimator's own model at constant speed (exact ZOH, so it is generated
with a first-order filter in numpy, 10⁶ samples in milliseconds), a random voltage
excitation and current noise, as :func:`mhe_qp.drive.openloop.simulate_open_loop`.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mhe_qp.codegen.bench_harness import HOST_HARNESS
from mhe_qp.codegen.bench_osqp import WINDOWS_FIRST, WINDOWS_STOP, bench_windows, osqp_bench
from mhe_qp.codegen.bench_target import run_target_bench
from mhe_qp.codegen.bench_tools import (
    callgrind_per_step,
    compile_or_raise,
    cpu_mhz,
    generate_any,
    model_stream,
    run_json,
    speed_options_of,
    work_directory,
)
from mhe_qp.codegen.binding import find_compiler, make_c_estimator
from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.formulation import QpFormulation
from mhe_qp.model.motor import MotorParams

__all__ = [
    "PAPER_TABLE1",
    "STREAM_SAMPLES",
    "STREAM_SEED",
    "WINDOWS_FIRST",
    "WINDOWS_STOP",
    "BenchConfig",
    "BenchRow",
    "bench_windows",
    "growth_per_stage",
    "model_stream",
    "plot_bench",
    "run_bench",
    "run_target_bench",
    "speed_options_of",
]

#: The paper's Table 1 (dSPACE DS1104, 250 MHz): horizon → (µs, cycles).
PAPER_TABLE1 = {1: (12.4, 3100), 2: (34.8, 8700)}

#: Length and seed of the timed stream (:func:`model_stream`); the windows of the peer
#: solvers are those of its samples ``WINDOWS_FIRST`` … ``WINDOWS_STOP − 1``.
STREAM_SAMPLES = 200_000
STREAM_SEED = 1


@dataclass(frozen=True)
class BenchConfig:
    """Options of :func:`run_bench`.

    Parameters
    ----------
    horizons : sequence of int
        Horizons N.
    formulations : sequence of str
        Formulation names (``condensed``, ``fullspace``, ``paper``, ``nonlinear`` — the
        speed-state MHE).
    reals : sequence of str
        ``"double"`` and/or ``"float"``.
    calls : int
        Timed ``mhe_step`` calls per build (≥ 10⁶ for the report).
    callgrind_steps : int
        Steps run under callgrind (0 skips it).
    osqp_calls : int
        Timed OSQP update+solve calls per horizon (0 skips OSQP).
    osqp_eps : float
        OSQP eps_abs = eps_rel.
    float_check_steps : int
        Length of the float-vs-double stream (0 skips it).
    rpm : float
        Speed of the stream (mechanical rpm).
    cflags : tuple of str
        Compiler flags of the timed builds.
    """

    horizons: Sequence[int] = (1, 2, 5, 10, 20)
    formulations: Sequence[str] = ("condensed", "fullspace")
    reals: Sequence[str] = ("double", "float")
    calls: int = 1_000_000
    callgrind_steps: int = 20_000
    osqp_calls: int = 20_000
    osqp_eps: float = 1e-6
    float_check_steps: int = 1_000_000
    rpm: float = 1000.0
    cflags: tuple[str, ...] = ("-std=c99", "-O3", "-ffp-contract=off")


@dataclass
class BenchRow:
    """One formulation × horizon × arithmetic."""

    formulation: str
    horizon: int
    real: str
    median_ns: float
    p99_ns: float
    mean_ns: float
    instructions: float | None
    cycles: float | None
    bad_steps: int
    osqp: dict | None = None
    float_dev_deg: float | None = None
    extra: dict = field(default_factory=dict)


def _time_build(
    form: QpFormulation,
    fname: str,
    N: int,
    real: str,
    cfg: BenchConfig,
    work: Path,
    stream: Path,
    cc: str,
) -> BenchRow:
    """Generate, compile and time one formulation × horizon × arithmetic on the stream file."""
    pfx = "b"
    gen = generate_any(form, work / f"{fname}_N{N}_{real}", pfx, real == "float")
    (gen.out_dir / "harness.c").write_text(HOST_HARNESS.replace("PFX", pfx))
    compile_or_raise(
        [cc, *cfg.cflags, "harness.c", *gen.sources, "-lm", "-o", "harness"],
        gen.out_dir,
    )
    exe = gen.out_dir / "harness"
    t = run_json([str(exe), "time", str(cfg.calls), str(stream)], gen.out_dir)
    ins = callgrind_per_step(exe, stream, cfg.callgrind_steps, f"{pfx}_step", gen.out_dir)
    mhz = cpu_mhz()
    return BenchRow(
        fname,
        N,
        real,
        t["median_ns"],
        t["p99_ns"],
        t["mean_ns"],
        ins,
        t["median_ns"] * mhz * 1e-3 if mhz else None,
        int(t["bad"]),
        extra={"timer_ns": t["timer_ns"], "solver": gen.solver},
    )


def _float_check(
    forms: dict[tuple[str, int], QpFormulation],
    rows: list[BenchRow],
    motor: MotorParams,
    cfg: BenchConfig,
    cache: Path,
    say: Callable[[str], None],
) -> None:
    """The float build's largest angle deviation from the double one, into each row (°)."""
    fi, fu, _ = model_stream(motor, cfg.rpm, cfg.float_check_steps, seed=2)
    for (fname, N), form in forms.items():
        say(f"float vs double over {cfg.float_check_steps} steps, {fname} N = {N}")
        th = {}
        for real in ("double", "float"):
            est = make_c_estimator(
                form, float32=real == "float", cache=cache, speed=speed_options_of(form)
            )
            th[real] = est.run(fi, fu)[0]
        dev = np.abs(np.angle(np.exp(1j * (th["float"] - th["double"]))))[N + 1 :]
        for row in rows:
            if row.formulation == fname and row.horizon == N:
                row.float_dev_deg = float(np.degrees(dev.max()))
                # without the start-up from θ0 = ω0 = 0, where the estimate itself
                # is off (the speed-state MHE's first ~100 samples)
                row.extra["float_dev_deg_settled"] = float(np.degrees(dev[1000:].max()))


def run_bench(
    build: Callable[[str, int], QpFormulation],
    cfg: BenchConfig,
    *,
    work_dir: Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Run the benchmark.

    Parameters
    ----------
    build : callable
        ``build(formulation_name, horizon) -> QpFormulation`` (the composition root
        resolves names; defaults are the estimator's).
    cfg : BenchConfig
        What to run.
    work_dir : Path, optional
        Where to build (default: a temporary directory, removed afterwards).
    progress : callable, optional
        Called with a short message before each build.

    Returns
    -------
    dict
        ``{"rows": [...], "cpu_mhz": ..., "valgrind": bool, "paper_table1": ..., "config": ...}``.

    Raises
    ------
    InvalidParameterError
        On an unknown arithmetic or too few calls.
    CompileError
        If a build fails.
    """
    for r in cfg.reals:
        if r not in ("double", "float"):
            raise InvalidParameterError(f"arithmetic must be 'double' or 'float', got {r!r}")
    if cfg.calls < 1000:
        raise InvalidParameterError(f"calls must be >= 1000, got {cfg.calls}")
    say = progress or (lambda _msg: None)
    with work_directory(work_dir, "mhe-bench-") as work:
        motor = MotorParams()
        forms = {(f, N): build(f, N) for f in cfg.formulations for N in cfg.horizons}
        any_form = next(iter(forms.values()))
        n_stream = STREAM_SAMPLES
        i_ab, u_prev, _ = model_stream(motor, cfg.rpm, n_stream, ts=any_form.ts, seed=STREAM_SEED)
        stream = work / "stream.bin"
        stream.write_bytes(np.hstack([i_ab, u_prev]).astype(np.float64).tobytes())
        cc = find_compiler()
        rows: list[BenchRow] = []
        for (fname, N), form in forms.items():
            for real in cfg.reals:
                say(f"building and timing {fname}_N{N}_{real}")
                rows.append(_time_build(form, fname, N, real, cfg, work, stream, cc))
        osqp_res: dict[int, dict] = {}
        if cfg.osqp_calls > 0:
            for N in cfg.horizons:
                say(f"OSQP embedded codegen, fullspace N = {N}")
                form = forms.get(("fullspace", N)) or build("fullspace", N)
                osqp_res[N] = osqp_bench(form, i_ab, u_prev, cfg, work)
            for row in rows:
                row.osqp = osqp_res.get(row.horizon)
        if cfg.float_check_steps > 0 and "float" in cfg.reals:
            _float_check(forms, rows, motor, cfg, work / "cache", say)
        return {
            "rows": [r.__dict__ for r in rows],
            "cpu_mhz": cpu_mhz(),
            "valgrind": shutil.which("valgrind") is not None,
            "paper_table1": {str(k): {"us": v[0], "cycles": v[1]} for k, v in PAPER_TABLE1.items()},
            "config": {k: list(v) if isinstance(v, tuple) else v for k, v in cfg.__dict__.items()},
            "compiler": cc,
            "stream": {"rpm": cfg.rpm, "samples": n_stream, "model": "exact ZOH + noise"},
            "timing": "per-call clock_gettime(CLOCK_MONOTONIC), median timer pair subtracted",
            "os": os.uname().sysname,
        }


def growth_per_stage(rows: list[dict], key: str) -> dict[str, dict[str, float | None]]:
    """Least-squares slope of ``key`` against N per formulation and arithmetic.

    Returns
    -------
    dict
        ``{"<formulation> <real>": {"per_stage": slope, "at_N0": intercept}}`` (None with
        fewer than two horizons or a missing value).
    """
    groups: dict[str, list[tuple[int, float]]] = {}
    for r in rows:
        v = r.get(key)
        groups.setdefault(f"{r['formulation']} {r['real']}", [])
        if v is not None:
            groups[f"{r['formulation']} {r['real']}"].append((int(r["horizon"]), float(v)))
    out: dict[str, dict[str, float | None]] = {}
    for name, pts in groups.items():
        if len({n for n, _ in pts}) < 2:
            out[name] = {"per_stage": None, "at_N0": None}
            continue
        n, v = np.array(pts).T
        slope, icpt = np.polyfit(n, v, 1)
        out[name] = {"per_stage": float(slope), "at_N0": float(icpt)}
    return out


def plot_bench(result: dict, path: Path) -> Path:
    """PNG of median ns and instructions per step against N, one line per formulation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, key, label in (
        (axes[0], "median_ns", "median ns per mhe_step"),
        (axes[1], "instructions", "instructions per mhe_step (callgrind)"),
    ):
        names = sorted({(r["formulation"], r["real"]) for r in rows})
        for f, real in names:
            pts = sorted(
                (r["horizon"], r[key])
                for r in rows
                if r["formulation"] == f and r["real"] == real and r.get(key) is not None
            )
            if pts:
                n, v = zip(*pts, strict=True)
                ax.plot(n, v, "o-" if real == "double" else "s--", label=f"{f} ({real})")
        ax.set_xlabel("horizon N")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("generated C estimator, host " + (result.get("compiler") or ""))
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
