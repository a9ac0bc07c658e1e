"""The generated C of the active-flux EKF (salient motors): equal to the Python, strict C99."""

from __future__ import annotations

import re
import subprocess
from dataclasses import replace

import numpy as np
import pytest
from _helpers import IPM, STRICT, have_compiler

from mhe_qp.cli import main
from mhe_qp.codegen.binding import find_compiler
from mhe_qp.codegen.salient_binding import make_salient_c_estimator
from mhe_qp.codegen.salient_ekf import SalientEkfOptions, generate_salient_c
from mhe_qp.drive.salient_drive import SalientCase, simulate_salient
from mhe_qp.estimators.config import EstimatorConfig
from mhe_qp.estimators.ekf_salient import EkfSalient
from mhe_qp.estimators.factory import build_estimator
from mhe_qp.estimators.multistart import MultiStart

HAVE_CC = have_compiler()
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler")


@pytest.fixture(scope="module")
def log() -> tuple[np.ndarray, np.ndarray, dict]:
    """0.1 s of MTPA drive under load from a rotor at 2 rad: (i_k, u_{k−1}, the log)."""
    case = SalientCase(
        IPM,
        duration=0.1,
        speed_rpm=((0.0, 600.0), (0.06, 1200.0)),
        load_nm=((0.0, 0.5), (0.03, 3.0)),
        seed=4,
        theta0=2.0,
    )
    r = simulate_salient(case)
    i_ab = np.column_stack([r["i_alpha"], r["i_beta"]])
    u = np.column_stack([r["u_alpha"], r["u_beta"]])
    return i_ab, np.vstack([np.zeros((1, 2)), u[:-1]]), r


def _python(i_ab: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
    """(θ̂, ω̂, status, σ_θ, σ_ω) per sample of the Python estimator the factory builds."""
    est = build_estimator(EstimatorConfig(kind="ekf", motor=IPM), ts=1e-4)
    est.reset(0.0, 0.0)
    rows = []
    for k in range(len(i_ab)):
        th, om, st = est.step(i_ab[k], u_prev[k])
        rows.append((th, om, st, est.sigma_theta, est.sigma_omega))
    return np.array(rows)


def _c(i_ab: np.ndarray, u_prev: np.ndarray, float32: bool):
    cfg = EstimatorConfig(kind="ekf", motor=IPM, backend="c", mhe={"float32": float32})
    est = build_estimator(cfg, ts=1e-4)
    est.reset(0.0, 0.0)
    return est.run_trust(i_ab, u_prev)


@needs_cc
def test_double_equals_python_sample_by_sample(log) -> None:
    i_ab, u_prev, r = log
    py = _python(i_ab, u_prev)
    th, om, st, sth, som = _c(i_ab, u_prev, float32=False)
    assert np.array_equal(st, py[:, 2].astype(int))  # 1 until the choice at 50 ms, then 0
    assert st[0] == 1 and st[498] == 1 and st[499] == 0
    d = np.abs(np.angle(np.exp(1j * (th - py[:, 0]))))
    assert d.max() <= 1e-9, d.max()  # measured 0: the same operations in the same order
    assert np.allclose(om, py[:, 1], rtol=0, atol=1e-6)
    assert np.allclose(sth, py[:, 3], rtol=1e-9) and np.allclose(som, py[:, 4], rtol=1e-9)
    e = np.degrees(np.angle(np.exp(1j * (th - r["theta"]))))[r["t"] >= 0.06]
    assert np.sqrt(np.mean(e**2)) < 0.3  # it tracks (started 115° off)


@needs_cc
def test_forward_differences_variant_equals_python(log) -> None:
    """``jacobian = "difference"`` (the other branch of the template): equal too, and close."""
    i_ab, u_prev, _ = log
    py = MultiStart(lambda: EkfSalient(IPM, 1e-4, jacobian="difference"), samples=500, skip=100)
    py.reset(0.0, 0.0)
    ref = np.array([py.step(i_ab[k], u_prev[k])[0] for k in range(len(i_ab))])
    opts = SalientEkfOptions(jacobian="difference")
    th = make_salient_c_estimator(IPM, 1e-4, options=opts).run(i_ab, u_prev)[0]
    assert np.max(np.abs(np.angle(np.exp(1j * (th - ref))))) <= 1e-9
    exact = _python(i_ab, u_prev)[:, 0]  # the default, exact Jacobian
    assert np.max(np.abs(np.angle(np.exp(1j * (exact - ref))))[600:]) < 1e-7  # 1.3e-9 rad


@needs_cc
def test_float_within_its_bound_after_convergence(log) -> None:
    """The float build: within 1e-4 rad (0.006°) of the Python once the start is chosen."""
    i_ab, u_prev, _ = log
    py = _python(i_ab, u_prev)
    th, _, st, _, _ = _c(i_ab, u_prev, float32=True)
    d = np.abs(np.angle(np.exp(1j * (th - py[:, 0]))))[600:]
    assert d.max() < 1e-4, d.max()  # measured 6e-7 rad
    assert np.array_equal(st, py[:, 2].astype(int))


@needs_cc
def test_refused_samples_leave_the_state_untouched(log) -> None:
    i_ab, u_prev, _ = log
    est = build_estimator(EstimatorConfig(kind="ekf", motor=IPM, backend="c"), ts=1e-4)
    py = build_estimator(EstimatorConfig(kind="ekf", motor=IPM), ts=1e-4)
    for k in range(520):  # past the choice
        est.step(i_ab[k], u_prev[k])
        py.step(i_ab[k], u_prev[k])
    before = est.state_bytes()
    for bad_i, bad_u in (((np.nan, 0.0), (0.0, 0.0)), ((1e4, 0.0), (0.0, 0.0)), ((0, 0), (0, 1e6))):
        th, om, st = est.step(bad_i, bad_u)
        th_py, om_py, st_py = py.step(bad_i, bad_u)
        assert st == st_py == -1 and abs(th - th_py) < 1e-9 and abs(om - om_py) < 1e-6
        assert est.state_bytes() == before
    assert est.trust()[0] == 0  # the last step not refused


@needs_cc
@pytest.mark.parametrize("jacobian", ["forward", "difference"])
@pytest.mark.parametrize("float32", [False, True])
def test_package_builds_strict_c99_libm_only(tmp_path, float32: bool, jacobian: str) -> None:
    opts = SalientEkfOptions(jacobian=jacobian)
    gen = generate_salient_c(IPM, 1e-4, tmp_path / "pkg", float32=float32, options=opts)
    src = (gen.out_dir / "mhe.c").read_text() + (gen.out_dir / "mhe.h").read_text()
    assert set(re.findall(r"#include <([^>]+)>", src)) == {"math.h", "stddef.h"}
    assert "malloc(" not in src
    cmd = [find_compiler(), *STRICT, "-c", "mhe.c", "-o", "mhe.o"]
    proc = subprocess.run(cmd, cwd=gen.out_dir, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    if float32:  # single precision throughout: float libm, no double literal
        assert "cos(" not in src.replace("cosf(", "") and "sqrtf(" in src


def test_cli_codegen_salient_ekf(tmp_path, capsys) -> None:
    motor = tmp_path / "ipm.toml"
    motor.write_text("R = 0.5\nL_d = 0.002\nL_q = 0.005\npsi_f = 0.08\npole_pairs = 3\n")
    out = tmp_path / "gen"
    with pytest.raises(SystemExit) as exc:
        main(["codegen", "--motor", str(motor), "--out", str(out), "--set", "kind=ekf"])
    assert exc.value.code in (0, None)
    assert "active-flux EKF" in capsys.readouterr().out
    assert {"mhe.c", "mhe.h", "Makefile", "mhe_meta.json"} <= {p.name for p in out.iterdir()}
    # --set makes every [ekf] field "given": the default section still means the active-flux Q
    assert "Q = diag(0.3, 0.3, 5000.0, 1e-06)" in (out / "mhe.h").read_text()
    with pytest.raises(SystemExit) as exc:  # --raw: one line, exit 2, nothing written
        main(["codegen", "--motor", str(motor), "--out", str(tmp_path / "b"), "--set", "kind=ekf",
              "--raw"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and "--raw" in err[0]
    assert not (tmp_path / "b").exists()


def test_surface_motor_ekf_c_unchanged() -> None:
    """A surface motor's kind = 'ekf' keeps its refusal of the C backend."""
    m = replace(IPM, L_d=None, L_q=None)
    with pytest.raises(Exception, match="python backend"):
        build_estimator(EstimatorConfig(kind="ekf", motor=m, backend="c"))
