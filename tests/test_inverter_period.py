"""The per-period inverter model: against the switching simulator, its fit, the reader, the CLI."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mhe_qp.cli import app
from mhe_qp.drive.firmware import Modulator, clarke
from mhe_qp.drive.inverter_params import FirmwareParams, SwitchingParams
from mhe_qp.drive.plant import Pmsm
from mhe_qp.drive.standstill import SwitchingStage, simulate_standstill
from mhe_qp.drive.switching import SwitchingInverter
from mhe_qp.logio.phases import duties_to_alpha_beta
from mhe_qp.logio.readers import open_log
from mhe_qp.model.inverter import InverterParams
from mhe_qp.model.inverter_period import (
    PeriodInverter,
    applied_voltage,
    duties_from_commanded,
    edge_delay,
)
from mhe_qp.model.motor import MotorParams
from mhe_qp.studies.commissioning import fit_standstill, make_plan
from mhe_qp.studies.commissioning import plan_csv as plan_text
from mhe_qp.studies.commissioning_period import fit_period_inverter, sensor_zero_and_gains

_SQ = math.sqrt(3.0) / 2.0


def _abc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.column_stack([a, -0.5 * a + _SQ * b, -0.5 * a - _SQ * b])


def test_edge_delay_limits() -> None:
    td, c, v = 2e-6, 1e-9, 300.0
    d = edge_delay(np.array([-1.0, 0.0, 1e-3, 1.0, 100.0]), td, c, v)
    assert d[0] == td and d[1] == td  # a holding current waits for the switch
    assert d[2] == pytest.approx(td - 0.5 * 1e-3 * td * td / (c * v))  # a slow swing
    assert d[3] == pytest.approx(0.5 * c * v / 1.0)  # a swing over within t_d: τ/2
    assert d[4] < 1e-8
    assert edge_delay(np.array([1.0]), td, 0.0, v)[0] == 0.0  # no capacitance: at once


@pytest.mark.parametrize("device", ["mosfet", "igbt"])
@pytest.mark.parametrize("current", [-4.0, 4.0])
def test_model_matches_switching_simulator_above_the_ripple(device: str, current: float) -> None:
    """One period at standstill: the model's pole voltages against the simulator's."""
    motor = MotorParams(R=0.5, L=5e-3, psi_f=0.05)
    ts, v_dc, td = 1e-4, 300.0, 2e-6
    sw = SwitchingParams(
        device=device, r_on=0.05, v_ce0=1.2, r_ce=0.05, v_f=1.0, r_f=0.04, c_node=1e-9,
        clock_hz=0.0,
    )  # fmt: skip
    i_ph = (current, -0.5 * current, -0.5 * current)
    plant = Pmsm(motor, ts)
    inv = SwitchingInverter(plant, sw, v_dc, ts, td)
    duties = (0.6, 0.45, 0.45)
    plant.reset(0.0, 0.0, *clarke(*i_ph))
    inv.period(duties, 0.0)
    plant.reset(0.0, 0.0, *clarke(*i_ph))
    v_sim = np.array(inv.period(duties, 0.0))
    i_next = _abc(np.array([plant.i_a]), np.array([plant.i_b]))
    if device == "mosfet":
        model = PeriodInverter(td, sw.c_node, 0.0, sw.r_on, 0.0, sw.r_on)
    else:
        model = PeriodInverter(td, sw.c_node, sw.v_ce0, sw.r_ce, sw.v_f, sw.r_f)
    u = applied_voltage(np.array([duties]), np.array([i_ph]), v_dc, ts, motor.L, model, i_next)
    u_sim = np.array(clarke(*v_sim))
    dead = td * v_dc / ts  # 6 V: what the model must get right
    assert np.max(np.abs(u[0] - u_sim)) < 0.01 * dead
    # without the dead time the model is a volt or more off: the check can fail
    plain = applied_voltage(
        np.array([duties]), np.array([i_ph]), v_dc, ts, motor.L, PeriodInverter(), i_next
    )
    assert np.max(np.abs(plain[0] - u_sim)) > 0.5


def test_duties_from_commanded_inverts_the_modulator() -> None:
    rng = np.random.default_rng(3)
    v_dc, ts, clock = 48.0, 1e-4, 1e8
    fw = FirmwareParams(dead_time_nominal=1e-6, comp_threshold_a=0.2)
    mod = Modulator(fw, v_dc, ts, clock)
    n = 400
    u_cmd = rng.uniform(-15.0, 15.0, size=(n, 2))
    i_abc = rng.normal(0.0, 0.5, size=(n, 3))
    d_true, u_log = np.empty((n, 3)), np.empty((n, 2))
    for k in range(n):
        i_used = i_abc[k - 1] if k else np.zeros(3)  # the current one period earlier
        d, u = mod.duties(*u_cmd[k], tuple(i_used))
        d_true[k], u_log[k] = d, u
    d = duties_from_commanded(u_log, i_abc, v_dc, ts, dead_time_nominal=1e-6, threshold=0.2, lag=1)
    count = 2.0 / (clock * ts)
    assert np.max(np.abs(d - d_true)) <= count * 1.01
    # the wrong lag misses the compensation where a current changes sign
    d0 = duties_from_commanded(u_log, i_abc, v_dc, ts, dead_time_nominal=1e-6, threshold=0.2, lag=0)
    assert np.max(np.abs(d0 - d_true)) > 10 * count


def _standstill_log(seed: int = 0):
    """A short standstill commissioning run on the switching inverter (IGBT, 100 V)."""
    motor = MotorParams(R=1.0, L=5e-3, psi_f=0.05)
    sw = SwitchingParams(
        device="igbt", v_ce0=1.0, r_ce=0.03, v_f=0.8, r_f=0.02, c_node=2e-9, clock_hz=1e8
    )
    stage = SwitchingStage(sw, 100.0, 2e-6)
    plan = make_plan(
        motor, 4.0, angles=6, levels=(0.06, 0.12, 0.25, 0.5, 1.0), settle_s=0.015,
        measure_s=0.005, off_s=0.01,
    )  # fmt: skip
    offsets, gains = (0.02, -0.01, 0.005), (1.02, 0.99, 1.0)
    log = simulate_standstill(
        plan, motor, stage, noise_std=0.003, offsets=offsets, gains=gains, seed=seed
    )
    return motor, stage, plan, log, (offsets, gains)


def _error_voltage(model: PeriodInverter, v_dc: float = 100.0, ts: float = 1e-4) -> float:
    """The model's error voltage well above the ripple (V): t_d V_dc / T + V_0."""
    return model.dead_time * v_dc / ts + model.v0_fwd


def _true_error_voltage(stage: SwitchingStage, ts: float = 1e-4) -> float:
    """The stage's: t_d V_dc / T + the mean of the IGBT's and the diode's constant drops (V)."""
    sw = stage.params
    return stage.dead_time * stage.v_dc / ts + 0.5 * (sw.v_ce0 + sw.v_f)


@pytest.fixture(scope="module")
def standstill():
    return _standstill_log()


def test_fit_recovers_the_dead_time_and_capacitance(standstill) -> None:
    motor, stage, plan, log, _ = standstill
    d = np.column_stack([log["d_a"], log["d_b"], log["d_c"]])
    i = np.column_stack([log["i_a"], log["i_b"], log["i_c"]])
    u = np.column_stack(duties_to_alpha_beta(log["d_a"], log["d_b"], log["d_c"], log["v_dc"]))
    i_ab = np.column_stack(clarke(log["i_a"], log["i_b"], log["i_c"]))
    lines = np.arange(log["t"].size) + 2
    curve = fit_standstill(log["t"], u, i_ab, lines, plan, InverterParams(device="igbt"))
    fit = fit_period_inverter(
        log["t"], d, i, log["v_dc"], plan, ts=1e-4, inductance=motor.L, curve=curve
    )
    # at one V_dc the dead time and the constant drop share the error voltage above the
    # ripple; their sum is what the steps determine, the capacitance the rounding at zero
    assert _error_voltage(fit.inverter) == pytest.approx(_true_error_voltage(stage), rel=0.03)
    assert fit.inverter.c_node == pytest.approx(stage.params.c_node, rel=0.25)
    # R takes the devices' resistance: between R and R + the larger device slope
    assert motor.R < fit.R < motor.R + 0.06
    assert fit.residual_rms_v < 0.1


def test_sensor_zero_and_gains_from_the_zero_sum(standstill) -> None:
    _, _, plan, log, (offsets, gains) = standstill
    i = np.column_stack([log["i_a"], log["i_b"], log["i_c"]])
    zero, rel = sensor_zero_and_gains(log["t"], i, plan)
    np.testing.assert_allclose(zero, offsets, atol=3e-3)  # the noise over the off window
    np.testing.assert_allclose(rel, np.array(gains) / np.mean(gains), atol=2e-3)
    # two sensors (i_c computed) carry no gain information: the test finds equal gains
    two = i.copy()
    two[:, 2] = -two[:, 0] - two[:, 1]
    _, rel2 = sensor_zero_and_gains(log["t"], two, plan)
    assert np.ptp(rel2) < 1e-9


def _write_csv(path: Path, cols: dict[str, np.ndarray]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        w.writerows(zip(*[np.asarray(v).tolist() for v in cols.values()], strict=True))


def test_identify_writes_the_model_and_the_reader_applies_it(tmp_path: Path, standstill) -> None:
    motor, stage, plan, log, _ = standstill
    run = CliRunner()
    plan_csv = tmp_path / "plan.csv"
    motor_toml = tmp_path / "motor.toml"
    motor_toml.write_text(f"R = {motor.R}\nL = {motor.L}\npsi_f = {motor.psi_f}\n")
    plan_csv.write_text(plan_text(plan))
    log_csv = tmp_path / "run.csv"
    _write_csv(
        log_csv, {k: log[k] for k in ("t", "i_a", "i_b", "i_c", "d_a", "d_b", "d_c", "v_dc")}
    )
    inv = tmp_path / "inverter.toml"
    base = tmp_path / "nominal.toml"
    base.write_text('device = "igbt"\nv_ce0 = 1.0\nr_ce = 0.03\nv_f = 0.8\nr_f = 0.02\n')
    args = ["identify", "inverter", "fit", str(log_csv), "--plan", str(plan_csv),
            "--inverter", str(base)]  # fmt: skip
    res = run.invoke(app, [*args, "-o", str(inv), "--motor", str(motor_toml)])
    assert res.exit_code == 0, res.output
    params = InverterParams.from_toml(inv)
    assert params.period_model is not None
    assert _error_voltage(params.period_model) == pytest.approx(
        _true_error_voltage(stage), rel=0.03
    )
    assert params.period_inductance == motor.L
    # without the motor's L the model is left out, and the output says why
    res = run.invoke(app, [*args, "-o", str(tmp_path / "no_l.toml")])
    assert "no per-period model: give --motor" in res.output
    assert InverterParams.from_toml(tmp_path / "no_l.toml").period_model is None

    # the reader turns the duties into the applied voltage, the same in any block size
    def read(block: int):
        with open_log(log_csv, inverter=params, motor=motor, block_bytes=block) as s:
            chunks = list(s)
            kind = s.voltage_kind
        return kind, np.concatenate([c.u for c in chunks]), np.concatenate([c.i for c in chunks])

    kind, u_big, i_big = read(1 << 22)
    _, u_small, i_small = read(4096)
    assert kind == "reconstructed"
    np.testing.assert_array_equal(u_big, u_small)
    np.testing.assert_array_equal(i_big, i_small)
    # it is the model on the currents without the sensors' zero and gains
    assert params.i_gain is not None
    raw = np.column_stack([log["i_a"], log["i_b"], log["i_c"]])
    clean = (raw - np.asarray(params.i_offset)) / np.asarray(params.i_gain)
    i_ab = np.column_stack(clarke(*clean.T))
    i3 = _abc(*i_ab.T)
    d = np.column_stack([log["d_a"], log["d_b"], log["d_c"]])
    want = applied_voltage(d, i3, log["v_dc"], 1e-4, motor.L, params.period_model)
    np.testing.assert_allclose(u_big, want, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(i_big, i_ab, atol=1e-9)
    plain_i = np.column_stack(clarke(log["i_a"], log["i_b"], log["i_c"]))
    assert np.max(np.abs(i_big - plain_i)) > 0.01  # the gains and zero were removed
    plain = np.column_stack(duties_to_alpha_beta(log["d_a"], log["d_b"], log["d_c"], log["v_dc"]))
    assert np.sqrt(np.mean((u_big - plain) ** 2)) > 1.0


def test_the_commissioning_tried_without_a_drive(tmp_path: Path, capsys) -> None:
    """plan → simulated commissioning log → fit → a running log read with the model."""
    from _helpers import run_cli

    from mhe_qp.logio.commissioning_log import COLUMNS

    motor = tmp_path / "motor.toml"
    motor.write_text("R = 1.0\nL = 0.005\npsi_f = 0.08\npole_pairs = 4\nJ = 0.0005\n")
    stage = tmp_path / "stage.toml"
    stage.write_text(
        '[switching]\ndevice = "igbt"\nc_node = 2e-9\n'
        "[firmware]\nadc_offset_a = [0.02, -0.01, 0.0]\nadc_gain = [1.02, 0.99, 1.0]\n"
    )
    plan = tmp_path / "plan.csv"
    sim = ["log", "simulate", "--switching", "--switching-params", stage, "--dead-time", "2e-6",
           "--vdc", "100", "--motor", motor]  # fmt: skip
    steps = [
        ["identify", "inverter", "plan", "--motor", motor, "--current", "4", "--angles", "6",
         "--levels", "0.06,0.25,1", "--settle", "0.015", "--measure", "0.005", "--off", "0.01",
         "-o", plan],
        [*sim, "--plan", plan, "-o", tmp_path / "comm.csv"],
        ["identify", "inverter", "fit", tmp_path / "comm.csv", "--plan", plan, "--motor", motor,
         "-o", tmp_path / "inv.toml"],
        [*sim, "--duration", "0.05", "--speed", "300", "-o", tmp_path / "run.csv"],
    ]  # fmt: skip
    for argv in steps:
        code, _, err = run_cli(argv, capsys)
        assert code == 0, err
    header = (tmp_path / "comm.csv").read_text().splitlines()[0]
    assert tuple(header.split(",")) == COLUMNS
    inv = InverterParams.from_toml(tmp_path / "inv.toml")
    assert inv.period_model is not None and inv.i_gain is not None
    assert inv.i_gain[0] / inv.i_gain[1] == pytest.approx(1.02 / 0.99, rel=2e-3)
    # the running log has u_alpha, u_beta and the duties: with the model the duties are read
    # and its three sensors' currents (their gains known) before its i_alpha, i_beta
    with open_log(tmp_path / "run.csv", inverter=inv) as s:
        assert (s.voltage_source, s.voltage_kind) == ("duties", "reconstructed")
        assert s.current_source == "abc"
        list(s)
        assert s.abc_sum.corrected and s.abc_sum.rms < 0.2 * s.abc_sum.phase_rms
    with open_log(tmp_path / "run.csv") as s:  # without it, the logged u_alpha, u_beta
        first = next(iter(s))
    logged = np.loadtxt(tmp_path / "run.csv", delimiter=",", skiprows=1, max_rows=3)
    np.testing.assert_allclose(first.u[:3], logged[:, 1:3])
    # --plan without --switching: one line
    code, _, err = run_cli(["log", "simulate", "--plan", plan, "-o", tmp_path / "x.csv"], capsys)
    assert code == 2 and "--switching" in err and not (tmp_path / "x.csv").exists()
