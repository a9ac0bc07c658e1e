"""The peer in ``mhe-qp bench-c``: OSQP's embedded C timed on the windows the estimator solved."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mhe_qp.codegen.bench_harness import OSQP_HARNESS
from mhe_qp.codegen.bench_tools import compile_or_raise, run_json
from mhe_qp.codegen.binding import find_compiler
from mhe_qp.estimators.formulation import QpFormulation
from mhe_qp.qp import Qp

if TYPE_CHECKING:
    from mhe_qp.codegen.bench import BenchConfig

__all__ = ["WINDOWS_FIRST", "WINDOWS_STOP", "bench_windows", "osqp_bench"]

#: The windows of the peer solvers are those of the stream's samples ``WINDOWS_FIRST`` …
#: ``WINDOWS_STOP − 1`` (:func:`mhe_qp.codegen.bench_tools.model_stream`).
WINDOWS_FIRST, WINDOWS_STOP = 1000, 3000


def bench_windows(
    form: QpFormulation, i_ab: np.ndarray, u_prev: np.ndarray
) -> list[tuple[int, Qp, np.ndarray]]:
    """The windows the peer solvers are timed on: the Python estimator's QPs on the stream.

    The estimator (``kkt-ldl``, reset to θ = ω = 0) runs over samples 0 … ``WINDOWS_STOP − 1``;
    every solved window from sample ``WINDOWS_FIRST`` on is kept.

    Returns
    -------
    list of (int, Qp, ndarray)
        Sample index k, the window's QP and its ``kkt-ldl`` solution z.
    """
    from mhe_qp.estimators.mhe import MheEstimator

    est = MheEstimator(form, "kkt-ldl")
    out = []
    for k in range(min(WINDOWS_STOP, len(i_ab))):
        _, _, st = est.step(i_ab[k], u_prev[k])
        if st == 0 and k >= WINDOWS_FIRST:
            sol = est.last_solution
            out.append((k, sol.qp, np.array(sol.x, dtype=float)))
    return out


def osqp_bench(
    form: QpFormulation, i_ab: np.ndarray, u_prev: np.ndarray, cfg: BenchConfig, work: Path
) -> dict:
    """Generate, build and time OSQP's embedded C on the windows the estimator solved."""
    import osqp

    windows = bench_windows(form, i_ab, u_prev)
    first = windows[0][1]
    qs = [qp.q for _, qp, _ in windows]
    ls = [qp.l for _, qp, _ in windows]
    d = work / f"osqp_N{form.horizon}"
    solver = osqp.OSQP()
    solver.setup(
        first.P.scipy,
        first.q,
        first.A.scipy,
        first.l,
        first.u,
        verbose=False,
        eps_abs=cfg.osqp_eps,
        eps_rel=cfg.osqp_eps,
        polishing=False,
        warm_starting=True,
    )
    solver.codegen(str(d), parameters="vectors", prefix="bq_", force_rewrite=True, compile=False)
    data = np.hstack([np.array(qs), np.array(ls)]).astype(np.float64)
    (d / "windows.bin").write_bytes(data.tobytes())
    (d / "bench_osqp.c").write_text(OSQP_HARNESS)
    _compile_harness(d)
    n_z, m = first.n, first.m
    res = run_json(["./bench_osqp", str(cfg.osqp_calls), "windows.bin", str(n_z), str(m)], d)
    res["instructions"] = None
    if cfg.callgrind_steps > 0 and shutil.which("valgrind"):
        res["instructions"] = _instructions_per_solve(d, n_z, m)
    res["eps"] = cfg.osqp_eps
    res["windows"] = len(qs)
    return res


def _compile_harness(d: Path) -> None:
    """Build ``bench_osqp`` in ``d`` from the harness and OSQP's generated sources (-O3)."""
    srcs = sorted(str(p) for p in (d / "src").glob("*.c"))
    cc = find_compiler()
    compile_or_raise(
        [
            cc,
            "-O3",
            "-Iinc/public",
            "-Iinc/private",
            "-I.",
            "bench_osqp.c",
            "bq_workspace.c",
            *srcs,
            "-lm",
            "-o",
            "bench_osqp",
        ],
        d,
    )


def _instructions_per_solve(d: Path, n_z: int, m: int) -> float | None:
    """Instructions per call of ``osqp_update_data_vec`` + ``osqp_solve`` (callgrind, 2000 calls).

    None when callgrind writes no profile.
    """
    out = d / "cg.out"
    subprocess.run(
        [
            "valgrind",
            "--tool=callgrind",
            "--toggle-collect=osqp_solve",
            "--toggle-collect=osqp_update_data_vec",
            f"--callgrind-out-file={out}",
            "./bench_osqp",
            "2000",
            "windows.bin",
            str(n_z),
            str(m),
        ],
        cwd=d,
        capture_output=True,
        check=False,
    )
    if not out.exists():
        return None
    mm = re.search(r"^(?:summary|totals):\s*(\d+)", out.read_text(), re.M)
    return int(mm.group(1)) / 2000 if mm else None
