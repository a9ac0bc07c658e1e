"""The generated C of the per-period inverter model equals the Python model."""

from __future__ import annotations

import ctypes
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mhe_qp.scenarios.benchmarks.bench_inverter_period_c import INVERTER

from mhe_qp.codegen.inverter_period_c import inverter_c, write_inverter_c
from mhe_qp.errors import InvalidParameterError
from mhe_qp.logio.period_voltage import PeriodVoltage
from mhe_qp.model.inverter import InverterParams

CC = shutil.which("gcc") or shutil.which("cc")
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler")
FLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion",
         "-Wconversion", "-fPIC", "-shared"]  # fmt: skip

INV = INVERTER  # a commissioned file (an IGBT stage at 300 V)


def _sequence(n: int = 600, seed: int = 5):
    """Duties and currents of a rotating current vector with ripple-sized noise."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    ph = 2 * np.pi * 0.004 * k
    d = np.column_stack([0.5 + 0.35 * np.cos(ph - j * 2 * np.pi / 3) for j in range(3)])
    d = np.clip(d + rng.normal(0, 0.01, d.shape), 0.0, 1.0)
    d[50] = (0.0, 1.0, 0.5)  # no edges on two legs
    i = np.column_stack([1.5 * np.cos(ph + 0.3), 1.5 * np.sin(ph + 0.3)])
    i += rng.normal(0, 0.02, i.shape)
    return d, np.full(n, 310.0), i


def _build(tmp: Path, reals: str) -> ctypes.CDLL:
    paths = write_inverter_c(tmp, INV, "mot", ts=1e-4, reals=reals)
    lib = tmp / f"libinv_{reals}.so"
    subprocess.run([CC, *FLAGS, "-o", str(lib), str(paths[1]), "-lm"], check=True, cwd=tmp)
    return ctypes.CDLL(str(lib))


@pytest.mark.parametrize(("reals", "rtol"), [("double", 1e-12), ("float", 2e-5)])
def test_c_equals_python(tmp_path: Path, reals: str, rtol: float) -> None:
    lib = _build(tmp_path, reals)
    ct = ctypes.c_double if reals == "double" else ctypes.c_float
    arr = np.float64 if reals == "double" else np.float32

    class State(ctypes.Structure):
        _fields_ = [("i_prev", ct * 3), ("have_prev", ctypes.c_int)]

    d, vdc, i = _sequence()
    want_u, want_i = PeriodVoltage(INV, 1e-4, commanded=False).convert(d, vdc, i)
    s = State()
    lib.mot_inverter_reset(ctypes.byref(s))
    got_u, got_i = np.empty_like(want_u), np.empty_like(want_i)
    u_out, i_out = (ct * 2)(), (ct * 2)()
    lib.mot_inverter_apply.argtypes = [ctypes.POINTER(State), ct * 3, ct, ct * 2, ct * 2, ct * 2]
    for k in range(d.shape[0]):
        dk = (ct * 3)(*d[k].astype(arr))
        ik = (ct * 2)(*i[k].astype(arr))
        lib.mot_inverter_apply(ctypes.byref(s), dk, ct(vdc[k]), ik, u_out, i_out)
        got_u[k], got_i[k] = list(u_out), list(i_out)
    scale = np.max(np.abs(want_u))
    np.testing.assert_allclose(got_u, want_u, rtol=0, atol=rtol * scale)
    np.testing.assert_allclose(got_i, want_i, rtol=0, atol=rtol * 10)
    # the model is not the duties' voltage: the comparison can fail
    plain = np.column_stack([(2 * d[:, 0] - d[:, 1] - d[:, 2]) / 3, (d[:, 1] - d[:, 2]) / 3**0.5])
    assert np.max(np.abs(got_u - 310.0 * plain)) > 1.0


def test_c_from_three_sensors_equals_the_reader(tmp_path: Path) -> None:
    """apply3: each sensor's zero and gain removed, as the reader does with i_a, i_b, i_c."""
    inv = INV.replace(i_offset=(0.03, -0.02, 0.01), i_gain=(1.02, 0.99, 0.99))
    paths = write_inverter_c(tmp_path, inv, "mot", ts=1e-4, reals="double")
    lib_path = tmp_path / "libinv3.so"
    subprocess.run([CC, *FLAGS, "-o", str(lib_path), str(paths[1]), "-lm"], check=True)
    lib = ctypes.CDLL(str(lib_path))
    ct = ctypes.c_double

    class State(ctypes.Structure):
        _fields_ = [("i_prev", ct * 3), ("have_prev", ctypes.c_int)]

    d, vdc, i = _sequence()
    rng = np.random.default_rng(9)
    raw = np.column_stack([i[:, 0], -0.5 * i[:, 0] + 0.75**0.5 * i[:, 1],
                           -0.5 * i[:, 0] - 0.75**0.5 * i[:, 1]])  # fmt: skip
    raw = raw * np.array(inv.i_gain) + np.array(inv.i_offset) + rng.normal(0, 1e-3, raw.shape)
    pv = PeriodVoltage(inv, 1e-4, commanded=False)
    want_u, want_i = pv.convert(d, vdc, i, raw, three_sensors=True)
    s = State()
    lib.mot_inverter_reset(ctypes.byref(s))
    lib.mot_inverter_apply3.argtypes = [ctypes.POINTER(State), ct * 3, ct, ct * 3, ct * 2, ct * 2]
    u_out, i_out = (ct * 2)(), (ct * 2)()
    got_u, got_i = np.empty_like(want_u), np.empty_like(want_i)
    for k in range(d.shape[0]):
        lib.mot_inverter_apply3(
            ctypes.byref(s), (ct * 3)(*d[k]), ct(vdc[k]), (ct * 3)(*raw[k]), u_out, i_out
        )
        got_u[k], got_i[k] = list(u_out), list(i_out)
    np.testing.assert_allclose(got_u, want_u, rtol=0, atol=1e-12 * np.max(np.abs(want_u)))
    np.testing.assert_allclose(got_i, want_i, rtol=0, atol=1e-12)
    # the gains matter: the αβ path (offsets only) differs from it
    alpha = PeriodVoltage(inv, 1e-4, commanded=False).convert(d, vdc, i)[1]
    assert np.max(np.abs(alpha - want_i)) > 1e-3


def test_float_text_has_no_double_literals() -> None:
    text = inverter_c(INV, "mot", ts=1e-4, reals="float")["mot_inverter.c"]
    assert "fabsf(" in text and "0.5f" in text and " 0.5 " not in text


def test_refuses_a_file_without_the_model() -> None:
    with pytest.raises(InvalidParameterError, match="no per-period model"):
        inverter_c(InverterParams(), "mot", ts=1e-4)


def test_codegen_writes_the_inverter_with_the_package(tmp_path: Path, capsys) -> None:
    from _helpers import run_cli

    inv = tmp_path / "inverter.toml"
    inv.write_text(INV.to_toml(["test"]))
    out = tmp_path / "pkg"
    code, stdout, err = run_cli(
        ["codegen", "-o", out, "--inverter", inv, "--reals", "float"], capsys
    )
    assert code == 0, err
    assert "mhe_inverter_apply" in stdout
    meta = json.loads((out / "mhe_meta.json").read_text())
    assert {"mhe_inverter.c", "mhe_inverter.h"} <= set(meta["files"])  # --force replaces them
    obj = tmp_path / "inv.o"
    cmd = [CC, *FLAGS[:-2], "-c", str(out / "mhe_inverter.c"), "-o", str(obj)]
    subprocess.run(cmd, check=True)
    # a file without the per-period model: one line, nothing written
    bare = tmp_path / "bare.toml"
    bare.write_text('device = "mosfet"\n')
    code, _, err = run_cli(["codegen", "-o", tmp_path / "p2", "--inverter", bare], capsys)
    assert code == 2 and "no per-period model" in err
    assert not (tmp_path / "p2").exists()
