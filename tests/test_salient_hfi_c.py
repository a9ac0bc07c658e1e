"""The generated C of the high-frequency injection: generator and tracker equal to the Python."""

from __future__ import annotations

import ctypes
import subprocess

import numpy as np
import pytest
from _helpers import IPM, STRICT, have_compiler

from mhe_qp.codegen.binding import DEFAULT_CFLAGS, CEstimator, find_compiler
from mhe_qp.codegen.build import compile_shared
from mhe_qp.codegen.salient_hfi import generate_hfi_c
from mhe_qp.drive.salient_drive import SalientCase, simulate_salient
from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.hfi import HfiTracker, SquareWaveInjection
from mhe_qp.model.motor import MotorParams

HAVE_CC = have_compiler()
pytestmark = pytest.mark.skipif(not HAVE_CC, reason="no C compiler")


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[bool, CEstimator]:
    """The double and the float package, each built strict and as a library."""
    tmp = tmp_path_factory.mktemp("hfi")
    return {f32: _load(tmp, f32) for f32 in (False, True)}


def _load(tmp_path, float32: bool = False) -> CEstimator:
    gen = generate_hfi_c(IPM, 1e-4, tmp_path / f"hfi{int(float32)}", float32=float32)
    for flags in (STRICT, DEFAULT_CFLAGS):  # the strict build, then the library
        cmd = [find_compiler(), *flags, "-c", "hfi.c", "-o", "hfi.o"]
        proc = subprocess.run(cmd, cwd=gen.out_dir, capture_output=True, text=True, check=False)
        assert proc.returncode == 0, proc.stderr
    lib = compile_shared(gen.out_dir, gen.sources, gen.out_dir / "libhfi.so", DEFAULT_CFLAGS)
    return CEstimator(lib, "hfi", float32, gen.meta)


def test_tracker_equals_python_at_standstill_under_load(built) -> None:
    r = simulate_salient(
        SalientCase(IPM, duration=0.1, speed_rpm=((0.0, 0.0),), load_nm=((0.0, 3.0),),
                    injection_v=20.0, theta0=0.7, seed=2)
    )  # fmt: skip
    i_ab = np.column_stack([r["i_alpha"], r["i_beta"]])
    u = np.column_stack([r["u_alpha"], r["u_beta"]])
    u_prev = np.vstack([np.zeros((1, 2)), u[:-1]])
    py = HfiTracker(IPM, 1e-4)
    ref = np.array([py.step(i_ab[k], u_prev[k]) for k in range(len(i_ab))])
    built[False].reset(0.0, 0.0)
    th, om, st = built[False].run(i_ab, u_prev)
    assert np.array_equal(st, ref[:, 2].astype(int)) and st[0] == 1 and st[-1] == 0
    assert np.max(np.abs(th - ref[:, 0])) <= 1e-9 and np.max(np.abs(om - ref[:, 1])) <= 1e-6
    e = np.degrees(np.angle(np.exp(1j * (th - r["theta"]))))[r["t"] >= 0.05]
    assert np.sqrt(np.mean(e**2)) < 3.0  # it tracks (from 40° off)
    thf = built[True].run(i_ab, u_prev)[0]
    d = np.abs(np.angle(np.exp(1j * (thf - ref[:, 0]))))[r["t"] >= 0.05]
    assert d.max() < 1e-4, d.max()  # float: measured 8e-7 rad


def test_injection_generator_and_feedback_equal_python(built) -> None:
    est = built[False]
    est.reset(0.0, 0.0)
    lib = ctypes.CDLL(str(est.library))
    real2 = ctypes.c_double * 2
    fb, inj = lib.hfi_feedback, lib.hfi_injection
    inj.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, real2]
    py = SquareWaveInjection(20.0, 1e-4)
    rng = np.random.default_rng(0)
    out, i_fb = real2(), real2()
    for _ in range(5):
        i = rng.normal(size=2)
        th, w = rng.uniform(-3, 3), rng.uniform(-300, 300)
        assert fb(est._state, real2(*i), i_fb) == 0 and inj(est._state, th, w, out) == 0
        assert tuple(i_fb) == py.feedback(i) and tuple(out) == py.voltage(th, w)
    est.reset(0.0, 0.0)  # init restarts the generator at -V_h
    inj(est._state, 0.0, 0.0, out)
    assert tuple(out) == (-20.0, -0.0)


def test_surface_motor_refused(tmp_path) -> None:
    surface = MotorParams()
    with pytest.raises(InvalidParameterError, match="salient"):
        generate_hfi_c(surface, 1e-4, tmp_path / "x")
    assert not (tmp_path / "x").exists()
