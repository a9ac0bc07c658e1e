"""The generated C of the speed-state MHE (``mhe.formulation = "nonlinear"``) vs SpeedStateMhe."""

from __future__ import annotations

import math
import shutil
import subprocess

import numpy as np
import pytest
from mhe_qp.formulations import get_builder

from mhe_qp.codegen import UnsupportedFormulationError, make_c_estimator
from mhe_qp.codegen.cortex_m import CORTEX_M4F_FLAGS
from mhe_qp.codegen.speed_mhe import generate_speed_c
from mhe_qp.drive.openloop import simulate_open_loop
from mhe_qp.estimators.speed_mhe import SpeedOptions, SpeedStateMhe
from mhe_qp.model.motor import MotorParams, rpm_to_omega_e

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")

#: Largest |wrapped θ_C − θ_reference| (rad): double against Python, float against double.
THETA_TOL = {"double": 1e-9, "float": math.radians(0.01)}
#: Largest |ω_C − ω_Python| (rad/s) in double.
OMEGA_TOL = 1e-6
#: The 4-state random-walk model with the covariances it had before ψ_f and T_L became the
#: default; the other cases add ψ_f (its old covariances) and/or T_L to it explicitly.
RANDOM_WALK = {
    "flux_state": False,
    "load_state": False,
    "q_diag": (0.003, 0.003, 1e-6, 50.0),
    "p0_diag": (0.1, 0.1, 10.0, 200.0),
    "q_psi": 1e-9,
    "p0_psi": 1e-4,
}
PSI = {**RANDOM_WALK, "flux_state": True}
LOAD = {"flux_state": False, "load_state": True}
PSI_LOAD = {"flux_state": True, "load_state": True}
#: (horizon, model options, gate); a gated case gets current spikes for the gate to reject
CASES = {
    "N5": (5, RANDOM_WALK, None),
    "N5-psi": (5, PSI, None),
    "N5-load": (5, LOAD, None),
    "N3-gate": (3, RANDOM_WALK, 3.0),
    "N10-psi-gate": (10, PSI, 3.0),
    "N10-psi-load-gate": (10, PSI_LOAD, 3.0),
}
#: Largest |θ_C − θ_Python| (rad), |ω_C − ω_Python| (rad/s) of the default model (ψ_f and T_L)
#: from a cold start: its weights reach 1/q_ψ = 1e11, and in the first window after the fill
#: (θ 110° off) rounding differences grow to 2e-8 rad and 2e-6 rad/s, then decay to 1e-11.
DEFAULT_COLD_TOL = (1e-7, 1e-5)
RPM0 = 400.0
DOUBLE_HELPER = r"^(__aeabi_d\w+|__aeabi_f2d|__aeabi_[lu]?l?2d|__\w+df[23]|\w+df2)$"


def _rpm(t: float) -> float:
    """400 rpm, a ramp through zero to −400 rpm in 0.2 s, hold: acceleration and reversal."""
    return float(np.interp(t, [0.0, 0.1, 0.3, 1.0], [RPM0, RPM0, -RPM0, -RPM0]))


@pytest.fixture(scope="module")
def stream():
    tr = simulate_open_loop(MotorParams(), _rpm, 4000, seed=5)
    u_prev = np.vstack([np.zeros((1, 2)), tr.u[:-1]])
    spiked = tr.y.copy()
    spiked[200::97, 0] += 1.5  # 1.5 A glitches, ~40 of them
    return tr, u_prev, spiked


def _wrapped(a):
    return np.angle(np.exp(1j * np.asarray(a)))


def _run_restarting(est, i_ab, u_prev, th0, om0, n, restart_at):
    """(θ̂, ω̂, status) rows of ``n`` samples from (th0, om0); sample ``restart_at`` (if any) is
    lost and replaced by a restart at the angle the last estimate predicts."""
    est.reset(th0, om0)
    out = []
    for k in range(n):
        if k == restart_at:
            est.restart(out[-1][0] + out[-1][1] * 2e-4, out[-1][1])
            continue
        out.append(est.step(i_ab[k], u_prev[k]))
    return np.array(out)


def _compile_and_run(work, sources=("t.c",), kernels: bool = False) -> str:
    """Compile ``sources`` in ``work`` with the strict flags, run it, what it prints.

    ``kernels``: CasADi's C among them (no FMA contraction, its unused parameters allowed).
    """
    flags = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]
    if kernels:
        flags += ["-ffp-contract=off", "-Wno-unused-parameter"]
    subprocess.run(["cc", *flags, *sources, "-lm"], cwd=work, check=True)
    out = subprocess.run(["./a.out"], cwd=work, capture_output=True, text=True, check=True)
    return out.stdout


def _python(est, y, u_prev):
    res = [est.step(y[k], u_prev[k]) for k in range(len(y))]
    return (np.array(v) for v in zip(*res, strict=True))


@pytest.mark.parametrize("case", CASES)
def test_c_matches_python(case, stream, tmp_path):
    """Started at the true state (0.3 rad, 400 rpm): double to 1e-9 rad, float to 0.01°."""
    N, weights, gate = CASES[case]
    tr, u_prev, spiked = stream
    y = tr.y if gate is None else spiked
    opts = {"weights": weights, "speed": SpeedOptions(gate=gate), "cache": tmp_path}
    c = make_c_estimator(get_builder("nonlinear"), N, **opts)
    c32 = make_c_estimator(get_builder("nonlinear"), N, float32=True, **opts)
    py = SpeedStateMhe(get_builder("nonlinear"), N, weights=weights, gate=gate)
    w0 = rpm_to_omega_e(RPM0, MotorParams().pole_pairs)
    for est in (c, c32, py):
        est.reset(0.3, w0)
    th_p, om_p, st_p = _python(py, y, u_prev)
    th_c, om_c, st_c = c.run(y, u_prev)
    th_f, _, st_f = c32.run(y, u_prev)
    np.testing.assert_array_equal(st_c, st_p)
    np.testing.assert_array_equal(st_f, st_p)
    assert list(st_c[: N + 2]) == [*range(N + 1, -1, -1)]
    assert np.max(np.abs(_wrapped(th_c - th_p))) < THETA_TOL["double"]
    assert np.max(np.abs(om_c - om_p)) < OMEGA_TOL
    assert np.max(np.abs(_wrapped(th_f - th_c))) < THETA_TOL["float"]
    if gate is not None:
        assert py.n_gated > 20  # the gate really acted
    # and the estimate is a good one (loose: catches sign and branch errors)
    assert np.degrees(np.abs(_wrapped(th_c - tr.theta_e))).max() < 3.0


@pytest.mark.parametrize("gate", [None, 3.0], ids=["no-gate", "gate"])
def test_c_matches_python_at_n0(gate, stream, tmp_path):
    """N = 0 (the window is x_k alone: an EKF): the arrival EKF's time update takes this
    sample's voltage (none is stored), in C as in Python to 1e-9 rad."""
    tr, u_prev, _ = stream
    model = get_builder("nonlinear")(0, **RANDOM_WALK)
    c = make_c_estimator(model, speed=SpeedOptions(gate=gate), cache=tmp_path)
    py = SpeedStateMhe(model, gate=gate)
    w0 = rpm_to_omega_e(RPM0, MotorParams().pole_pairs)
    for est in (c, py):
        est.reset(0.3, w0)
    th_c, om_c, st_c = c.run(tr.y, u_prev)
    th_p, om_p, st_p = _python(py, tr.y, u_prev)
    np.testing.assert_array_equal(st_c, st_p)
    assert np.max(np.abs(_wrapped(th_c - th_p))) < THETA_TOL["double"]
    assert np.max(np.abs(om_c - om_p)) < OMEGA_TOL
    assert np.degrees(np.abs(_wrapped(th_c - tr.theta_e))).max() < 3.0


@pytest.mark.parametrize(
    ("weights", "tol"),
    [(RANDOM_WALK, (THETA_TOL["double"], OMEGA_TOL)), ({}, DEFAULT_COLD_TOL)],
    ids=["4-state", "default"],
)
def test_c_matches_python_from_a_cold_start(weights, tol, stream, tmp_path):
    """From θ0 = 0, ω0 = 0 (0.3 rad and 400 rpm off), through the start-up transient."""
    tr, u_prev, _ = stream
    c = make_c_estimator(get_builder("nonlinear"), 5, weights=weights, cache=tmp_path)
    th_c, om_c, st_c = c.run(tr.y, u_prev)
    py = SpeedStateMhe(get_builder("nonlinear"), 5, weights=weights)
    th_p, om_p, st_p = _python(py, tr.y, u_prev)
    np.testing.assert_array_equal(st_c, st_p)
    assert np.max(np.abs(_wrapped(th_c - th_p))) < tol[0]
    assert np.max(np.abs(om_c - om_p)) < tol[1]
    # after the transient the default model agrees as closely as the 4-state one
    assert np.max(np.abs(_wrapped(th_c - th_p))[1000:]) < THETA_TOL["double"]


@pytest.mark.parametrize("f32", [False, True], ids=["double", "float"])
def test_invalid_input_leaves_state_intact(f32, stream, tmp_path):
    tr, u_prev, _ = stream
    c = make_c_estimator(get_builder("nonlinear"), 3, float32=f32, cache=tmp_path)
    th, om, _ = c.run(tr.y[:100], u_prev[:100])
    before = c.state_bytes()
    for bad_i, bad_u in [((math.nan, 0.0), (0.0, 0.0)), ((0.0, 0.0), (0.0, math.inf)),
                         ((2e3, 0.0), (0.0, 0.0)), ((0.0, 0.0), (1e30, 0.0))]:  # fmt: skip
        t, w, st = c.step(bad_i, bad_u)
        assert st == -1 and c.state_bytes() == before and (t, w) == (th[-1], om[-1])


def test_refuses_a_state_without_process_noise(tmp_path):
    model = get_builder("nonlinear")(2, flux_state=True, q_psi=0.0)
    with pytest.raises(UnsupportedFormulationError, match="process noise on every state"):
        generate_speed_c(model, tmp_path / "g")


def test_factory_and_cli_build_the_c_speed_mhe(stream, tmp_path, monkeypatch):
    from mhe_qp.cli import main
    from mhe_qp.codegen.binding import CEstimator
    from mhe_qp.estimators.config import EstimatorConfig, apply_overrides
    from mhe_qp.estimators.factory import build_estimator

    monkeypatch.setenv("MHE_QP_CACHE", str(tmp_path / "cache"))
    over = {"mhe.formulation": "nonlinear", "mhe.horizon": 4, "nonlinear.gate": 3.0}
    over.update({f"nonlinear.{k}": v for k, v in RANDOM_WALK.items()})
    cfg = apply_overrides(EstimatorConfig(), over)
    c = build_estimator(cfg, backend="c")
    assert isinstance(c, CEstimator) and c.meta["gate"] == 3.0 and c.horizon == 4
    tr, u_prev, _ = stream
    py = build_estimator(cfg, backend="python")
    th_c, _, st_c = c.run(tr.y[:500], u_prev[:500])
    th_p, _, st_p = _python(py, tr.y[:500], u_prev[:500])
    np.testing.assert_array_equal(st_c, st_p)
    assert np.max(np.abs(_wrapped(th_c - th_p))) < THETA_TOL["double"]
    out = tmp_path / "pkg"
    argv = ["codegen", "--formulation", "nonlinear", "-N", "3", "--out", str(out), "--float",
            "--set", "nonlinear.flux_state=true"]  # fmt: skip
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code in (0, None)
    assert "psi_f" in (out / "mhe.h").read_text()
    proc = subprocess.run(["make", "-s", "run"], cwd=out, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_the_regenerate_command_of_a_python_made_package_reproduces_it(tmp_path):
    """The header's command writes every model option, so it does not depend on the defaults."""
    import json
    import shlex

    from mhe_qp.cli import main

    model = get_builder("nonlinear")(3, **RANDOM_WALK)
    gen = generate_speed_c(model, tmp_path / "a", options=SpeedOptions(gate=2.5))
    line = next(
        ln for ln in (gen.out_dir / "mhe.h").read_text().splitlines() if "mhe-qp codegen" in ln
    )
    argv = [*shlex.split(line.split("mhe-qp", 1)[1]), "--out", str(tmp_path / "b")]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code in (0, None)
    a, b = (json.loads((tmp_path / d / "mhe_meta.json").read_text()) for d in ("a", "b"))
    keys = ("nx", "flux_state", "load_state", "q_diag", "p0_diag", "r_var", "gate", "horizon")
    assert {k: a[k] for k in keys} == {k: b[k] for k in keys}
    assert a["nx"] == 4 and a["gate"] == 2.5


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="no arm-none-eabi-gcc")
@pytest.mark.parametrize(
    "weights", [RANDOM_WALK, PSI, PSI_LOAD], ids=["4-state", "psi", "psi-load"]
)
def test_cross_compiles_for_cortex_m4f_without_double_helpers(weights, tmp_path):
    import re

    gen = generate_speed_c(get_builder("nonlinear")(5, **weights), tmp_path / "g",
                           float32=True, options=SpeedOptions(gate=3.0, mirror_start=100,
                                                              mirror_margin=23.0))  # fmt: skip
    for src in gen.sources:
        obj = tmp_path / f"{src}.o"
        cmd = ["arm-none-eabi-gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic",
               *CORTEX_M4F_FLAGS, "-c", str(gen.out_dir / src), "-o", str(obj)]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        assert proc.returncode == 0 and not proc.stderr, proc.stderr
        undef = subprocess.run(["arm-none-eabi-nm", "-u", str(obj)], capture_output=True,
                               text=True).stdout.split()  # fmt: skip
        names = [s for s in undef if s != "U"]
        assert not [s for s in names if re.match(DOUBLE_HELPER, s)], (src, names)
        assert not {"sin", "cos", "exp", "floor", "fabs", "fmod"} & set(names)


def test_readme_states_its_own_cortex_m4f_count(tmp_path):
    from mhe_qp.codegen.cortex_m import MEASURED_M4F

    gen = generate_speed_c(get_builder("nonlinear")(5), tmp_path / "g", float32=True)
    text = (gen.out_dir / "README.md").read_text()
    assert f"**{MEASURED_M4F['nonlinear'][5]:,} instructions**" in text
    gen = generate_speed_c(get_builder("nonlinear")(7), tmp_path / "h")
    assert "Not measured for these options" in (gen.out_dir / "README.md").read_text()
    # with the mirror start: its largest step too, in the text and the table
    from mhe_qp.codegen.cortex_m import MEASURED_M4F_PHASE

    opts = SpeedOptions(gate=4.0, mirror_start=500, mirror_margin=23.0)
    gen = generate_speed_c(get_builder("nonlinear")(5), tmp_path / "m", options=opts)
    text = (gen.out_dir / "README.md").read_text()
    phase = MEASURED_M4F_PHASE["nonlinear"]
    assert f"up to **{phase[5]:,} instructions**" in text
    assert f"| 20 | {MEASURED_M4F['nonlinear'][20]:,} | 141.1 | {phase[20]:,} | 291.9 |" in text
    assert "mhe_step` executes" in text and "pick a few samples apart" in text


@pytest.mark.skipif(
    shutil.which("arm-none-eabi-gcc") is None or shutil.which("valgrind") is None,
    reason="needs arm-none-eabi-gcc, unicorn and valgrind",
)
def test_bench_c_includes_nonlinear(tmp_path, capsys):
    import json

    pytest.importorskip("unicorn")
    from mhe_qp.cli import main

    # a short stream: without the start-up phases (their 500 samples are refused below)
    for extra in (["--target", "cortex-m4f", "--steps", "150",
                   "--set", "nonlinear.mirror_start_s=0", "--set", "nonlinear.startup_s=0"],
                  ["--calls", "2000", "--callgrind-steps", "200", "--osqp-calls", "0",
                   "--float-steps", "0", "--reals", "double"]):  # fmt: skip
        out = tmp_path / "b.json"
        argv = ["bench-c", "--formulations", "nonlinear", "--horizons", "2", "--json", str(out),
                *extra]  # fmt: skip
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code in (0, None), capsys.readouterr().err
        (row,) = json.loads(out.read_text())["rows"]
        assert row["formulation"] == "nonlinear" and row["horizon"] == 2
        ins = row.get("instructions_per_step") or row.get("instructions")
        assert 1_000 < ins < 20_000  # loose: a broken harness, not tuning
    argv = ["bench-c", "--formulations", "nonlinear", "--horizons", "2", "--target", "cortex-m4f",
            "--steps", "150"]  # fmt: skip
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code not in (0, None)
    assert "start-up phases (500 samples" in capsys.readouterr().err


def test_c_matches_python_through_a_flux_sign_flip(tmp_path):
    """Started at θ + π with a loose ψ_f prior: Python's guard flips (θ, ψ_f) and so does C."""
    tr = simulate_open_loop(MotorParams(), lambda t: RPM0, 1500, seed=5)
    u_prev = np.vstack([np.zeros((1, 2)), tr.u[:-1]])
    weights = {**PSI_LOAD, "p0_psi": 1e-2}
    c = make_c_estimator(
        get_builder("nonlinear"), 3, weights=weights, speed=SpeedOptions(gate=4.0), cache=tmp_path
    )
    py = SpeedStateMhe(get_builder("nonlinear"), 3, weights=weights, gate=4.0)
    w0 = rpm_to_omega_e(RPM0, MotorParams().pole_pairs)
    for est in (c, py):
        est.reset(tr.theta_e[0] + math.pi, w0)
    th_p, om_p, st_p = _python(py, tr.y, u_prev)
    th_c, om_c, st_c = c.run(tr.y, u_prev)
    assert py.n_flips >= 1
    np.testing.assert_array_equal(st_c, st_p)
    assert np.max(np.abs(_wrapped(th_c - th_p))) < THETA_TOL["double"]
    assert np.max(np.abs(om_c - om_p)) < OMEGA_TOL
    assert np.degrees(np.abs(_wrapped(th_c - tr.theta_e)))[-200:].max() < 0.5


@pytest.mark.parametrize("gate", [None, 3.0], ids=["no-gate", "gate"])
def test_restart_keeps_the_motor_state_in_c_as_in_python(gate, stream, tmp_path):
    """``restart`` (after lost samples) in C equals SpeedStateMhe.restart to 1e-9 rad, and
    keeps ψ_f and the load torque where ``reset`` forgets them."""
    tr, u_prev, _ = stream
    c = make_c_estimator(
        get_builder("nonlinear"), 3, weights=PSI_LOAD, speed=SpeedOptions(gate=gate), cache=tmp_path
    )
    py = SpeedStateMhe(get_builder("nonlinear"), 3, weights=PSI_LOAD, gate=gate)
    w0 = rpm_to_omega_e(RPM0, MotorParams().pole_pairs)
    out = []
    for est in (c, py):
        est.reset(0.3, w0)
        a = [est.step(tr.y[k], u_prev[k]) for k in range(1500)]
        est.restart(a[-1][0] + a[-1][1] * 2e-4, a[-1][1])  # one sample lost
        b = [est.step(tr.y[k], u_prev[k]) for k in range(1501, 2000)]
        out.append(np.array(a + b))
    assert np.max(np.abs(_wrapped(out[0][:, 0] - out[1][:, 0]))) < THETA_TOL["double"]
    np.testing.assert_array_equal(out[0][:, 2], out[1][:, 2])
    # what restart keeps, and what it buys over reset in the samples after the gap
    est = SpeedStateMhe(get_builder("nonlinear"), 3, weights=PSI_LOAD, gate=gate)
    errs = {}
    for how in ("restart", "reset"):
        est.reset(0.3, w0)
        a = [est.step(tr.y[k], u_prev[k]) for k in range(1500)]
        kept = est.x_k[4:].copy()
        getattr(est, how)(a[-1][0] + a[-1][1] * 2e-4, a[-1][1])
        if how == "restart":
            np.testing.assert_array_equal(est.x_k[4:], kept)  # ψ_f and T_L (≈ 1.2 N·m)
            assert kept[1] > 0.5
        th = np.array([est.step(tr.y[k], u_prev[k])[0] for k in range(1501, 1531)])
        errs[how] = np.degrees(np.abs(_wrapped(th - tr.theta_e[1501:1531]))).max()
    assert errs["restart"] < 0.5 < errs["reset"], errs


@pytest.mark.parametrize("margin", [0.0, 23.0], ids=["pick-at-the-end", "early-pick"])
@pytest.mark.parametrize(
    "restart_at", [None, 12, 100], ids=["through", "restart-early", "restart-in-the-phase"]
)
@pytest.mark.parametrize(
    "opts",
    [{"weights": RANDOM_WALK, "gate": 3.0}, {"weights": PSI_LOAD, "gate": 4.0, "psi_hold": 100}],
    ids=["4-state", "psi-load-hold"],
)
def test_mirror_start_keeps_the_start_that_fits_in_c_as_in_python(
    margin, restart_at, opts, stream, tmp_path
):
    """``mirror_start``: from the mirror of the true state (θ + π, −ω) the start at the truth
    (its mirror) is kept, in C as in Python to 1e-9 rad; from the true state the first start
    is kept and the estimate is, sample for sample, the estimator's without the mirror start.
    A restart during the two-start phase makes the pick on the scores so far (C = Python).
    Two refused (NaN) samples, the first and one in the phase, count in neither. With
    ``mirror_margin`` the pick comes as soon as a score leads by it, in C as in Python."""
    tr, u_prev, spiked = stream
    spiked = spiked.copy()
    spiked[[0, 150], 0] = np.nan
    w0 = rpm_to_omega_e(RPM0, MotorParams().pole_pairs)
    kw = {**opts, "mirror_start": 200, "mirror_margin": margin}
    weights = kw.pop("weights")
    c = make_c_estimator(
        get_builder("nonlinear"), 3, weights=weights, speed=SpeedOptions(**kw), cache=tmp_path
    )
    py = SpeedStateMhe(get_builder("nonlinear"), 3, weights=weights, **kw)

    def run(est, th0, om0):
        return _run_restarting(est, spiked, u_prev, th0, om0, 1200, restart_at)

    mirror = (0.3 + math.pi, -w0)
    th_c, th_p = (run(est, *mirror) for est in (c, py))
    assert py.mirror_kept
    # the early pick comes after 15-19 valid samples here: before the restart at 100, after
    # the one at 12 (11 valid samples before it, sample 0 is refused)
    if restart_at == 12:
        assert py.picked_after == 11
    elif margin:
        assert 0 < py.picked_after < 99
    else:
        assert py.picked_after == (99 if restart_at else 200)
    assert np.max(np.abs(_wrapped(th_c[:, 0] - th_p[:, 0]))) < THETA_TOL["double"]
    np.testing.assert_array_equal(th_c[:, 2], th_p[:, 2])
    truth = tr.theta_e[: th_p.shape[0] + (restart_at is not None)]
    if restart_at is not None:
        truth = np.delete(truth, restart_at)
    err = np.degrees(np.abs(_wrapped(th_p[:, 0] - truth)))
    if restart_at is None:  # the first start's (the mirror's) estimate until the pick
        assert err[: py.picked_after].max() > 90.0
    assert err[800:].max() < 3.0  # then the start at the truth's (not the mirror's 180°)
    plain = run(SpeedStateMhe(get_builder("nonlinear"), 3, **opts), 0.3, w0)
    np.testing.assert_array_equal(run(py, 0.3, w0), plain)
    assert not py.mirror_kept
    got = run(c, 0.3, w0)
    assert np.max(np.abs(_wrapped(got[:, 0] - plain[:, 0]))) < THETA_TOL["double"]
    np.testing.assert_array_equal(got[:, 2], plain[:, 2])


@pytest.mark.parametrize("mirror", [0, 200], ids=["one-start", "mirror-start"])
@pytest.mark.parametrize(
    "restart_at",
    [None, 40, 150, 300],
    ids=["through", "restart-in-it", "restart-at-its-end", "restart-after"],
)
def test_the_startup_model_in_c_as_in_python(mirror, restart_at, stream, tmp_path):
    """``startup``: the first 150 valid samples on the start-up model's kernels (``_su``),
    then on the model's; C = Python to 1e-9 rad with and without the mirror start (the early
    pick comes inside the start-up here), through a restart in the start-up (it goes on), one
    before its last sample (149 valid samples: the next is a start-up one, and so is the
    restart's process noise) and one after it, from the mirror of the true state and from
    θ0 = 0, a refused sample inside."""
    _, u_prev, spiked = stream
    spiked = spiked.copy()
    spiked[70, 1] = np.nan
    w0 = rpm_to_omega_e(RPM0, MotorParams().pole_pairs)
    kw = {"gate": 4.0, "psi_hold": 100, "startup": 150, "startup_q_omega": 5.0}
    if mirror:
        kw.update(mirror_start=mirror, mirror_margin=23.0)
    c = make_c_estimator(
        get_builder("nonlinear"), 3, weights=PSI_LOAD, speed=SpeedOptions(**kw), cache=tmp_path
    )
    py = SpeedStateMhe(get_builder("nonlinear"), 3, weights=PSI_LOAD, **kw)

    def run(est, th0, om0):
        return _run_restarting(est, spiked, u_prev, th0, om0, 1000, restart_at)

    for start in ((0.3 + math.pi, -w0), (0.0, 0.0)):
        th_c, th_p = (run(est, *start) for est in (c, py))
        assert np.max(np.abs(_wrapped(th_c[:, 0] - th_p[:, 0]))) < THETA_TOL["double"]
        assert np.max(np.abs(th_c[:, 1] - th_p[:, 1])) < OMEGA_TOL
        np.testing.assert_array_equal(th_c[:, 2], th_p[:, 2])
        if mirror and restart_at is None:
            assert 0 < py.picked_after < 150
    plain = SpeedStateMhe(get_builder("nonlinear"), 3, weights=PSI_LOAD,
                          **{**kw, "startup": 0})  # fmt: skip
    assert not np.array_equal(run(plain, 0.0, 0.0)[:, 0], th_p[:, 0])


def test_the_ekf_with_the_mirror_start_at_n0_from_an_estimator_file(stream, tmp_path):
    """``mhe.horizon = 0`` on the EKF's four states: an EKF step with the gate and the mirror
    start, from the configuration to the C (C = Python to 1e-9 rad); the QP formulations
    refuse N = 0 in one line."""
    from mhe_qp.cli import main
    from mhe_qp.errors import InvalidParameterError
    from mhe_qp.estimators.config import EstimatorConfig, apply_overrides
    from mhe_qp.estimators.factory import build_estimator

    over = {"mhe.horizon": 0, "nonlinear.flux_state": False, "nonlinear.load_state": False}
    cfg = apply_overrides(EstimatorConfig(), over, source="test")
    py, c = build_estimator(cfg, "python"), build_estimator(cfg, "c")
    tr, u_prev, spiked = stream
    w0 = rpm_to_omega_e(RPM0, MotorParams().pole_pairs)
    out = []
    for est in (py, c):
        est.reset(0.3 + math.pi, -w0)  # the mirror of the true state
        out.append(np.array([est.step(spiked[k], u_prev[k]) for k in range(1500)]))
    inner = py._mhe if hasattr(py, "_mhe") else py
    assert inner.mirror_kept and 0 < inner.picked_after < 500
    assert np.max(np.abs(_wrapped(out[1][:, 0] - out[0][:, 0]))) < THETA_TOL["double"]
    np.testing.assert_array_equal(out[1][:, 2], out[0][:, 2])
    assert np.degrees(np.abs(_wrapped(out[0][500:, 0] - tr.theta_e[500:1500]))).max() < 3.0
    with pytest.raises(SystemExit) as exc:
        main(["codegen", "--horizon", "0", "--set", "nonlinear.flux_state=false", "--set",
              "nonlinear.load_state=false", "--out", str(tmp_path / "ekf")])  # fmt: skip
    assert exc.value.code in (0, None) and (tmp_path / "ekf" / "mhe.c").exists()
    bad = apply_overrides(EstimatorConfig(), {"mhe.formulation": "condensed", "mhe.horizon": 0},
                          source="test")  # fmt: skip
    with pytest.raises(InvalidParameterError, match="needs N >= 1"):
        build_estimator(bad)


def test_bench_c_set_shapes_the_speed_state_model_only():
    from mhe_qp.cli.bench_c import _builder
    from mhe_qp.errors import InvalidParameterError

    build = _builder(["nonlinear.flux_state=false", "nonlinear.load_state=false"])
    assert build("nonlinear", 2).nx == 4 and _builder([])("nonlinear", 2).nx == 6
    assert build("condensed", 2).horizon == 2
    with pytest.raises(InvalidParameterError, match=r"only nonlinear\.KEY=VALUE"):
        _builder(["mhe.horizon=3"])


@pytest.mark.parametrize(
    ("flux", "load"), [(False, False), (True, False), (False, True), (True, True)]
)
def test_kernel_step_and_jacobian_are_the_models(flux, load):
    """The kernels' written-out f and ∂f/∂x equal the model's step_function (AD Jacobian)."""
    import casadi as ca

    from mhe_qp.codegen.speed_kernels import _exact_step_and_jacobian

    model = get_builder("nonlinear")(5, flux_state=flux, load_state=load)
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", 2)
    step = ca.Function("step", [x, u], list(_exact_step_and_jacobian(model, x, u)))
    rng = np.random.default_rng(1)
    for _ in range(20):
        xv = rng.normal(size=model.nx) * [4.0, 4.0, 3.0, 1500.0, *[0.2] * (model.nx - 4)]
        uv = rng.normal(size=2) * 100.0
        for got, want in zip(step(xv, uv), model.step_function(xv, uv), strict=True):
            want = np.asarray(want)
            np.testing.assert_allclose(
                np.asarray(got), want, rtol=1e-12, atol=1e-12 * abs(want).max()
            )


def test_joseph_update_is_the_plain_one_in_double_and_keeps_p_in_single():
    """The Joseph-form measurement update (the float build's) equals the plain one to rounding
    in double, for m = 1 and 0; in single precision, from a start-up covariance (current
    variances 10²–10⁴ × r), it stays near the exact update where the plain form cancels."""
    from mhe_qp.codegen import speed_kernels as sk

    model = get_builder("nonlinear")(2)
    plain, jos = (sk.kernel_functions(model, "b", joseph=j) for j in (False, True))
    nx = model.nx
    rng = np.random.default_rng(3)
    scale = np.array([12.0, 3.0, 1.5, 300.0, *[0.05] * (nx - 4)])  # std of each state
    for _ in range(20):
        L = np.tril(rng.normal(size=(nx, nx))) * 0.3 + np.eye(nx)
        P = np.diag(scale) @ (L @ L.T) @ np.diag(scale)
        Pp = np.array([P[a, b] for a in range(nx) for b in range(a, nx)])
        x, y = rng.normal(size=nx), rng.normal(size=2)
        for m in (1.0, 0.0):
            want = plain["update"](x, Pp, y, m)
            got = jos["update"](x, Pp, y, m)
            for g, w in zip(got, want, strict=True):
                w = np.asarray(w)
                np.testing.assert_allclose(np.asarray(g), w, rtol=1e-9, atol=1e-9 * abs(w).max())
        d2p, Pg_p = plain["gate"](y, x, Pp)
        d2j, Pg_j = jos["gate"](y, x, Pp)
        assert float(d2j) == pytest.approx(float(d2p), rel=1e-12)
        np.testing.assert_allclose(
            np.asarray(Pg_j), np.asarray(Pg_p), rtol=1e-9, atol=1e-9 * P.max()
        )


def test_joseph_update_keeps_p_in_single_precision(tmp_path):
    """The float build's update kernels in C (CasADi's, casadi_real = float), Joseph and plain,
    on start-up covariances (current variances 10²–10⁴ × r): the Joseph form's P stays near the
    exact (double) update where the plain form's P − K C P cancels."""
    import casadi as ca

    from mhe_qp.codegen import speed_kernels as sk
    from mhe_qp.codegen.generator import float_math, strip_null_tests

    model = get_builder("nonlinear")(2)
    nx, r = model.nx, float(model.r_var)
    opts = {"with_header": True, "casadi_real": "float", "casadi_int": "int"}
    cg = ca.CodeGenerator("k.c", opts)
    for pfx, joseph in (("bp", False), ("bj", True)):
        cg.add(sk.kernel_functions(model, pfx, joseph=joseph)["update"])
    cg.generate(str(tmp_path) + "/")
    (tmp_path / "k.c").write_text(float_math(strip_null_tests((tmp_path / "k.c").read_text())))
    rng = np.random.default_rng(3)
    scale = np.array([12.0, 3.0, 1.5, 300.0, *[0.05] * (nx - 4)])  # std of each state
    cases = []
    for _ in range(50):
        L = np.tril(rng.normal(size=(nx, nx))) * 0.3 + np.eye(nx)
        P = (np.diag(scale) @ (L @ L.T) @ np.diag(scale)).astype(np.float32).astype(float)
        cases.append(P)
    npk = nx * (nx + 1) // 2
    packed = [[P[a, b] for a in range(nx) for b in range(a, nx)] for P in cases]
    lits = ",\n".join("{" + ", ".join(f"{float(v)!r}f" for v in row) + "}" for row in packed)
    (tmp_path / "t.c").write_text(
        f"""#include <stdio.h>
#include "k.h"
static const float P[{len(cases)}][{npk}] = {{{lits}}};
int main(void)
{{
    float x[{nx}] = {{0}}, y[2] = {{0.5f, -0.25f}}, m = 1, xo[{nx}], Po[{npk}], K[{2 * nx}], e[2],
          piv[2], w[4096];
    const float *arg[8];
    float *res[8];
    int iw[64], c, j, f;
    for (c = 0; c < {len(cases)}; ++c)
        for (f = 0; f < 2; ++f) {{
            arg[0] = x; arg[1] = P[c]; arg[2] = y; arg[3] = &m;
            res[0] = xo; res[1] = Po; res[2] = K; res[3] = e; res[4] = piv;
            (f ? bj_kupdate : bp_kupdate)(arg, res, iw, w, 0);
            for (j = 0; j < {npk}; ++j) printf("%.9g ", (double)Po[j]);
            printf("\\n");
        }}
    return 0;
}}
"""
    )
    out = _compile_and_run(tmp_path, ("t.c", "k.c"), kernels=True)
    rows = np.array([[float(v) for v in line.split()] for line in out.splitlines()])
    worst = {"plain": 0.0, "joseph": 0.0}
    iu = np.triu_indices(nx)
    for c, P in enumerate(cases):
        S = P[:2, :2] + r * np.eye(2)
        exact = P - np.linalg.solve(S, P[:2, :]).T @ P[:2, :]
        d = np.sqrt(np.diag(exact))
        for f, name in enumerate(worst):
            got = np.zeros((nx, nx))
            got[iu] = rows[2 * c + f]
            got = got + np.triu(got, 1).T
            err = np.abs((got - exact) / np.outer(d, d)).max()  # in correlation units
            worst[name] = max(worst[name], err)
    assert worst["joseph"] < 0.1 * worst["plain"], worst


@pytest.mark.parametrize("f32", [False, True], ids=["double", "float"])
def test_forward_stage_sincos_is_libms_to_an_ulp_or_two(f32, tmp_path):
    """The template's mhe_sincos (θ and ωT_s of the forward stage) against double libm."""
    import re

    model = get_builder("nonlinear")(2)
    generate_speed_c(model, tmp_path / "pkg", float32=f32)
    src = (tmp_path / "pkg" / "mhe.c").read_text()
    fn = re.search(r"static void mhe_sincos.*?\n}\n", src, re.S).group(0)
    defs = "\n".join(ln for ln in src.splitlines() if ln.startswith("#define CG_TRIG_MAX"))
    real = "float" if f32 else "double"
    (tmp_path / "t.c").write_text(
        f"""#include <math.h>
#include <stdio.h>
typedef {real} real_t;
{defs}
{fn}
int main(void)
{{
    double es = 0, ec = 0;
    long i;
    for (i = -1000000; i <= 1000000; ++i) {{ /* |a| up to 170 rad, and beyond CG_TRIG_MAX */
        real_t a = (real_t)(i * 1.7e-4 + (i % 7 == 0 ? i * 0.1 : 0)), s, c;
        mhe_sincos(a, &s, &c);
        if (fabs((double)s - sin((double)a)) > es) es = fabs((double)s - sin((double)a));
        if (fabs((double)c - cos((double)a)) > ec) ec = fabs((double)c - cos((double)a));
    }}
    printf("%.17g %.17g\\n", es, ec);
    return 0;
}}
"""
    )
    es, ec = map(float, _compile_and_run(tmp_path).split())
    tol = 2.4e-7 if f32 else 2.3e-16  # two ulps of 1
    assert es < tol and ec < tol


@pytest.mark.parametrize("f32", [False, True], ids=["double", "float"])
def test_small_angle_sincos_is_libms_to_an_ulp(f32, tmp_path):
    """mhe_sincos_small (ωT_s below CG_SMALL, no reduction) against double libm over its
    range, at its boundary and at tiny angles: within an ulp of sin a and of cos a."""
    import re

    model = get_builder("nonlinear")(2)
    generate_speed_c(model, tmp_path / "pkg", float32=f32)
    src = (tmp_path / "pkg" / "mhe.c").read_text()
    fn = re.search(r"static void mhe_sincos_small.*?\n}\n", src, re.S).group(0)
    defs = "\n".join(ln for ln in src.splitlines() if ln.startswith("#define CG_SMALL"))
    real = "float" if f32 else "double"
    eps = "FLT_EPSILON" if f32 else "DBL_EPSILON"
    nextafter = "nextafterf" if f32 else "nextafter"
    tiny = -149 if f32 else -1074
    (tmp_path / "t.c").write_text(
        f"""#include <float.h>
#include <math.h>
#include <stdio.h>
typedef {real} real_t;
{defs}
{fn}
static double worst_s = 0, worst_c = 0;
static void check(real_t a)
{{
    real_t s, c;
    double es, ec, us, uc;
    mhe_sincos_small(a, &s, &c);
    /* an ulp of the libm value (sin a: its binade; cos a is in [1/2, 1]) */
    us = sin((double)a) == 0 ? 0 : ldexp({eps}, ilogb(sin((double)a)));
    if (us < ldexp(1.0, {tiny})) us = ldexp(1.0, {tiny}); /* the subnormals' ulp */
    uc = {eps} / 2;
    es = fabs((double)s - sin((double)a)) / us;
    ec = fabs((double)c - cos((double)a)) / uc;
    if (es > worst_s) worst_s = es;
    if (ec > worst_c) worst_c = ec;
}}
int main(void)
{{
    long i;
    const real_t b = CG_SMALL, below = {nextafter}(CG_SMALL, 0);
    for (i = -1000000; i <= 1000000; ++i) check((real_t)(i * 1e-6) * b);
    check(b);
    check(-b);
    check(below);
    check(-below);
    for (i = 4; i < 1080; ++i) {{ /* 2^-4 .. tiny angles, down to the subnormals */
        check((real_t)ldexp(1.0, -(int)i));
        check((real_t)-ldexp(1.3, -(int)i));
    }}
    check((real_t)0);
    check(-(real_t)0);
    printf("%.17g %.17g\\n", worst_s, worst_c);
    return 0;
}}
"""
    )
    es, ec = map(float, _compile_and_run(tmp_path).split())
    assert es <= 1.0 and ec <= 1.0, (es, ec)


@pytest.mark.parametrize("style", ["x86", "other"])
@pytest.mark.parametrize(
    ("disc", "real"), [("exact", "double"), ("exact", "float"), ("euler", "double")]
)
def test_written_out_kernels_are_casadis_bit_for_bit(disc, real, style, tmp_path):
    """The kernels as kernel_c writes them for <prefix>.c (update, forward and backward stage,
    time update, model step; both target styles) against CasADi's C of the same Functions:
    the same outputs bit for bit on random inputs (m = 0 and 1)."""
    import casadi as ca

    from mhe_qp.codegen import speed_kernels as sk
    from mhe_qp.codegen.generator import float_math, strip_null_tests
    from mhe_qp.codegen.speed_mhe import _kernel_style_c

    model = get_builder("nonlinear")(3, discretisation=disc)
    fns = sk.kernel_functions(model, "b", joseph=real == "float")  # as generate_speed_c
    opts = {"with_header": True, "casadi_real": real, "casadi_int": "int"}
    cg = ca.CodeGenerator("bc.c", opts)
    for k in ("update", "fwd", "bwd", "predict", "model"):
        cg.add(fns[k])
    cg.generate(str(tmp_path) + "/")
    text = strip_null_tests((tmp_path / "bc.c").read_text())
    (tmp_path / "bc.c").write_text(float_math(text) if real == "float" else text)
    src = [
        f"#include <math.h>\n#include <stdio.h>\n#include <stdlib.h>\n#include <string.h>\n"
        f'#include "bc.h"\ntypedef {real} real_t;\n#define CG_NOINLINE',
        _kernel_style_c(fns, "f" if real == "float" else "", style, gate=False),
    ]
    calls = []
    pairs = (
        ("update", "upd"),
        ("fwd", "fwd"),
        ("bwd", "bwd"),
        ("predict", "pred"),
        ("model", "model"),
    )
    for key, mine in pairs:
        mine = f"mhe_{mine}"
        fn = fns[key]
        nin, nout = fn.n_in(), fn.n_out()
        m_set = (
            f"in[{fn.name_in().index('m')}][0] = (real_t)(r % 3 != 0);"
            if "m" in fn.name_in()
            else ""
        )
        mine_args = [f"in[{i}]" for i in range(nin)] + [f"o2[{i}]" for i in range(nout)]
        mine_args += ["w"] if key == "fwd" else []
        cmp = " ".join(
            f"bad += memcmp(o1[{i}], o2[{i}], sizeof(real_t) * {fn.nnz_out(i)}) != 0;"
            for i in range(nout)
        )
        src.append(
            f"""static int t_{key}(void)
{{
    real_t in[{nin}][64], o1[{nout}][64], o2[{nout}][64], w[256], cw[1024];
    const real_t *arg[16];
    real_t *res[16];
    int iw[64], bad = 0, r, j;
    for (r = 0; r < 3000; ++r) {{
        for (j = 0; j < {nin} * 64; ++j)
            in[j / 64][j % 64] = (real_t)(rand() / (double)RAND_MAX * 4 - 2);
        {m_set}
        for (j = 0; j < {nin}; ++j) arg[j] = in[j];
        for (j = 0; j < {nout}; ++j) res[j] = o1[j];
        b_k{key}(arg, res, iw, cw, 0);
        {mine}({", ".join(mine_args)});
        {cmp}
    }}
    (void)w;
    return bad;
}}"""
        )
        calls.append(f"t_{key}()")
    src.append(f'int main(void) {{ printf("%d\\n", {" + ".join(calls)}); return 0; }}')
    (tmp_path / "h.c").write_text("\n".join(src) + "\n")
    assert _compile_and_run(tmp_path, ("h.c", "bc.c"), kernels=True).split() == ["0"]


@pytest.mark.skipif(
    np.finfo(np.longdouble).eps >= np.finfo(np.float64).eps, reason="no long double"
)
@pytest.mark.parametrize("f32", [False, True], ids=["double", "float"])
def test_minimax_sincos_polynomials_err_below_a_tenth_of_an_ulp(f32):
    """The coefficients of the template's mhe_sincos on [−π/4, π/4], in long double."""
    from mhe_qp.codegen.speed_subs import _MINIMAX

    ld = np.longdouble
    x = np.linspace(ld(-np.pi) / 4, ld(np.pi) / 4, 100001, dtype=ld)
    x = x[x != 0]
    z = x * x

    def horner(coef):
        acc = ld(coef[-1])
        for c in reversed(coef[:-1]):
            acc = ld(c) + z * acc
        return acc

    sin_c, cos_c = _MINIMAX["float" if f32 else "double"]
    ulp = 2.0 ** -(24 if f32 else 53)
    err_s = np.abs((x + x * z * horner(sin_c)) / np.sin(x) - 1).max()
    err_c = np.abs(1 - z * (ld(0.5) - z * horner(cos_c)) - np.cos(x)).max()  # cos ≥ 1/√2
    assert float(err_s) < 0.1 * ulp and float(err_c) < 0.1 * ulp
