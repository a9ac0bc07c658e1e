"""Closed-loop drive: plant signs, controllers, EKF/MHE convergence, the paper's claims.

Short simulations with loose tolerances that catch sign errors and broken interfaces but
survive retuning (like motulator's tests).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from mhe_qp.formulations import condensed

from mhe_qp.drive import DriveConfig, FcsMpc, Inverter, Pmsm, simulate_drive
from mhe_qp.drive.metrics import estimator_metrics, theta_error_deg
from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.ekf import Ekf
from mhe_qp.estimators.mhe import MheEstimator
from mhe_qp.model.motor import MotorParams

MOTOR = MotorParams()


def mhe(horizon: int = 2, eta_phi: float = 1e-3) -> MheEstimator:
    return MheEstimator(
        condensed.build,
        "condensed-chol",
        horizon,
        weights={"eta_phi": eta_phi},
        speed_bandwidth_hz=80.0,
    )


# ------------------------------------------------------------------ plant signs (DESIGN §2)
@pytest.mark.parametrize("integrator", ["exact", "rk4"])
def test_positive_iq_gives_positive_torque_and_acceleration(integrator):
    m = Pmsm(MOTOR, 1e-4, integrator=integrator)
    theta = 0.7
    m.reset(theta=theta, i_a=-math.sin(theta) * 2.0, i_b=math.cos(theta) * 2.0)  # i_q = 2 A
    assert m.torque() == pytest.approx(1.5 * 4 * 0.1 * 2.0)
    m.step(0.0, 0.0, 0.0)
    assert m.omega > 0.0


@pytest.mark.parametrize("integrator", ["exact", "rk4"])
def test_back_emf_sign_open_circuit_steady_state(integrator):
    """Short-circuited (u = 0) spinning motor: steady i = −e/Z with e = ωψ_f (−sin θ, cos θ)."""
    w = 400.0
    heavy = MotorParams(J=1e6)  # ω stays constant
    m = Pmsm(heavy, 1e-4, integrator=integrator)
    m.reset(theta=0.0, omega=w)
    for _ in range(200):
        m.step(0.0, 0.0, 0.0)
    z = complex(MOTOR.R, w * MOTOR.L)
    e = -1j * MOTOR.psi_f * w * np.exp(1j * m.theta)  # ψ_f ω (sin θ, −cos θ) in complex form
    i_ss = e / z
    assert m.i_a == pytest.approx(i_ss.real, abs=2e-3)
    assert m.i_b == pytest.approx(i_ss.imag, abs=2e-3)
    # generator braking: a short circuit draws a negative torque
    assert m.torque() < 0.0


def test_exact_and_rk4_plants_agree():
    a, b = Pmsm(MOTOR, 1e-4, integrator="exact"), Pmsm(MOTOR, 1e-4, integrator="rk4", substeps=20)
    for p in (a, b):
        p.reset(theta=0.3, omega=300.0)
    for k in range(500):
        u = (20.0 * math.cos(k * 0.03), 20.0 * math.sin(k * 0.03))
        a.step(*u, 0.1)
        b.step(*u, 0.1)
    assert a.i_a == pytest.approx(b.i_a, abs=5e-3)
    assert a.omega == pytest.approx(b.omega, rel=5e-3)  # split scheme: 2nd order in T_s
    assert math.remainder(a.theta - b.theta, 2 * math.pi) == pytest.approx(0.0, abs=5e-3)


def test_inverter_linear_range_and_dead_time():
    inv = Inverter(300.0, 1e-4)
    u = 300.0 / math.sqrt(3) * 0.99
    assert inv.apply(u, 0.0, 0.0, 0.0) == pytest.approx((u, 0.0))
    # beyond the hexagon the output is clipped
    ua, _ = inv.apply(400.0, 0.0, 0.0, 0.0)
    assert ua == pytest.approx(200.0)
    dt = Inverter(300.0, 1e-4, dead_time=2e-6)
    ua, _ = dt.apply(0.0, 0.0, 1.0, 0.0)  # positive phase-a current: voltage lost on phase a
    assert ua < 0.0


def test_mpc_two_vector_reaches_inside_the_hexagon():
    one = FcsMpc(MOTOR, 1e-4, 300.0, "one", delay=False)
    two = FcsMpc(MOTOR, 1e-4, 300.0, "two", delay=False)
    args = (0.0, 1.0, 0.0, 0.0, 0.0, 0.0, (0.0, 0.0))
    ua1, ub1 = one.step(*args)
    assert min(abs(complex(ua1, ub1) - v) for v in one.vectors) < 1e-9
    ua2, ub2 = two.step(*args)
    assert 0.0 < abs(complex(ua2, ub2)) < 200.0  # a duty-weighted vector, not a full one


def test_unknown_controller_is_a_named_error():
    with pytest.raises(InvalidParameterError, match="current_controller"):
        DriveConfig(current_controller="hysteresis")
    with pytest.raises(InvalidParameterError, match="closing estimator"):
        simulate_drive(DriveConfig(duration=0.01), {}, closing="ekf")


# ------------------------------------------------------------------ closed loop
@pytest.mark.parametrize("controller", ["pi", "mpc"])
def test_true_angle_speed_step_has_no_steady_error(controller):
    cfg = DriveConfig(
        duration=0.6,
        speed_profile=((0.0, 0.0), (0.0, 1000.0)),
        load_profile=((0.0, 0.2),),
        startup="none",
        current_controller=controller,
    )
    r = simulate_drive(cfg, {}, "true")
    assert not r.lost_control
    tail = r.t > 0.45
    assert abs(np.mean(r.rpm[tail]) - 1000.0) < 3.0
    assert np.mean(r.i_dq[tail, 1]) == pytest.approx(0.2 / 0.6, rel=0.1)  # T_L / K_t


@pytest.fixture(scope="module")
def run_1000():
    """V/f start-up, MHE N = 2 closes the loop at 1000 rpm, EKFs in shadow."""
    cfg = DriveConfig(
        duration=0.7,
        speed_profile=((0.0, 1000.0),),
        load_profile=((0.0, 0.2),),
        noise_std=0.02,
        theta0=1.0,
    )
    return simulate_drive(cfg, {"mhe": mhe(2), "ekf": Ekf()}, "mhe")


@pytest.mark.parametrize("name", ["mhe", "ekf"])
def test_estimators_converge_at_1000_rpm(run_1000, name):
    r = run_1000
    assert not r.lost_control and r.switch_time is not None
    m = estimator_metrics(r, name, (0.5, 0.7))
    # 0.04° / 0.05° and 0.5 / 1.8 rpm rms measured (MHE / EKF), estimate.md's target ≤ 0.5°;
    # the MHE's model taken at 1.02 ω̂ gives 1.45°
    assert m["theta_err_deg"]["rms"] < 0.5
    assert m["speed_err_rpm"]["rms"] < 5.0
    assert abs(np.mean(r.rpm[r.t > 0.5]) - 1000.0) < 10.0


def test_ekf_rejects_bad_input_and_keeps_state():
    e = Ekf()
    e.step((0.0, 0.0), (0.0, 0.0))
    th, w, st = e.step((0.1, 0.0), (1.0, 0.0))
    assert st == 0
    x = list(e.x)
    assert e.step((math.nan, 0.0), (0.0, 0.0)) == (th, w, -1)
    assert e.x == x
    with pytest.raises(InvalidParameterError):
        Ekf(q_diag=(1, 2, 3))


# ------------------------------------------------------------------ the paper's claims
#: 170 rpm under 0.2 N·m with the two-vector FCS-MPC, 0.8 s (the paper's Fig. 8).
DRIVE_170 = DriveConfig(
    duration=0.8,
    speed_profile=((0.0, 170.0),),
    load_profile=((0.0, 0.2),),
    current_controller="mpc",
    startup="none",
    noise_std=0.02,
    adc_lsb=0.005,
)


@pytest.fixture(scope="module")
def run_170():
    """170 rpm, FCS-MPC (two-vector), true angle closing, MHE N = 2 and the EKF in shadow."""
    return simulate_drive(DRIVE_170, {"mhe": mhe(2), "ekf": Ekf()}, "true")


@pytest.fixture(scope="module")
def run_170_speed_mhe():
    """As ``run_170``, the loop closed by the default MHE (the speed-state MHE N = 2 with the
    ψ_f and load-torque states and gate 4), the battery-tuned EKF in shadow with the same P₀
    (scenarios/battery.py: its grid's pick on the battery)."""
    from mhe_qp.estimators.config import EstimatorConfig
    from mhe_qp.estimators.factory import build_estimator

    mh = build_estimator(EstimatorConfig())
    ekf = Ekf(q_diag=(3e-4, 3e-4, 5.0, 1e-8))  # P₀: its default, the MHE's
    return simulate_drive(DRIVE_170, {"mhe": mh, "ekf": ekf}, "mhe")


@pytest.mark.xfail(
    strict=True,
    reason="paper Fig. 8 claim not reproduced: with the default MHE (speed-state, N = 2, ψ_f "
    "and load-torque states, gate 4, ψ_f hold, mirror start, start-up model) closing the loop, "
    "the battery-tuned EKF is still "
    "slightly better at 170 rpm (θ rms 0.03747° against the MHE's 0.03754°)",
)
def test_mhe_beats_ekf_at_170_rpm(run_170_speed_mhe):
    """The paper's Fig. 8 claim (MHE better than the EKF at 170 rpm, the MHE closing the loop),
    against the EKF tuned on the battery."""
    r = run_170_speed_mhe
    assert not r.lost_control
    mh = estimator_metrics(r, "mhe", (0.4, 0.8))["theta_err_deg"]["rms"]
    ek = estimator_metrics(r, "ekf", (0.4, 0.8))["theta_err_deg"]["rms"]
    print(f"θ rms 0.4–0.8 s: default MHE {mh:.5f}°, tuned EKF {ek:.5f}°")
    assert mh < ek


def test_mhe_tracks_at_170_rpm(run_170):
    # 0.11° rms measured, estimate.md's target ≤ 0.5°; the model taken at 1.1 ω̂ gives 1.2°
    assert estimator_metrics(run_170, "mhe", (0.4, 0.8))["theta_err_deg"]["rms"] < 0.5


def test_mhe_n2_holds_70_rpm():
    cfg = DriveConfig(
        duration=1.1,
        speed_profile=((0.0, 150.0), (0.3, 150.0), (0.4, 70.0)),
        load_profile=((0.0, 0.1),),
        switch_rpm=120.0,
        noise_std=0.02,
        adc_lsb=0.005,
    )
    r = simulate_drive(cfg, {"mhe": mhe(2)}, "mhe")
    assert not r.lost_control
    tail = r.t > 0.8
    # 69.96 rpm and 0.16° rms measured, estimate.md's target ≤ 1°; the model taken at 1.5 ω̂
    # gives 2.5°
    assert abs(np.mean(r.rpm[tail]) - 70.0) < 2.0
    assert np.sqrt(np.mean(theta_error_deg(r, "mhe")[tail] ** 2)) < 1.0


# ------------------------------------------------------------------ DriveConfig at the root
@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"duration": 1e9}, "duration"),  # 10¹³ samples: out of memory before
        ({"ts": 1e-12}, "ts"),
        ({"ts": 1.0}, "ts"),
        ({"ts": math.nan}, "ts"),
        ({"duration": math.inf}, "duration"),
        ({"duration": 1e-5}, "duration"),  # shorter than one period: no sample at all
        ({"noise_std": "x"}, "noise_std"),
        ({"noise_std": -0.1}, "noise_std"),
        ({"seed": 1.5}, "seed"),
        ({"seed": -1}, "seed"),
        ({"seed": True}, "seed"),
        ({"delay": "yes"}, "delay"),
        ({"delay": 1}, "delay"),
        ({"speed_profile": ((0.0, math.nan),)}, "speed_profile"),
        ({"speed_profile": ((math.inf, 100.0),)}, "speed_profile"),
        ({"speed_profile": ((0.0, 1e12),)}, "speed_profile"),
        ({"speed_profile": ((0.0, "100"),)}, "speed_profile"),
        ({"speed_profile": ()}, "speed_profile"),
        ({"speed_profile": ((1.0, 0.0), (0.0, 1.0))}, "speed_profile"),
        ({"load_profile": ((0.0, 1e30),)}, "load_profile"),
        ({"i_max": 1e300}, "i_max"),
        ({"i_max": 0.0}, "i_max"),
        ({"v_dc": 1e6}, "v_dc"),
        ({"dead_time": 1e-3}, "dead_time"),  # longer than the period
        ({"current_pi_bandwidth_hz": True}, "current_pi_bandwidth_hz"),
        ({"speed_pi_bandwidth_hz": -1.0}, "speed_pi_bandwidth_hz"),
        ({"switch_rpm": 1e12}, "switch_rpm"),
        ({"substeps": 0}, "substeps"),
        ({"substeps": 2.0}, "substeps"),
        ({"theta0": math.nan}, "theta0"),
        ({"integrator": "euler"}, "integrator"),
        ({"startup": "fast"}, "startup"),
        ({"motor": "paper"}, "motor"),
        ({"speed_bandwidth_hz": 15.0}, "speed_bandwidth_hz"),  # the old name: unknown now
    ],
)
def test_drive_config_rejects_bad_values_naming_the_field(kwargs, field):
    with pytest.raises(InvalidParameterError, match=field) as exc:
        DriveConfig(**kwargs)
    assert "\n" not in str(exc.value)


def test_drive_config_accepts_what_toml_gives_and_keeps_its_dataclass_interface():
    import dataclasses

    from mhe_qp.drive.sim import config_fields

    cfg = DriveConfig(duration=1, v_dc=300, speed_profile=[[0, 100], [0.5, 200.0]], seed=3)
    assert cfg.duration == 1.0 and isinstance(cfg.duration, float)
    assert cfg.speed_profile == ((0.0, 100.0), (0.5, 200.0))
    assert cfg.n_samples == 10_000
    assert dataclasses.replace(cfg, duration=0.5).n_samples == 5000
    assert "speed_pi_bandwidth_hz" in config_fields() and "ts" in config_fields()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.ts = 1e-3  # type: ignore[misc]


def test_longest_period_runs_and_a_short_loss_time_is_one_sample():
    # ts at its bound and loss_time_s below one period: the loss count needs ≥ 1 bad sample
    cfg = DriveConfig(ts=1e-2, duration=0.1, startup="none", loss_time_s=1e-3)
    r = simulate_drive(cfg, {}, "true")
    assert r.t.size == 10 and r.lost_time is None


def test_recorder_rows_match_the_drive_steps():
    from mhe_qp.drive import Drive

    cfg = DriveConfig(duration=0.01, startup="none", speed_profile=((0.0, 500.0),))
    d = Drive(cfg, {}, "true")
    for k in range(3):
        d.step(k)
    r = d.result()
    assert r.t.size == r.theta.size == r.i_ab.shape[0] == 3
    assert r.theta[0] == cfg.theta0 and r.rpm_ref[1] == pytest.approx(500.0)


def test_stats_wrap_and_statistics_are_the_documented_ones():
    from mhe_qp.studies.stats import ErrorStats, RunningStats, speed_error_rpm, theta_error_deg

    e = theta_error_deg(np.radians([190.0, -180.0, 10.0]), np.zeros(3))
    np.testing.assert_allclose(e, [-170.0, 180.0, 10.0], atol=1e-12)  # (−180°, 180°]
    assert speed_error_rpm(np.array([4 * 2 * math.pi]), np.zeros(1), 4)[0] == pytest.approx(60.0)
    s = ErrorStats.of(np.array([3.0, -4.0]))
    assert (s.n, s.mean, s.max) == (2, -0.5, 4.0) and s.rms == pytest.approx(math.sqrt(12.5))
    assert ErrorStats.of(np.zeros(0)).as_dict() == {"mean": None, "rms": None, "max": None}
    run = RunningStats()
    run.add(np.array([3.0]))
    run.add(np.array([-4.0]))
    got = run.result()
    assert (got.n, got.mean, got.max) == (2, -0.5, 4.0) and got.rms == pytest.approx(s.rms)
