"""Shared steps of the C benchmarks: generate any formulation, compile, run, count instructions."""

from __future__ import annotations

import contextlib
import json
import re
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import scipy.signal

from mhe_qp.codegen.binding import CompileError
from mhe_qp.codegen.generator import generate_c
from mhe_qp.model.discrete import discretise
from mhe_qp.model.motor import MotorParams, rpm_to_omega_e

__all__ = [
    "callgrind_per_step",
    "callgrind_total",
    "compile_or_raise",
    "cpu_mhz",
    "generate_any",
    "model_stream",
    "run_json",
    "speed_options_of",
    "work_directory",
]


def speed_options_of(form):
    """The ``SpeedOptions`` a speed-state model carries (else None).

    A built speed-state model may carry them as ``c_options``: what ``mhe-qp codegen`` writes
    from ``[nonlinear]`` (:func:`mhe_qp.estimators.factory.speed_options`); ``bench-c`` sets them,
    so
    that it measures the estimator a user generates. Without them (and for a QP
    formulation), None: the bare real-time iteration (no gate, no hold).
    """
    from mhe_qp.codegen.speed_mhe import is_speed_model

    return getattr(form, "c_options", None) if is_speed_model(form) else None


def generate_any(form, out: Path, prefix: str, float32: bool):
    """:func:`generate_c` of a QP formulation, :func:`generate_speed_c` of the speed-state MHE."""
    from mhe_qp.codegen.speed_mhe import generate_speed_c, is_speed_model

    if is_speed_model(form):
        return generate_speed_c(
            form, out, prefix=prefix, float32=float32, options=speed_options_of(form)
        )
    return generate_c(form, out, prefix=prefix, float32=float32)


def cpu_mhz() -> float | None:
    """The host CPU's highest reported clock (MHz), None where /proc/cpuinfo is not there."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None
    vals = [float(v) for v in re.findall(r"cpu MHz\s*:\s*([\d.]+)", text)]
    return max(vals) if vals else None


def run_json(cmd: list[str], cwd: Path) -> dict:
    """Run a harness; its last line of output as JSON (:class:`CompileError` if it fails)."""
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise CompileError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def compile_or_raise(cmd: list[str], cwd: Path) -> None:
    """Run a compiler command in ``cwd``; :class:`CompileError` with its diagnostics if it fails."""
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise CompileError(f"compile failed: {proc.stderr.strip()[:2000]}")


def callgrind_total(exe: Path, stream: Path, steps: int, symbol: str, work: Path) -> int | None:
    """Instructions inside ``symbol`` over ``steps`` harness steps (callgrind), None if it fails."""
    out = work / f"cg.{exe.name}.{steps}.out"
    cmd = [
        "valgrind",
        "--tool=callgrind",
        f"--toggle-collect={symbol}",
        f"--callgrind-out-file={out}",
        str(exe),
        "count",
        str(steps),
        str(stream),
    ]
    proc = subprocess.run(cmd, cwd=work, capture_output=True, text=True, check=False)
    if proc.returncode != 0 or not out.exists():
        return None
    m = re.search(r"^(?:summary|totals):\s*(\d+)", out.read_text(), re.M)
    return int(m.group(1)) if m else None


def callgrind_per_step(
    exe: Path, stream: Path, steps: int, symbol: str, work: Path
) -> float | None:
    """Instructions per step: the difference of a 2·steps and a steps run, over steps.

    A single run's total / steps carried a one-off ~1e6 instructions inside the first calls
    (1,670 per step at 2,000 steps, 1,170 at 20,000); the difference removes it.
    """
    if steps <= 0 or shutil.which("valgrind") is None:
        return None
    one = callgrind_total(exe, stream, steps, symbol, work)
    two = callgrind_total(exe, stream, 2 * steps, symbol, work)
    if one is None or two is None:
        return None
    return (two - one) / steps


def model_stream(
    motor: MotorParams, rpm: float, n: int, *, ts: float = 1e-4, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A long measurement stream from the estimator's exact model at constant speed.

    Returns
    -------
    i_ab : ndarray (n, 2)
        Currents with 0.01 A noise (A).
    u_prev : ndarray (n, 2)
        u_{k−1} as handed to ``step`` at sample k (V).
    theta : ndarray (n,)
        True electrical angle (rad, wrapped).
    """
    rng = np.random.default_rng(seed)
    w = rpm_to_omega_e(rpm, motor.pole_pairs)
    theta = 0.3 + w * ts * np.arange(n)
    i_q = 2.0
    th_mid = theta + 0.5 * w * ts
    uq = motor.R * i_q + w * motor.psi_f
    u = np.column_stack([-np.sin(th_mid) * uq, np.cos(th_mid) * uq])
    u += rng.uniform(-5.0, 5.0, size=(n, 2))
    A_d, B_d = discretise(motor, ts, w, "exact")
    phi = np.column_stack([w * np.cos(theta), w * np.sin(theta)])
    force = phi @ A_d[0:2, 2:4].T + u @ B_d[0:2, :].T  # i_{k+1} = e i_k + force_k
    e = A_d[0, 0]
    cur = scipy.signal.lfilter([0.0, 1.0], [1.0, -e], force, axis=0)
    i_ab = cur + rng.normal(0.0, 0.01, size=cur.shape)
    u_prev = np.vstack([np.zeros((1, 2)), u[:-1]])
    return i_ab, u_prev, np.angle(np.exp(1j * theta))


@contextlib.contextmanager
def work_directory(work_dir: Path | None, prefix: str) -> Iterator[Path]:
    """The folder a benchmark builds and runs in.

    Parameters
    ----------
    work_dir : Path, optional
        The caller's folder (made absolute and created; kept afterwards). None: a new
        temporary folder named ``<prefix>…``, removed on leaving the ``with`` block.
    prefix : str
        Name prefix of the temporary folder.

    Yields
    ------
    Path
        Absolute: the builds and runs change into sub-folders of it.
    """
    own = work_dir is None
    work = Path(tempfile.mkdtemp(prefix=prefix)) if own else Path(work_dir).absolute()
    work.mkdir(parents=True, exist_ok=True)
    try:
        yield work
    finally:
        if own:
            shutil.rmtree(work, ignore_errors=True)
