"""Salient (interior PM) machines: the motor file, the dq plant, the refusals, MTPA."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from mhe_qp.cli import app, main
from mhe_qp.drive.plant import Pmsm
from mhe_qp.drive.plant_salient import SalientPmsm, make_plant, step_error
from mhe_qp.drive.salient_control import MtpaReference, mtpa_id
from mhe_qp.drive.salient_drive import SalientCase, simulate_salient
from mhe_qp.errors import InvalidParameterError, MotorFileError, SalientMotorError
from mhe_qp.estimators.config import EstimatorConfig
from mhe_qp.estimators.ekf import Ekf
from mhe_qp.estimators.ekf_salient import SALIENT_Q_DIAG, EkfSalient
from mhe_qp.estimators.factory import build_estimator, check_config
from mhe_qp.estimators.mhe_salient import MheSalient
from mhe_qp.estimators.multistart import MultiStart
from mhe_qp.model.motor import MotorParams

IPM = MotorParams(R=0.5, L_d=2e-3, L_q=5e-3, psi_f=0.08, pole_pairs=3, rated_rpm=3000.0, L=3.5e-3)


# ---------------------------------------------------------------- the motor file
def test_surface_motor_unchanged() -> None:
    m = MotorParams()
    assert (m.Ld, m.Lq, m.salient, m.saliency) == (m.L, m.L, False, 1.0)
    assert "L_d" not in m.to_dict()
    assert MotorParams.from_dict(m.to_dict()) == m


def test_salient_from_dict_mean_and_round_trip() -> None:
    data = {"R": 0.5, "L_d": 2e-3, "L_q": 5e-3, "psi_f": 0.08, "pole_pairs": 3}
    m = MotorParams.from_dict(data, required=("R", "L", "psi_f", "pole_pairs"))
    assert m.salient and pytest.approx(3.5e-3) == m.L and m.saliency == pytest.approx(2.5)
    assert MotorParams.from_dict(m.to_dict()) == m


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [({"L_d": 2e-3}, "'L_q'"), ({"L_q": 2e-3}, "'L_d'"), ({"L_d": -1.0, "L_q": 1e-3}, "'L_d'")],
)
def test_axis_inductances_checked(kwargs: dict, word: str) -> None:
    with pytest.raises(MotorFileError, match=word):
        MotorParams(**kwargs)


def test_motor_cli_salient(tmp_path, capsys) -> None:
    out = tmp_path / "ipm.toml"
    args = ["motor", "--pole-pairs", "3", "--R-ll", "1", "--Ld-ll", "4e-3", "--Lq-ll", "1e-2"]
    res = CliRunner().invoke(app, [*args, "--psi-f", "0.08", "--out", str(out)])
    assert res.exit_code == 0, res.output
    m = MotorParams.from_toml(out)
    assert (m.L_d, m.L_q, m.L) == pytest.approx((2e-3, 5e-3, 3.5e-3))
    with pytest.raises(SystemExit) as exc:
        main([*args, "--L-ll", "1e-3", "--psi-f", "0.08"])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and "not both" in err[0]


# ---------------------------------------------------------------- the plant
def test_plant_surface_case_matches_pmsm() -> None:
    m = MotorParams()
    a, b = SalientPmsm(m, 1e-4), Pmsm(m, 1e-4, integrator="rk4", substeps=40)
    for p in (a, b):
        p.reset(0.3, 400.0, 1.0, -2.0)
    for k in range(500):
        u = (30 * math.cos(0.04 * k), 30 * math.sin(0.04 * k))
        a.step(*u, 0.1)
        b.step(*u, 0.1)
    assert abs(a.i_a - b.i_a) + abs(a.i_b - b.i_b) < 1e-5
    assert abs(a.omega - b.omega) < 1e-5
    assert isinstance(make_plant(m, 1e-4), Pmsm)
    assert isinstance(make_plant(IPM, 1e-4), SalientPmsm)


def test_plant_steady_state_and_reluctance_torque() -> None:
    """The steady dq voltage of an operating point holds it; T_e has the reluctance term."""
    w = 600.0
    i_d, i_q = -3.0, 4.0
    u_d = IPM.R * i_d - w * IPM.Lq * i_q
    u_q = IPM.R * i_q + w * (IPM.Ld * i_d + IPM.psi_f)
    ts = 2e-6  # the zero-order hold's ripple shifts the sampled current by O(ω T_s |u| T_s / L)
    p = SalientPmsm(IPM, ts)
    p.reset(0.0, w, i_d, i_q)
    te = 1.5 * 3 * (0.08 * i_q + (2e-3 - 5e-3) * i_d * i_q)
    assert p.torque() == pytest.approx(te, rel=1e-12)
    for k in range(2000):
        th = w * (k + 0.5) * ts
        c, s = math.cos(th), math.sin(th)
        p.step(c * u_d - s * u_q, s * u_d + c * u_q, te)
    assert p.i_dq() == pytest.approx((i_d, i_q), abs=1e-4)
    assert p.omega == pytest.approx(w, abs=1e-4)


def test_plant_step_error_small() -> None:
    fine = {"reference_substeps": 64, "periods": 100}
    assert step_error(IPM, 1e-4, substeps=4, **fine) < 1e-5
    assert step_error(IPM, 1e-4, substeps=1, **fine) > step_error(IPM, 1e-4, substeps=4, **fine)


def test_surface_plant_refuses_salient_motor() -> None:
    with pytest.raises(InvalidParameterError, match="salient"):
        Pmsm(IPM, 1e-4)


# ---------------------------------------------------------------- refusals (item 2)
def _salient_file(tmp_path) -> str:
    p = tmp_path / "ipm.toml"
    p.write_text("R = 0.5\nL_d = 0.002\nL_q = 0.005\npsi_f = 0.08\npole_pairs = 3\n")
    return str(p)


def test_phi_form_refuses_salient_motor() -> None:
    from mhe_qp import formulations
    from mhe_qp.estimators.mhe import MheEstimator
    from mhe_qp.model.discrete import discretise

    with pytest.raises(SalientMotorError, match="surface motors"):
        discretise(IPM, 1e-4, 100.0, "exact")
    with pytest.raises(SalientMotorError, match="salient"):
        MheEstimator(formulations.paper.build, "kkt", 2, IPM, 1e-4, {}, "exact")
    with pytest.raises(SalientMotorError, match="EkfSalient"):
        Ekf(IPM, 1e-4)


@pytest.mark.parametrize(
    ("update", "word"),
    [
        ({}, "formulation 'nonlinear'"),
        ({"mhe": {"formulation": "paper"}}, "formulation 'paper'"),
        ({"kind": "ekf", "inverter_model": {"mode": "fixed"}}, "inverter_model.mode"),
        ({"kind": "ekf", "ekf": {"gate": 4.0}}, "ekf.gate"),
    ],
)
def test_factory_refuses_what_is_surface_only(update: dict, word: str) -> None:
    cfg = EstimatorConfig.model_validate({"motor": IPM.to_dict(), **update})
    with pytest.raises(SalientMotorError, match=word):
        build_estimator(cfg)
    with pytest.raises(SalientMotorError, match=word):
        check_config(cfg)


def test_factory_builds_active_flux_ekf() -> None:
    est = build_estimator(EstimatorConfig(kind="ekf", motor=IPM))
    assert isinstance(est, MultiStart) and isinstance(est.current, EkfSalient)
    assert est.Q[2, 2] == SALIENT_Q_DIAG[2]
    given = EstimatorConfig.model_validate(
        {"kind": "ekf", "motor": IPM.to_dict(), "ekf": {"q_diag": [1, 1, 1, 1]}}
    )
    assert build_estimator(given).Q[2, 2] == 1.0


def test_codegen_refuses_salient_motor(tmp_path, capsys) -> None:
    out = tmp_path / "gen"
    with pytest.raises(SystemExit) as exc:
        main(["codegen", "--motor", _salient_file(tmp_path), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and "salient" in err[0], err
    assert not out.exists()


# ---------------------------------------------------------------- MTPA, field weakening (item 3)
def test_mtpa_is_the_torque_per_ampere_optimum() -> None:
    i_s = 8.0
    beta = [math.pi / 2 + k * 1e-4 for k in range(15000)]
    torque = [(IPM.psi_f - (IPM.Lq - IPM.Ld) * i_s * math.cos(b)) * i_s * math.sin(b) for b in beta]
    b_best = beta[max(range(len(beta)), key=torque.__getitem__)]
    i_q = i_s * math.sin(b_best)
    assert mtpa_id(i_q, IPM) == pytest.approx(i_s * math.cos(b_best), abs=2e-3)
    assert mtpa_id(i_q, MotorParams()) == 0.0
    assert mtpa_id(-i_q, IPM) == mtpa_id(i_q, IPM) < 0


def test_field_weakening_keeps_the_voltage_margin() -> None:
    ref = MtpaReference(IPM, i_max=10.0, u_max=80.0, margin=0.9)
    w = 3000 * 2 * math.pi / 60 * 3  # rated speed, electrical (needs 75 V of back-EMF alone)
    i_d, i_q = ref(5.0, w)
    assert i_d < mtpa_id(5.0, IPM) and i_q == 5.0
    u = w * math.hypot(IPM.Lq * i_q, IPM.Ld * i_d + IPM.psi_f)
    assert u == pytest.approx(72.0, rel=1e-9)
    i_d, i_q = ref(8.0, w)  # the current limit then takes i_q down: less voltage
    assert math.hypot(i_d, i_q) == pytest.approx(10.0) and i_q < 8.0
    assert w * math.hypot(IPM.Lq * i_q, IPM.Ld * i_d + IPM.psi_f) < 72.0
    assert ref(8.0, 10.0) == (mtpa_id(8.0, IPM), 8.0)  # low speed: MTPA untouched


def _log(duration: float = 0.3, seed: int = 1) -> dict:
    m = replace(IPM, J=5e-4)
    case = SalientCase(
        m,
        duration=duration,
        speed_rpm=((0.0, 600.0), (0.13, 600.0), (0.17, 1500.0), (0.22, 1500.0), (0.27, -600.0)),
        load_nm=((0.0, 0.5), (0.02, 3.0), (0.2, 1.0)),
        seed=seed,
    )
    return simulate_salient(case)


def test_closed_loop_mtpa_at_rated_load() -> None:
    r = _log()
    k = np.searchsorted(r["t"], 0.125)  # 600 rpm under 3 N·m
    assert r["omega"][k] / 3 * 60 / (2 * math.pi) == pytest.approx(600.0, rel=0.03)
    assert r["torque"][k] == pytest.approx(3.0, rel=0.05)
    assert r["i_d"][k] == pytest.approx(mtpa_id(r["i_q"][k], IPM), abs=0.1)


# ---------------------------------------------------------------- the active-flux EKF (item 4)
def _theta_errors(est, r: dict) -> np.ndarray:
    est.reset(0.0, 0.0)
    th = np.zeros(len(r["t"]))
    for k in range(len(th)):
        up = (r["u_alpha"][k - 1], r["u_beta"][k - 1]) if k else (0.0, 0.0)
        th[k] = est.step((r["i_alpha"][k], r["i_beta"][k]), up)[0]
    e = np.degrees(np.angle(np.exp(1j * (th - r["theta"]))))
    fast = np.abs(r["omega"]) / 3 * 60 > 0.05 * 3000  # above 5 % of rated speed
    return e[(r["t"] >= 0.1) & fast]


def test_active_flux_ekf_tracks_salient_motor_where_surface_model_fails() -> None:
    r = _log()
    m = replace(IPM, J=5e-4)
    e = _theta_errors(EkfSalient(m, 1e-4), r)
    assert np.sqrt(np.mean(e**2)) < 0.3 and np.max(np.abs(e)) < 1.5
    surface = _theta_errors(Ekf(replace(m, L_d=None, L_q=None), 1e-4), r)
    assert np.sqrt(np.mean(surface**2)) > 3 * np.sqrt(np.mean(e**2))


def test_estimate_command_on_a_salient_log(tmp_path, capsys) -> None:
    """mhe-qp estimate: the active-flux EKF for kind ekf, one line and exit 2 for the MHE."""
    r = simulate_salient(SalientCase(replace(IPM, J=5e-4), duration=0.2, seed=2))
    log = tmp_path / "log.csv"
    names = ("t", "i_alpha", "i_beta", "u_alpha", "u_beta", "theta", "omega")
    rows = ["t,i_alpha,i_beta,u_alpha,u_beta,theta_e,omega_e"]
    rows += [",".join(repr(float(r[c][k])) for c in names) for k in range(len(r["t"]))]
    log.write_text("\n".join(rows) + "\n")
    motor = _salient_file(tmp_path)
    out = tmp_path / "est.csv"
    with pytest.raises(SystemExit) as exc:
        main(["estimate", "-i", str(log), "-o", str(out), "--motor", motor, "--estimator", "ekf"])
    assert exc.value.code in (0, None) and out.exists()
    # the estimate it writes tracks the rotor (0.09° rms measured after 0.1 s, SALIENT_Q_DIAG)
    est = np.genfromtxt(out, delimiter=",", names=True)
    assert np.allclose(est["t"], r["t"])
    e = np.degrees(np.angle(np.exp(1j * (est["theta_hat"] - r["theta"]))))[r["t"] >= 0.1]
    assert np.sqrt(np.mean(e**2)) < 0.3
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main(["estimate", "-i", str(log), "-o", str(tmp_path / "b.csv"), "--motor", motor])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and "surface motors" in err[0], err
    assert not (tmp_path / "b.csv").exists()


def test_active_flux_mhe_matches_the_ekf() -> None:
    """Same model, weights and a filtering prior: the MHE is the EKF's equal (DESIGN §7)."""
    r = _log(duration=0.15, seed=5)
    m = replace(IPM, J=5e-4)
    e_ekf = _theta_errors(EkfSalient(m, 1e-4), r)
    e_mhe = _theta_errors(MheSalient(m, 1e-4, horizon=2), r)
    rms = [float(np.sqrt(np.mean(e**2))) for e in (e_ekf, e_mhe)]
    assert rms[1] < 1.05 * rms[0] and rms[1] < 0.3, rms
    # sample by sample: 0.003° apart at most measured; the MHE weighting the currents as if
    # their variance were 5 r is 0.024° apart (and 7 % better in rms)
    assert np.max(np.abs(e_mhe - e_ekf)) < 0.01
    with pytest.raises(InvalidParameterError, match="horizon"):
        MheSalient(m, 1e-4, horizon=0)


@pytest.mark.parametrize("theta0", [2.0, -2.5])
def test_multistart_from_any_angle(theta0: float) -> None:
    """Started > 90° off, one EKF locks onto the mirror; four starts 90° apart do not."""
    m = replace(IPM, J=5e-4)
    case = SalientCase(m, duration=0.2, speed_rpm=((0.0, 600.0),), load_nm=((0.0, 1.0),))
    r = simulate_salient(replace(case, theta0=theta0, seed=6))
    single = _theta_errors(EkfSalient(m, 1e-4), r)
    multi = _theta_errors(MultiStart(lambda: EkfSalient(m, 1e-4)), r)
    assert np.sqrt(np.mean(single**2)) > 90.0  # the failure it exists for
    assert np.sqrt(np.mean(multi**2)) < 0.3
