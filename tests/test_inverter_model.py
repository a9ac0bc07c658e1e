"""The inverter voltage-error model of the estimators (``[inverter_model]``, issue 22 item 2).

Logs of the closed-loop drive whose average inverter has a dead time (a plain sign term,
:class:`mhe_qp.drive.plant.Inverter`): 2 µs at V_dc = 300 V and T_s = 100 µs is a true
V_err = 6 V per phase. Every estimator starts at θ0 = ω0 = 0; θ errors are taken from 0.1 s.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from mhe_qp.scenarios.battery import Case, bench_drive, make_log, run_estimator

from mhe_qp.drive.plant import Inverter
from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.config import ConfigError, EstimatorConfig, apply_overrides
from mhe_qp.estimators.ekf import Ekf
from mhe_qp.estimators.factory import build_estimator, check_config
from mhe_qp.estimators.inverter_estimators import InverterCorrected
from mhe_qp.estimators.inverter_model import (
    EXCITATION_FLOOR,
    InverterModel,
    InverterModelConfig,
    delta_u_ab,
    excitation,
    resolve_mode,
)

DEAD_TIME = 2e-6  # s
V_ERR = 300.0 * DEAD_TIME / 1e-4  # the plant's error voltage (V)
SETTLED = 1000  # samples (0.1 s) before the θ error counts


def _log(rpm: float, load: float, dead_time: float):
    return make_log(
        Case("inv", bench_drive(0.25, ((0.0, rpm),), ((0.0, load),), dead_time=dead_time), ())
    )


@pytest.fixture(scope="module")
def logs():
    return {
        "dead": _log(1000.0, 0.3, DEAD_TIME),
        "exact": _log(1000.0, 0.3, 0.0),
        "dead_300": _log(300.0, 0.5, DEAD_TIME),
    }


def _config(**over) -> EstimatorConfig:
    return apply_overrides(EstimatorConfig(), over)


def _theta_rms(cfg: EstimatorConfig, log, voltage: str | None = None) -> tuple[float, object]:
    est = build_estimator(cfg, ts=log.ts, voltage=voltage)
    th, _, _ = run_estimator(est, log)
    e = np.degrees(np.angle(np.exp(1j * (th - log.theta_e))))[SETTLED:]
    return float(np.sqrt(np.mean(e**2))), est


# ---------------------------------------------------------------- the model itself
def test_delta_u_is_the_plants_dead_time_term_away_from_zero_current() -> None:
    """With a narrow sign, Δu is what the plant's inverter takes off (commanded − applied)."""
    inv = Inverter(300.0, 1e-4, DEAD_TIME)
    rng = np.random.default_rng(3)
    for _ in range(50):
        i_ab = rng.normal(size=2) * 3.0
        u_ab = rng.normal(size=2) * 20.0  # inside the linear range: no clamping
        applied = inv.apply(u_ab[0], u_ab[1], i_ab[0], i_ab[1])
        du = delta_u_ab(i_ab[0], i_ab[1], V_ERR, 1e-9)
        assert np.allclose(u_ab - np.array(applied), du, atol=1e-6)


def test_excitation_counts_phase_zero_crossings() -> None:
    """0 at a steady current; one phase crossing zero is 1; a turn of the current is 6."""
    i0 = 1e-6
    assert excitation((2.0, 1.0), (2.0, 1.0), 0.05) == 0.0
    # i_a from −0.2 A to 0.2 A, i_b and i_c keep their signs
    assert excitation((-0.2, 1.0), (0.2, 1.0), i0) == pytest.approx(1.0, abs=1e-6)
    # i_α reversed: all three phases cross
    assert excitation((1.0, 0.0), (-1.0, 0.0), i0) == pytest.approx(3.0, abs=1e-6)
    turn = [(math.cos(a), math.sin(a)) for a in np.linspace(0.0, 2 * math.pi, 721)]
    total = sum(excitation(a, b, i0) for a, b in itertools.pairwise(turn))
    assert total == pytest.approx(6.0, abs=1e-3)


def test_v_err_variance_grows_only_with_sign_changes() -> None:
    """At a steady current the arrival adds only the floor's noise to V_err; at crossings more."""
    inv = InverterModel(True, 0.0, 0.0, 0.05, 1e-5, 4.0)
    assert inv.q_excess(0.0) == 0.0
    assert inv.q_window == pytest.approx(1e-5 * EXCITATION_FLOOR)
    assert inv.q_excess(1.0) == pytest.approx(1e-5 * (1.0 - EXCITATION_FLOOR))


def test_modes_and_configuration() -> None:
    auto = InverterModelConfig()
    assert resolve_mode(auto) == "off" and resolve_mode(auto, "exact") == "off"
    # auto never estimates, and fixes only a commissioned curve on a commanded log
    assert resolve_mode(auto, "commanded") == "off"
    assert resolve_mode(InverterModelConfig(v_err=2.5, r_inv=0.1), "commanded") == "off"
    known = InverterModelConfig(v_err=2.5, commissioned=True)
    assert resolve_mode(known, "commanded") == "fixed"
    assert resolve_mode(known, "exact") == "off" and resolve_mode(known) == "off"
    assert resolve_mode(InverterModelConfig(mode="fixed"), "commanded") == "fixed"
    assert InverterModel.from_config(auto) is None
    # the reader's per-period reconstruction is the applied voltage: no second model
    assert resolve_mode(known, "reconstructed") == "off"
    with pytest.raises(InvalidParameterError, match="commanded, exact, measured or reconstructed"):
        resolve_mode(auto, "average")


def test_auto_fixes_a_commissioned_inverter_file_only() -> None:
    """A nominal inverter file's values reach the configuration but ``auto`` stays off."""
    from mhe_qp.estimators.inverter_config import configure_inverter
    from mhe_qp.model.inverter import InverterParams

    nominal = InverterParams(dead_time=2e-6, v_dc=300.0)
    fitted = InverterParams(v_err=[5.0, 5.2, 5.4], r_inv=[0.1, 0.1, 0.1], i_smooth=[0.2] * 3)
    for inv, mode in ((nominal, "off"), (fitted, "fixed")):
        cfg = configure_inverter(EstimatorConfig(), inv, v_dc=None, ts=1e-4, from_duties=False)
        assert cfg.inverter_model.v_err == pytest.approx(6.0 if inv is nominal else 5.2)
        assert resolve_mode(cfg.inverter_model, "commanded") == mode
        assert resolve_mode(cfg.inverter_model, "measured") == "off"
    with pytest.raises(ConfigError, match=r"\[inverter_model\] i_smooth"):
        _config(**{"inverter_model.i_smooth": 0.0})
    with pytest.raises(ConfigError, match=r"\[inverter_model\] bogus: unknown key"):
        _config(**{"inverter_model.bogus": 1.0})
    with pytest.raises(InvalidParameterError, match=r"inverter_model\.p0_v_err"):
        InverterModel(True, p0_v_err=math.nan)
    # the φ-form has no V_err state: estimate is refused before anything is built
    cfg = _config(**{"mhe.formulation": "condensed", "inverter_model.mode": "estimate"})
    with pytest.raises(InvalidParameterError, match="fixed V_err"):
        check_config(cfg)


def test_the_ekf_route_is_the_ekf() -> None:
    """kind = ekf with the model (here V_err = 0) is the EKF's step to rounding."""
    cfg = _config(kind="ekf", **{"inverter_model.mode": "fixed", "inverter_model.v_err": 0.0})
    ekf_m = build_estimator(cfg)
    e = cfg.ekf
    ekf = Ekf(cfg.motor, 1e-4, q_diag=e.q_diag, r_var=e.r_var, p0_diag=e.p0_diag)
    rng = np.random.default_rng(1)
    th_true = 0.3 + 419.0 * 1e-4 * np.arange(400)
    i = np.column_stack([-np.sin(th_true), np.cos(th_true)]) + rng.normal(0, 0.02, (400, 2))
    u = np.column_stack([-np.sin(th_true), np.cos(th_true)]) * 43.0
    for est in (ekf_m, ekf):
        est.reset(0.3, 419.0)
    for k in range(400):
        a = ekf_m.step(i[k], u[k - 1])
        b = ekf.step(i[k], u[k - 1])
        assert abs(math.remainder(a[0] - b[0], 2 * math.pi)) < 1e-9 and abs(a[1] - b[1]) < 1e-6
        assert a[2] == b[2]


# ---------------------------------------------------------------- on drive logs
def test_speed_state_mhe_with_the_model(logs) -> None:
    """300 rpm: about 1° rms without the model, 0.2° fixed or estimated; V_err to 5 %.

    At 1000 rpm the ψ_f state absorbs much of the error (its q-axis part): 0.48° → 0.21°
    (mhe_qp/docs/inverter_model.md).
    """
    log = logs["dead_300"]
    off, _ = _theta_rms(_config(**{"inverter_model.mode": "off"}), log)
    fixed, _ = _theta_rms(
        _config(**{"inverter_model.mode": "fixed", "inverter_model.v_err": V_ERR}), log
    )
    est_rms, est = _theta_rms(_config(**{"inverter_model.mode": "estimate"}), log)
    assert off > 0.5  # the dead time costs the angle (0.03° on the exact voltage)
    assert fixed < 0.4 * off and est_rms < 0.4 * off
    assert est.x_k[est.model.v_err_index] == pytest.approx(V_ERR, rel=0.05)


def test_estimate_mode_costs_little_on_the_exact_voltage(logs) -> None:
    """No inverter error in the log: the estimated V_err stays near 0, θ rms within 5 %."""
    log = logs["exact"]
    off, _ = _theta_rms(_config(**{"inverter_model.mode": "off"}), log)
    on, est = _theta_rms(_config(**{"inverter_model.mode": "estimate"}), log)
    assert on <= 1.05 * off
    assert abs(est.x_k[est.model.v_err_index]) < 0.1 * V_ERR


def test_ekf_with_the_model(logs) -> None:
    """The EKF at 1000 rpm: 7° rms without the model, 0.3° fixed, 1.0° estimated (slower to
    learn V_err than the MHE: its current process noise q_i = 0.3 A² trusts each sample)."""
    log = logs["dead"]
    off, _ = _theta_rms(_config(kind="ekf"), log)
    fixed, _ = _theta_rms(
        _config(kind="ekf", **{"inverter_model.mode": "fixed", "inverter_model.v_err": V_ERR}),
        log,
    )
    est_rms, _ = _theta_rms(_config(kind="ekf", **{"inverter_model.mode": "estimate"}), log)
    assert off > 3.0
    assert fixed < 0.2 * off and est_rms < 0.2 * off


def test_phi_form_with_a_fixed_v_err(logs) -> None:
    """The condensed φ-form at 300 rpm: the fixed Δu on its input lowers the θ rms."""
    log = logs["dead_300"]
    base = {"mhe.formulation": "condensed"}
    off, _ = _theta_rms(_config(**base), log)
    cfg = _config(**base, **{"inverter_model.mode": "fixed", "inverter_model.v_err": V_ERR})
    on, est = _theta_rms(cfg, log)
    assert isinstance(est, InverterCorrected)
    assert on < 0.85 * off
