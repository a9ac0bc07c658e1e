"""Speed-state MHE (mhe_qp.estimators.speed_mhe, formulations.nonlinear): Kalman equality, EKF
limit, logs."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from mhe_qp.formulations import nonlinear

from mhe_qp.errors import InvalidParameterError, SolverNotFoundError
from mhe_qp.estimators.ekf import Ekf
from mhe_qp.estimators.speed_mhe import NonlinearModel, SpeedStateMhe
from mhe_qp.logio.logsim import DriveLog, simulate_drive_log
from mhe_qp.model.angles import wrap_angle_array
from mhe_qp.model.motor import MotorParams, rpm_to_omega_e

EKF_ORDER = [0, 1, 3, 2]  # Ekf state [i_α, i_β, ω, θ] → [i_α, i_β, θ, ω]
#: Process noise of the 4-state random-walk model [i_α, i_β, θ, ω] (A², A², rad², (rad/s)²):
#: the EKF tuned on the estimator battery, the speed-state MHE's default before ψ_f and T_L.
EKF_Q_DIAG = (0.003, 0.003, 1e-6, 50.0)
#: Its covariance after a reset, same order and units.
EKF_P0_DIAG = (0.1, 0.1, 10.0, 200.0)
#: The model options of the EKF's own model: no ψ_f, no load torque, the EKF's covariances
#: (pinned: the defaults of [nonlinear] are the 6-state model's and get retuned).
RANDOM_WALK = {
    "flux_state": False,
    "load_state": False,
    "q_diag": EKF_Q_DIAG,
    "p0_diag": EKF_P0_DIAG,
}
#: The same plus the ψ_f random walk (Wb², Wb²), without the load torque.
FLUX = {**RANDOM_WALK, "flux_state": True, "q_psi": 1e-9, "p0_psi": 1e-4}


def _ekf(**kwargs) -> Ekf:
    """The EKF with the 4-state model's covariances (reordered to [i, ω, θ])."""
    q, p0 = EKF_Q_DIAG, EKF_P0_DIAG
    return Ekf(
        q_diag=(q[0], q[1], q[3], q[2]),
        r_var=nonlinear.DEFAULT_R_VAR,
        p0_diag=(p0[0], p0[1], p0[3], p0[2]),
        **kwargs,
    )


# ---------------------------------------------------------------- a linear Gaussian model
class LinearModel:
    """x⁺ = A x + B u + w, y = [x_0, x_1] + v: the MHE's model Protocol, nothing periodic."""

    theta_index = None
    omega_index = 3
    nx = 4
    ts = 1e-4

    def __init__(self, horizon: int, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.horizon = horizon
        M = rng.normal(size=(4, 4))
        self.A = 0.95 * M / max(abs(np.linalg.eigvals(M)))  # stable, coupled
        self.B = rng.normal(size=(4, 2))
        self.q_diag = (0.02, 0.03, 0.05, 0.01)
        self.r_var = 0.04
        self.p0_diag = (1.0, 2.0, 3.0, 4.0)

    def initial_state(self, theta0: float, omega0: float) -> np.ndarray:
        return np.array([0.0, 0.0, theta0, omega0])

    def step(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = X.shape[0]
        return X @ self.A.T + U @ self.B.T, np.broadcast_to(self.A, (n, 4, 4)).copy()


def kalman_filter(model: LinearModel, y: np.ndarray, u: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """x̂_{k|k}; sample 0 takes the measured states from y_0 (P unchanged), as the MHE does."""
    x = x0.copy()
    x[:2] = y[0]
    P = np.diag(model.p0_diag)
    Q, r = np.diag(model.q_diag), model.r_var
    C = np.eye(2, 4)
    out = [x.copy()]
    for k in range(1, y.shape[0]):
        x = model.A @ x + model.B @ u[k - 1]
        P = model.A @ P @ model.A.T + Q
        K = P @ C.T @ np.linalg.inv(C @ P @ C.T + r * np.eye(2))
        x = x + K @ (y[k] - C @ x)
        P = (np.eye(4) - K @ C) @ P
        out.append(x.copy())
    return np.array(out)


def _linear_data(model: LinearModel, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 2))
    x = rng.normal(size=4)
    y = np.empty((n, 2))
    for k in range(n):
        y[k] = x[:2] + rng.normal(scale=math.sqrt(model.r_var), size=2)
        x = model.A @ x + model.B @ u[k] + rng.normal(size=4) * np.sqrt(model.q_diag)
    return y, u


@pytest.mark.parametrize("horizon", [1, 2, 5])
def test_linear_model_equals_kalman_filter_at_every_horizon(horizon: int) -> None:
    """Rao, Rawlings & Lee 2001: the filtering arrival cost makes MHE the Kalman filter."""
    model = LinearModel(horizon)
    assert isinstance(model, NonlinearModel)
    y, u = _linear_data(model, 40, seed=horizon)
    mhe = SpeedStateMhe(model)
    mhe.reset(0.3, -0.2)
    ref = kalman_filter(model, y, u, model.initial_state(0.3, -0.2))
    for k in range(y.shape[0]):
        _, _, status = mhe.step(y[k], u[k - 1] if k else u[0])
        assert status == max(0, horizon + 1 - k)
        np.testing.assert_allclose(mhe.x_k, ref[k], rtol=0, atol=1e-9)


def test_linear_model_many_iterations_change_nothing() -> None:
    """With a linear model Gauss–Newton converges in one iteration."""
    model = LinearModel(3)
    y, u = _linear_data(model, 20, seed=7)
    a, b = SpeedStateMhe(model), SpeedStateMhe(model, iterations=3)
    for k in range(y.shape[0]):
        a.step(y[k], u[k - 1] if k else u[0])
        b.step(y[k], u[k - 1] if k else u[0])
        np.testing.assert_allclose(a.x_k, b.x_k, rtol=0, atol=1e-9)


# ---------------------------------------------------------------- the PMSM model
@cache
def _log(rpm: float, duration: float, theta0: float, seed: int) -> DriveLog:
    return simulate_drive_log(MotorParams(), rpm, duration, theta0=theta0, seed=seed)


def _run(est, log: DriveLog) -> np.ndarray:
    est.reset(0.0, 0.0)
    out = np.empty((log.t.size, 3))
    for k in range(log.t.size):
        out[k] = est.step(log.i[k], log.u[k - 1] if k else log.u[0])
    return out


def test_model_matches_the_ekf_step_and_jacobian() -> None:
    """formulations.nonlinear's CasADi step is mhe_qp.estimators.ekf's analytic one."""
    for disc in ("exact", "euler"):
        model = nonlinear.build(2, discretisation=disc, **RANDOM_WALK)
        ekf = _ekf(discretisation=disc)
        x = np.array([1.2, -0.7, 0.9, 300.0])
        ekf.x = [x[0], x[1], x[3], x[2]]
        E, da_th, da_w, db_th, db_w = ekf._predict(20.0, -10.0)
        F, A = model.step(x[None, :], np.array([[20.0, -10.0]]))
        np.testing.assert_allclose(F[0], np.array(ekf.x)[EKF_ORDER], rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(A[0][0], [E, 0, da_th, da_w], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(A[0][1], [0, E, db_th, db_w], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(A[0][2:], [[0, 0, 1, 1e-4], [0, 0, 0, 1]], atol=0)


def _fd_jacobian(model, x: np.ndarray, u: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central finite differences of the model's step, column j with a step h·max(1, |x_j|)."""
    A = np.empty((x.size, x.size))
    for j in range(x.size):
        d = np.zeros_like(x)
        d[j] = h * max(1.0, abs(x[j]))
        fp, _ = model.step((x + d)[None, :], u[None, :])
        fm, _ = model.step((x - d)[None, :], u[None, :])
        A[:, j] = (fp[0] - fm[0]) / (2.0 * d[j])
    return A


@pytest.mark.parametrize("disc", ["exact", "euler"])
@pytest.mark.parametrize("flux", [False, True], ids=["load", "psi-load"])
def test_load_state_is_the_mechanical_model(disc: str, flux: bool) -> None:
    """ω⁺ = ω + T_s p (1.5 p ψ_f i_q − T_L)/J, T_L⁺ = T_L; currents and θ as without T_L;
    the CasADi Jacobian is the finite-difference one."""
    motor = MotorParams()
    opts = {"discretisation": disc, "flux_state": flux}
    model = nonlinear.build(2, motor=motor, load_state=True, **opts)
    plain = nonlinear.build(2, motor=motor, load_state=False, **opts)
    psi = 0.093 if flux else motor.psi_f
    x = np.array([1.2, -0.7, 0.9, 300.0, *((psi,) if flux else ()), 0.4])
    u = np.array([20.0, -10.0])
    assert model.nx == plain.nx + 1 == x.size
    F, A = model.step(x[None, :], u[None, :])
    ia, ib, th, w, t_load = x[0], x[1], x[2], x[3], x[-1]
    p = motor.pole_pairs
    iq = -ia * math.sin(th) + ib * math.cos(th)
    w_next = w + model.ts * p * (1.5 * p * psi * iq - t_load) / motor.J
    assert F[0][3] == pytest.approx(w_next, rel=1e-14)
    assert F[0][-1] == t_load
    F0, _ = plain.step(x[None, :-1], u[None, :])
    np.testing.assert_allclose(F[0][:3], F0[0][:3], rtol=1e-14, atol=1e-14)
    if flux:
        assert F[0][4] == psi
    np.testing.assert_allclose(A[0], _fd_jacobian(model, x, u), rtol=1e-6, atol=1e-6)
    # the torque-producing current moves ω, the load torque brakes it
    assert A[0][3, -1] == pytest.approx(-model.ts * p / motor.J, rel=1e-14)


def test_default_speed_mhe_is_the_six_state_model_and_converges() -> None:
    """The default speed-state MHE (ψ_f and T_L states): from θ0 = 0, ω0 = 0 (true θ0 = 1 rad)
    it locks within 0.1 s, ψ_f stays near the motor's, T_L settles near the drive's load."""
    mhe = SpeedStateMhe(nonlinear.build, 2)
    assert mhe.model.nx == 6 and mhe.model.flux_state and mhe.model.load_state
    log = _log(1000.0, 0.2, 1.0, 2)
    out = _run(mhe, log)
    n0 = round(0.1 / log.ts)
    e = wrap_angle_array(out[n0:, 0] - log.theta_e[n0:])
    assert float(np.degrees(np.sqrt(np.mean(e**2)))) < 1.0  # 0.28° with the defaults here
    assert np.abs(out[n0:, 1] - log.omega_e[n0:]).max() < 0.02 * log.omega_e[n0:].mean()
    assert mhe.x_k[4] == pytest.approx(MotorParams().psi_f, rel=0.05)
    assert mhe.x_k[5] == pytest.approx(1.0, abs=0.2)  # the log's 1 N·m load and friction


@pytest.mark.parametrize("horizon", [0, 1])
def test_rti_is_the_ekf_for_horizons_0_and_1(horizon: int) -> None:
    """N = 0: the QP is the EKF's measurement update. N = 1: the one dynamics step is
    linearised at x̂_{k−1|k−1} (the previous window's newest state, the EKF's own point), so by
    induction every window is the EKF's linearised Kalman problem: equal to rounding."""
    log = _log(1000.0, 0.05, 1.0, 1)
    ekf = _run(_ekf(), log)
    mhe = _run(SpeedStateMhe(nonlinear.build, horizon, weights=RANDOM_WALK), log)
    assert np.abs(wrap_angle_array(mhe[:, 0] - ekf[:, 0])).max() < 1e-9
    assert np.abs(mhe[:, 1] - ekf[:, 1]).max() < 1e-9 * 500.0


def test_rti_differs_from_the_ekf_for_horizon_2() -> None:
    """N ≥ 2 linearises at smoothed states x̂_{i|k−1} ≠ x̂_{i|i}: not the EKF, but close once
    converged (on this clean log)."""
    log = _log(1000.0, 0.05, 1.0, 1)
    ekf = _run(_ekf(), log)
    mhe = _run(SpeedStateMhe(nonlinear.build, 2, weights=RANDOM_WALK), log)
    d = np.abs(wrap_angle_array(mhe[:, 0] - ekf[:, 0]))
    assert d.max() > 1e-6  # the transient from θ0 = 0 differs
    assert d[300:].max() < math.radians(0.05)


@pytest.mark.parametrize("horizon", [2, 5])
def test_converges_on_a_log_and_tracks_like_the_ekf(horizon: int) -> None:
    """From θ0 = 0, ω0 = 0 (true θ0 = 1 rad): θ rms after 0.1 s within 1.5× the EKF's."""
    log = _log(1000.0, 0.2, 1.0, 2)
    n0 = round(0.1 / log.ts)

    def rms(out: np.ndarray) -> float:
        e = wrap_angle_array(out[n0:, 0] - log.theta_e[n0:])
        return float(np.degrees(np.sqrt(np.mean(e**2))))

    mhe = SpeedStateMhe(nonlinear.build, horizon, weights=RANDOM_WALK)
    ekf, mhe = rms(_run(_ekf(), log)), rms(_run(mhe, log))
    assert mhe < 1.0
    assert mhe < 1.5 * ekf


def test_flux_state_removes_the_bias_of_a_wrong_flux() -> None:
    """ψ_f +10 % in the estimator model: the ψ_f random-walk state absorbs it."""
    log = _log(1000.0, 0.2, 0.0, 3)
    wrong = MotorParams(psi_f=0.11)
    n0 = round(0.1 / log.ts)

    def rms(est) -> float:
        e = wrap_angle_array(_run(est, log)[n0:, 0] - log.theta_e[n0:])
        return float(np.degrees(np.sqrt(np.mean(e**2))))

    plain = rms(SpeedStateMhe(nonlinear.build, 2, motor=wrong, weights=RANDOM_WALK))
    flux = rms(SpeedStateMhe(nonlinear.build, 2, motor=wrong, weights=FLUX))
    assert flux < 0.5 * plain


# ---------------------------------------------------------------- invalid input, arguments
@pytest.mark.parametrize(
    "i_ab, u_ab",
    [
        ((math.nan, 0.0), (0.0, 0.0)),
        ((0.0, 0.0), (math.inf, 0.0)),
        ((5e3, 0.0), (0.0, 0.0)),  # beyond plausible_limits' 1 kA floor
        ((0.0, 0.0), (0.0, -2e4)),
    ],
)
def test_invalid_or_implausible_input_leaves_the_state_untouched(i_ab, u_ab) -> None:
    log = _log(1000.0, 0.05, 1.0, 1)
    mhe = SpeedStateMhe(nonlinear.build, 2)
    mhe.reset()
    for k in range(20):
        th, w, _ = mhe.step(log.i[k], log.u[k - 1] if k else log.u[0])
    before = (mhe._X.copy(), mhe._x_bar.copy(), mhe._P_bar.copy(), mhe._Y.copy(), mhe._count)
    assert mhe.step(i_ab, u_ab) == (th, w, -1)
    after = (mhe._X, mhe._x_bar, mhe._P_bar, mhe._Y, mhe._count)
    for a, b in zip(before[:4], after[:4], strict=True):
        np.testing.assert_array_equal(a, b)
    assert before[4] == after[4]
    # and it carries on as if the bad sample had never come
    ref = SpeedStateMhe(nonlinear.build, 2)
    ref.reset()
    for k in range(22):
        ref_out = ref.step(log.i[k], log.u[k - 1] if k else log.u[0])
        if k >= 20:
            assert mhe.step(log.i[k], log.u[k - 1]) == ref_out


def test_limits_are_configurable() -> None:
    mhe = SpeedStateMhe(nonlinear.build, 1, i_max=50.0)
    mhe.reset()
    assert mhe.step((60.0, 0.0), (0.0, 0.0))[2] == -1
    assert mhe.step((40.0, 0.0), (0.0, 0.0))[2] == 2


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(InvalidParameterError):
        SpeedStateMhe(nonlinear.build, 2, iterations=0)
    with pytest.raises(InvalidParameterError):
        SpeedStateMhe(nonlinear.build(2), weights={"r_var": 1.0})
    with pytest.raises(InvalidParameterError):
        nonlinear.build(2, q_diag=(1.0, 1.0, -1.0, 1.0))
    with pytest.raises(InvalidParameterError):
        nonlinear.build(-1)
    with pytest.raises(SolverNotFoundError):
        SpeedStateMhe(nonlinear.build, 2, solver="no-such-solver")
    with pytest.raises(TypeError):
        SpeedStateMhe(nonlinear.build, 2, weights={"eta": 1.0})


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"gate": 0.0}, "gate must be positive"),
        ({"gate_max_skips": 0}, "gate_max_skips must be an integer >= 1"),
        ({"iterations": True}, "iterations must be an integer >= 1"),
        ({"psi_hold": -1}, "psi_hold must be an integer >= 0"),
        ({"mirror_start": 2.5, "gate": 4.0}, "mirror_start must be an integer >= 0"),
        ({"mirror_start": 10}, "mirror_start scores the starts by the gate"),
        ({"mirror_margin": -1.0}, "mirror_margin must be a finite number >= 0"),
        ({"mirror_margin": math.inf}, "mirror_margin must be a finite number >= 0"),
        ({"startup": -1}, "startup must be an integer >= 0"),
        ({"startup": 10, "startup_q_omega": 0.0}, "startup_q_omega must be positive"),
        ({"startup": 10, "startup_q_omega": True}, "startup_q_omega must be a finite number"),
        ({"startup_q_omega": -1.0}, "startup_q_omega must be a finite number >= 0"),
        ({"startup_q_omega": "5"}, "startup_q_omega must be a finite number >= 0"),
    ],
)
def test_speed_options_are_checked_once_for_python_and_c(kw, match) -> None:
    """One check (SpeedOptions) behind the Python estimator and the C generator."""
    from mhe_qp.codegen.speed_mhe import speed_generation_meta
    from mhe_qp.estimators.speed_mhe import SpeedOptions

    with pytest.raises(InvalidParameterError, match=match):
        SpeedOptions(**kw)
    with pytest.raises(InvalidParameterError, match=match):
        SpeedStateMhe(nonlinear.build, 2, **kw)
    with pytest.raises(InvalidParameterError, match=match):
        speed_generation_meta(nonlinear.build(2), options=SpeedOptions(**kw))


def test_speed_options_take_numpy_numbers_and_drop_a_margin_without_a_mirror_start() -> None:
    """NumPy integers and floats are numbers; a margin without a mirror start means nothing,
    so it is 0 and the generated package (its meta and cache key) is the one without it."""
    import numpy as np

    from mhe_qp.codegen.speed_mhe import speed_generation_meta
    from mhe_qp.estimators.speed_mhe import SpeedOptions

    o = SpeedOptions(gate=np.float32(4.0), iterations=np.int64(2), mirror_start=np.int32(10),
                     mirror_margin=np.float32(23.0))  # fmt: skip
    assert (o.iterations, o.mirror_start, o.mirror_margin) == (2, 10, 23.0)
    assert type(o.iterations) is int and type(o.mirror_start) is int
    assert SpeedOptions(gate=4.0, mirror_margin=23.0).mirror_margin == 0.0
    model = nonlinear.build(2)
    a = speed_generation_meta(model, options=SpeedOptions(gate=4.0, mirror_margin=23.0))
    assert a == speed_generation_meta(model, options=SpeedOptions(gate=4.0))
    with pytest.raises(InvalidParameterError, match="options must be a SpeedOptions"):
        speed_generation_meta(model, options={"gate": 4.0})


def test_speed_options_apply_to_the_speed_state_mhe_only() -> None:
    from mhe_qp.formulations import get_builder

    from mhe_qp.codegen import make_c_estimator
    from mhe_qp.estimators.speed_mhe import SpeedOptions

    with pytest.raises(InvalidParameterError, match="applies to the speed-state MHE"):
        make_c_estimator(get_builder("condensed"), 2, speed=SpeedOptions(gate=4.0))


def test_factory_leaves_out_what_does_not_apply() -> None:
    """[nonlinear] → SpeedOptions: durations in samples; no mirror start (nor margin) without
    the gate, no ψ_f hold without the ψ_f state."""
    from mhe_qp.estimators.config import NonlinearConfig
    from mhe_qp.estimators.factory import speed_options

    d = speed_options(NonlinearConfig(), 1e-4)
    assert (d.gate, d.psi_hold, d.mirror_start, d.mirror_margin) == (4.0, 500, 500, 23.0)
    assert (d.startup, d.startup_q_omega) == (200, 5.0)
    off = speed_options(NonlinearConfig(gate=0.0, flux_state=False, startup_s=0.0), 1e-4)
    assert (off.gate, off.psi_hold, off.mirror_start, off.mirror_margin) == (None, 0, 0, 0.0)
    assert (off.startup, off.startup_q_omega) == (0, 0.0)  # one meaning, one cache key


def test_the_startup_variant_is_the_ekf_speed_model() -> None:
    """``startup_variant``: ω⁺ = ω whatever the current and the load torque (the Jacobian's ω
    row is e₃ᵀ), q_ω replaced, everything else the model's."""
    import numpy as np

    m = nonlinear.build(2)  # ψ_f + load torque, the mechanical model
    su = m.startup_variant(5.0)
    assert su.q_diag == (*m.q_diag[:3], 5.0, *m.q_diag[4:]) and su.p0_diag == m.p0_diag
    assert (su.nx, su.r_var, su.flux_state, su.load_state) == (6, m.r_var, True, True)
    assert m.mechanical and not su.mechanical
    x = np.array([[3.0, -2.0, 0.7, 300.0, 0.1, 0.8]])
    u = np.array([[20.0, -5.0]])
    F, A = m.step(x, u)
    Fs, As = su.step(x, u)
    assert F[0, 3] != x[0, 3] and Fs[0, 3] == x[0, 3]
    np.testing.assert_array_equal(As[0, 3], np.eye(6)[3])
    np.testing.assert_array_equal(np.delete(Fs, 3, axis=1), np.delete(F, 3, axis=1))
    np.testing.assert_array_equal(np.delete(As, 3, axis=1), np.delete(A, 3, axis=1))
    with pytest.raises(InvalidParameterError, match="startup_q_omega must be positive"):
        m.startup_variant(-1.0)
    # on the EKF's model (a random walk of q_ω = 5 already) the start-up changes nothing and
    # is none, in Python and in the generated package's options
    from mhe_qp.codegen.speed_mhe import speed_generation_meta
    from mhe_qp.estimators.speed_mhe import SpeedOptions

    ekf = nonlinear.build(2, flux_state=False, load_state=False, q_diag=(3e-4, 3e-4, 1e-8, 5.0))
    opts = SpeedOptions(gate=4.0, startup=200, startup_q_omega=5.0)
    assert SpeedStateMhe(ekf, **opts.as_dict()).startup == 0
    assert speed_generation_meta(ekf, options=opts) == speed_generation_meta(
        ekf, options=SpeedOptions(gate=4.0)
    )
    assert SpeedStateMhe(ekf, **{**opts.as_dict(), "startup_q_omega": 50.0}).startup == 200


def test_the_startup_runs_on_the_variant_then_on_the_model() -> None:
    """``startup = K``: the first K valid samples are, sample for sample, the estimator on the
    start-up model; from sample K on the window is linearised on the model itself (the
    estimate then differs from the variant's). A refused sample does not count; a restart
    lets the phase go on."""
    import numpy as np

    m = nonlinear.build(2)
    K = 60
    log = _log(1000.0, 0.05, 1.0, 1)
    i = log.i.copy()
    i[5, 0] = np.nan  # refused: not one of the K
    both = SpeedStateMhe(m, gate=4.0, startup=K, startup_q_omega=5.0)
    only_su = SpeedStateMhe(m.startup_variant(5.0), gate=4.0)
    plain = SpeedStateMhe(m, gate=4.0)
    runs = []
    for est in (both, only_su, plain):
        est.reset(0.0, 0.0)
        runs.append(np.array([est.step(i[k], log.u[k - 1] if k else log.u[0])
                              for k in range(K + 41)]))  # fmt: skip
    a, b, c = runs
    np.testing.assert_array_equal(a[: K + 1], b[: K + 1])  # K valid samples (one refused)
    assert not np.array_equal(a[: K + 1, :2], c[: K + 1, :2])
    assert np.all(a[K + 2 :, 1] != b[K + 2 :, 1])
    # restart during the phase: it goes on (samples left kept), and after it: none begins
    both.reset(0.0, 0.0)
    for k in range(20):
        both.step(i[k], log.u[k - 1] if k else log.u[0])
    left = both._startup_left
    both.restart(both.theta_e, both.omega_e)
    assert both._startup_left == left == K - 19
    for k in range(21, K + 21):  # the start-up ends (its K − 19 samples left, then 20 more)
        both.step(i[k], log.u[k - 1])
    assert both._startup_left == 0 and both._dyn is m
    both.restart(both.theta_e, both.omega_e)
    both.step(i[K + 21], log.u[K + 20])
    assert both._startup_left == 0 and both._dyn is m  # none begins


# ---------------------------------------------------------------- innovation gate
def _glitched(log: DriveLog, every: int = 150, amp: float = 3.0) -> DriveLog:
    i = log.i.copy()
    i[every // 2 :: every, 0] += amp
    return DriveLog(log.t, log.u, i, log.theta_e, log.omega_e, log.ts)


@pytest.mark.parametrize("horizon", [0, 1])
def test_gated_mhe_is_the_gated_ekf_for_horizons_0_and_1(horizon: int) -> None:
    log = _glitched(_log(1000.0, 0.05, 1.0, 1))
    ekf = _ekf(gate=4.0)
    ref = _run(ekf, log)
    mhe = SpeedStateMhe(nonlinear.build, horizon, weights=RANDOM_WALK, gate=4.0)
    out = _run(mhe, log)
    assert ekf.n_gated == mhe.n_gated > 0
    assert np.abs(wrap_angle_array(out[:, 0] - ref[:, 0])).max() < 1e-9


def test_gate_protects_the_mhe_from_glitches() -> None:
    log = _log(1000.0, 0.2, 1.0, 2)
    bad = _glitched(log)
    n0 = round(0.1 / log.ts)

    def rms(est, lg) -> float:
        e = wrap_angle_array(_run(est, lg)[n0:, 0] - lg.theta_e[n0:])
        return float(np.degrees(np.sqrt(np.mean(e**2))))

    clean = rms(SpeedStateMhe(nonlinear.build, 5, weights=RANDOM_WALK), log)
    plain = rms(SpeedStateMhe(nonlinear.build, 5, weights=RANDOM_WALK), bad)
    gated = rms(SpeedStateMhe(nonlinear.build, 5, weights=RANDOM_WALK, gate=4.0), bad)
    assert plain > 3.0 * clean
    assert gated < 1.2 * clean


def test_a_negative_flux_is_mapped_to_the_other_rotor_branch():
    """Started at θ + π, the ψ_f state can explain the currents with −ψ_f (the mirror minimum,
    180° off for good); the guard maps (θ, ψ_f) → (θ + π, −ψ_f) and the estimate converges."""
    from mhe_qp.drive.openloop import simulate_open_loop

    tr = simulate_open_loop(MotorParams(), lambda t: 400.0, 2000, seed=5)
    u_prev = np.vstack([np.zeros((1, 2)), tr.u[:-1]])
    est = SpeedStateMhe(nonlinear.build, 3, weights={"p0_psi": 1e-2}, gate=4.0)
    est.reset(tr.theta_e[0] + math.pi, rpm_to_omega_e(400.0, MotorParams().pole_pairs))
    th = np.array([est.step(tr.y[k], u_prev[k])[0] for k in range(2000)])
    err = np.degrees(np.abs(np.angle(np.exp(1j * (th - tr.theta_e)))))
    assert est.n_flips >= 1
    assert err[-200:].max() < 0.5 and est.x_k[4] == pytest.approx(MotorParams().psi_f, rel=0.01)
    # the mirror has the same cost: flipping by hand is undone at the next step, same estimates
    a = SpeedStateMhe(nonlinear.build, 3)
    b = SpeedStateMhe(nonlinear.build, 3)
    for e in (a, b):
        e.reset(tr.theta_e[0], rpm_to_omega_e(400.0, MotorParams().pole_pairs))
        for k in range(300):
            e.step(tr.y[k], u_prev[k])
    b._flip()
    out_a = [a.step(tr.y[k], u_prev[k]) for k in range(300, 400)]
    out_b = [b.step(tr.y[k], u_prev[k]) for k in range(300, 400)]
    assert b.n_flips == 2 and a.n_flips == 0
    d = np.angle(np.exp(1j * (np.array(out_a)[:, 0] - np.array(out_b)[:, 0])))
    assert np.abs(d).max() < 1e-9


def test_psi_hold_keeps_the_start_up_transient_from_dragging_psi_f():
    """The battery's second motor on noise seed 8: from θ0 = 0 every estimator first follows the
    θ + π, −ω branch; a ψ_f learned there went to 2.4× the motor's and took 0.2 s to come
    back (1.5° rms after 0.1 s). Held for 0.05 s after the reset, ψ_f is learned once the
    angle has locked (0.02°, as the EKF's)."""
    from mhe_qp.scenarios import battery as bt

    case = bt.with_seed(next(c for c in bt.cases() if c.name.startswith("3 pole pairs")), 8)
    log = bt.make_log(case)
    model = case.config.motor
    hold = round(0.05 / log.ts)

    def run(psi_hold: int):
        est = SpeedStateMhe(nonlinear.build, 2, model, log.ts, gate=4.0, psi_hold=psi_hold)
        est.reset(0.0, 0.0)
        th, psi = np.empty(log.i.shape[0]), np.empty(log.i.shape[0])
        for k in range(log.i.shape[0]):
            th[k] = est.step(log.i[k], log.u[k - 1] if k else log.u[0])[0]
            psi[k] = est.x_k[4]
        k0 = round(0.1 / log.ts)
        e = np.degrees(wrap_angle_array(th[k0:] - log.theta_e[k0:]))
        return float(np.sqrt(np.mean(e**2))), psi, est

    rms_free, psi_free, _ = run(0)
    rms_held, psi_held, est = run(hold)
    assert rms_free > 0.5 and psi_free.max() > 1.5 * model.psi_f  # the failure, measured
    assert rms_held < 0.05
    np.testing.assert_array_equal(psi_held[1:hold], model.psi_f)  # held exactly …
    assert np.abs(psi_held[hold + 50 :] - model.psi_f).max() > 0  # … then learned again
    assert est.model.p0_diag[4] == pytest.approx(1e-6)
    # a restart during the hold goes on holding; after it, it does not hold again
    est.reset(0.0, 0.0)
    for k in range(10):
        est.step(log.i[k], log.u[k - 1] if k else log.u[0])
    left = est._hold_left
    est.restart(est.theta_e, est.omega_e)
    assert est._hold_left == left > 0
    est._hold_left = 0
    est.restart(est.theta_e, est.omega_e)
    assert est._hold_left == 0
    with pytest.raises(InvalidParameterError, match="psi_hold"):
        SpeedStateMhe(nonlinear.build, 2, weights={"flux_state": False}, psi_hold=5)
    with pytest.raises(InvalidParameterError, match="psi_hold"):
        SpeedStateMhe(nonlinear.build, 2, psi_hold=-1)


# ---------------------------------------------------------------- options read from [nonlinear]
def _statuses(overrides: dict, n: int = 60) -> tuple[object, list[int]]:
    """Build the configured estimator and run it over the first n samples of the sample log."""
    from pathlib import Path

    from mhe_qp.estimators.config import EstimatorConfig, apply_overrides
    from mhe_qp.estimators.factory import build_estimator

    log = Path(__file__).resolve().parents[1] / "mhe_qp" / "data" / "sample_log.csv"
    d = np.genfromtxt(log, delimiter=",", names=True, max_rows=n)
    est = build_estimator(apply_overrides(EstimatorConfig(), overrides), ts=1e-4)
    est.reset()
    out, u_prev = [], (0.0, 0.0)
    for r in d:
        out.append(est.step((r["i_alpha"], r["i_beta"]), u_prev)[2])
        u_prev = (r["u_alpha"], r["u_beta"])
    return est, out


def test_qp_max_iter_caps_the_iterative_solver_of_each_window():
    # an interior-point backend solves a window in a handful of iterations, not in one
    solver = {"mhe.solver": "qpsolvers:clarabel"}
    est, free = _statuses(solver)
    assert est.settings.max_iter == 20_000 and free.count(0) >= 50
    est, capped = _statuses({**solver, "nonlinear.qp_max_iter": 1})
    assert est.settings.max_iter == 1
    assert 0 not in capped and capped.count(-2) >= 50  # every window a failed solve


def test_a_python_only_option_is_refused_by_the_c_backend():
    from mhe_qp.estimators.config import EstimatorConfig, apply_overrides
    from mhe_qp.estimators.factory import check_c_backend, python_only_changes

    cfg = EstimatorConfig(backend="c")
    assert python_only_changes(cfg) == []
    check_c_backend(cfg)  # the default: the C has it (no cap, a direct solve)
    capped = apply_overrides(cfg, {"nonlinear.qp_max_iter": 50})
    assert python_only_changes(capped) == ["nonlinear.qp_max_iter"]
    with pytest.raises(
        InvalidParameterError, match=r"nonlinear\.qp_max_iter applies to backend python"
    ):
        check_c_backend(capped)
