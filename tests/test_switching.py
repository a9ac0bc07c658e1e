"""The switching-level inverter and firmware (mhe_qp.drive.switching*, DESIGN §8)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mhe_qp.drive.firmware import Encoder, Modulator, PhaseAdc, clarke
from mhe_qp.drive.inverter_params import FirmwareParams, SwitchingParams
from mhe_qp.drive.sim import DriveConfig, simulate_drive
from mhe_qp.drive.switching import dead_time_delay, edge_events
from mhe_qp.drive.switching_check import (
    dead_time_formula_error,
    ideal_vs_zoh,
    rk4_reference_error,
)
from mhe_qp.errors import InvalidParameterError


def test_ideal_inverter_equals_the_zoh_model_one_period_at_a_time():
    r = ideal_vs_zoh(duration=0.05)
    assert r["one_step_a"] < 1e-4


def test_ideal_inverter_difference_is_the_pwm_term_that_vanishes_with_r():
    # the pulse shape's (R T_s / L)² term: R / 100 takes it down by 10⁴
    r = ideal_vs_zoh(duration=0.05, r_scale=0.01)
    assert r["one_step_a"] < 1e-8


@pytest.mark.parametrize("device", ["mosfet", "igbt"])
def test_dead_time_average_matches_design_formula(device):
    r = dead_time_formula_error(device, current_a=5.0, c_node=0.0)
    assert r["dead_time_v"] == pytest.approx(6.0)
    assert r["max_error_v"] < 1e-3


def test_node_capacitance_shortens_the_dead_time_error_by_half_the_swing():
    # 2.5 A into 1 nF swings 300 V in 120 ns: the legs whose current drives the node lose 60 ns
    r = dead_time_formula_error("igbt", current_a=5.0, c_node=1e-9)
    assert r["max_error_v"] == pytest.approx(300.0 * 60e-9 / 1e-4, rel=0.05)


def _deficit(events):
    """∫ (1 − level) over the dead time of an edge's node levels (s)."""
    t_prev, level, d = 0.0, 0.0, 0.0
    for t, lv in events:
        d += (t - t_prev) * (1.0 - level)
        t_prev, level = t, lv
    return d


def test_edge_delays_and_node_levels():
    td, c, v = 2e-6, 1e-9, 300.0
    assert dead_time_delay(-1.0, td, c, v) == td  # held by the diode
    assert dead_time_delay(3.0, td, c, v) == pytest.approx(0.5 * c * v / 3.0)  # full swing
    partial = dead_time_delay(0.1, td, c, v)  # 0.1 A swings 200 V within t_d
    assert partial == pytest.approx(td - 0.1 * td**2 / (2 * c * v))
    assert dead_time_delay(2.0, td, 0.0, v) == 0.0
    assert edge_events(-1.0, 0.0, td, c, v, 3e-3) == [(td, 1.0)]
    assert edge_events(3.0, 0.0, td, c, v, 3e-3) == [(pytest.approx(0.5 * c * v / 3.0), 1.0)]
    # a holding current that reaches zero half-way through lets the node swing then
    ev = edge_events(-0.05, 0.05 / 1e-6, td, 0.0, v, 3e-3)
    assert ev[0][0] == pytest.approx(1e-6) and ev[-1] == (td, 1.0)
    # the floating node with a stiff inductance: the constant-current partial swing
    ev = edge_events(0.1, 0.0, td, c, v, 1e3)
    assert _deficit(ev) == pytest.approx(partial, rel=0.02)
    assert all(0.0 <= lv <= 1.0 for _, lv in ev)


@pytest.mark.parametrize("device", ["mosfet", "igbt"])
def test_rk4_reference(device):
    # 4 periods from next to a zero crossing: 2e-4 A (MOSFET), 6e-4 A (IGBT) measured; the
    # node taken as a plain step at the edge's current cost 5e-3 A over 10 periods
    r = rk4_reference_error(device, periods=4, fine_s=4e-9)
    assert r["max_error_a"] < 1e-3


def test_modulator_compensation_and_counts():
    fw = FirmwareParams(dead_time_nominal=2e-6, comp_threshold_a=0.0)
    mod = Modulator(fw, 300.0, 1e-4, 100e6)
    d, u = mod.duties(30.0, -10.0, (1.0, -0.5, -0.5))
    assert all(abs(x * 5000 - round(x * 5000)) < 1e-9 for x in d)  # whole counts
    # the logged command is the duties' voltage without the compensation: the command itself
    assert u == pytest.approx((30.0, -10.0), abs=300.0 / 5000)
    d0, _ = Modulator(FirmwareParams(), 300.0, 1e-4, 100e6).duties(30.0, -10.0, (1, -0.5, -0.5))
    assert d[0] - d0[0] == pytest.approx(0.02, abs=2e-4)
    assert d[1] - d0[1] == pytest.approx(-0.02, abs=2e-4)


def test_adc_offset_gain_and_quantisation():
    fw = FirmwareParams(adc_bits=12, adc_range_a=20.0, adc_offset_a=(0.1, 0.0, 0.0))
    adc = PhaseAdc(fw, 0.0, 1, 0)
    (ma, mb, _mc), _ = adc.measure(0, 1.0, 0.0)
    lsb = 40.0 / 4096
    assert ma == pytest.approx(1.1, abs=lsb / 2)
    code = (ma + 20.0) / lsb
    assert abs(code - round(code)) < 1e-6  # on the ADC's code grid
    assert mb == pytest.approx(-0.5, abs=lsb / 2)


def test_encoder_quantises_the_mechanical_angle():
    enc = Encoder(1024, 4, 1e-4, 500.0)
    th, w = enc.read(0.3, 100.0)
    step = 2 * math.pi * 4 / 1024
    assert abs(th - 0.3) <= step / 2 + 1e-12
    assert w == 100.0


def test_switching_drive_runs_and_records_its_log():
    cfg = DriveConfig(
        duration=0.03,
        speed_profile=((0.0, 500.0),),
        startup="none",
        inverter="switching",
        dead_time=1e-6,
        firmware={"dead_time_nominal": 0.8e-6},
    )
    r = simulate_drive(cfg)
    sw = r.switching
    assert sw.d_abc.shape == (300, 3) and sw.u_true.shape == (300, 2)
    assert np.all((sw.d_abc >= 0) & (sw.d_abc <= 1))
    # the firmware's voltage misses the uncompensated 0.2 µs of dead time, Δt V_dc / T_s ≈ 0.6 V
    # (0.55 V measured), not more: without the 0.8 µs compensation it would miss 1.5 V
    err = np.abs(sw.u_true - r.u_ab)[50:]
    missed = (cfg.dead_time - cfg.firmware.dead_time_nominal) * cfg.v_dc / cfg.ts
    assert np.median(err) == pytest.approx(missed, rel=0.2)
    i_ab = np.array([clarke(*row) for row in sw.i_abc])
    assert np.allclose(i_ab, r.i_meas)


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"switching": {"r_on": -1.0}}, "DriveConfig.switching.r_on"),
        ({"switching": {"device": "gto"}}, "DriveConfig.switching.device"),
        ({"firmware": {"adc_gain": [1.0, 2.0, 1.0]}}, "DriveConfig.firmware.adc_gain"),
        ({"firmware": {"bits": 12}}, "DriveConfig.firmware.bits"),
        ({"inverter": "ideal"}, "DriveConfig.inverter"),
        ({"inverter": "switching", "adc_lsb": 0.01}, "adc_lsb"),
        ({"inverter": "switching", "dead_time": 2e-5}, "dead_time"),
        ({"inverter": "switching", "switching": {"clock_hz": 1e6}}, "switching.clock_hz"),
    ],
)
def test_bad_switching_settings_are_one_line_errors_naming_the_field(kw, field):
    with pytest.raises(InvalidParameterError) as exc:
        DriveConfig(**kw)
    msg = str(exc.value)
    assert field in msg and "\n" not in msg


def test_default_stays_the_average_model():
    assert DriveConfig().inverter == "average"
    assert simulate_drive(DriveConfig(duration=0.002, startup="none")).switching is None
    assert SwitchingParams.ideal().r_on == 0.0


def test_switching_battery_quick_form(capsys):
    from mhe_qp.scenarios.benchmarks import switching_battery as sb

    sb.main(["--quick", "--cases", "1"])
    out = capsys.readouterr().out
    for name in ("default, commanded", "default, exact", "EKF, commanded", "EKF, exact"):
        assert name in out
    for name in ("default, commanded, commissioned", "default, duties, commissioned"):
        assert name in out  # the case's inverter, commissioned at standstill
    case = sb.switching_case(1, quick=True)
    log, truth, motor, inverter, meta = case
    n = log["t"].size
    assert n == round(sb.QUICK_DURATION_S / inverter["ts"])
    for col in ("d_a", "d_b", "d_c", "v_dc", "i_a", "i_b", "i_c", "u_alpha_true"):
        assert log[col].shape == (n,)
    assert truth["theta_e"].shape == (n,) and motor.pole_pairs >= 2
    assert inverter["nominal"]["device"] == inverter["switching"].device
    # the same seed, the same case
    again = sb.switching_case(1, quick=True)
    assert np.array_equal(again.log["i_a"], log["i_a"]) and again.meta == meta


def test_battery_on_the_switching_inverter_runs_each_estimator_on_both_voltages():
    from mhe_qp.scenarios import battery as bt

    from mhe_qp.estimators.config import EstimatorConfig

    case = next(c for c in bt.cases(quick=True) if c.name == "170 rpm")
    case = bt.with_inverter(bt.with_seed(case, 1), "switching")
    assert case.config.inverter == "switching" and case.config.adc_lsb == 0.0
    short = bt.replace(case, config=bt.replace(case.config, duration=0.15))
    log = bt.make_log(short)
    assert log.u_true is not None and log.u_true.shape == log.u.shape
    assert bt.theta_bound(short, log) is None
    ekf = EstimatorConfig(kind="ekf")
    out = bt._run_case(bt._Job(short, {"ekf": ekf}, peers=False))
    assert {"ekf", f"ekf{bt.EXACT}"} <= set(out["results"])
    assert bt.with_inverter(case, "average") is case


def test_log_simulate_switching_writes_the_firmware_log(tmp_path):
    from mhe_qp.cli import main

    out = tmp_path / "sw.csv"
    argv = ["log", "simulate", "--switching", "--duration", "0.02", "-o", str(out)]
    argv += ["--dead-time", "2e-6", "--dead-time-nominal", "1.5e-6", "--exact-voltage"]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code in (0, None)
    head = out.read_text().splitlines()[0].split(",")
    for col in ("u_alpha", "i_alpha", "d_a", "d_b", "d_c", "v_dc", "i_a", "i_c", "u_beta_true"):
        assert col in head
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape == (200, len(head))


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--device", "gto"], "switching.device"),
        (["--dead-time", "2e-5"], "dead_time"),
        (["--switching-params", "/nonexistent.toml"], "cannot read"),
    ],
)
def test_log_simulate_switching_bad_input_is_one_line_and_writes_nothing(
    tmp_path, capsys, extra, needle
):
    from mhe_qp.cli import main

    out = tmp_path / "sw.csv"
    with pytest.raises(SystemExit) as exc:
        main(["log", "simulate", "--switching", "--duration", "0.01", "-o", str(out), *extra])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
    assert not out.exists()


def test_switching_params_file(tmp_path):
    from mhe_qp.logio.switchlog import load_switching_params

    f = tmp_path / "inv.toml"
    f.write_text('[switching]\ndevice = "igbt"\n[firmware]\nadc_offset_a = [0.01, 0.0, -0.01]\n')
    sw, fw = load_switching_params(f, {"v_ce0": 1.2}, {})
    assert sw.device == "igbt" and sw.v_ce0 == 1.2 and fw.adc_offset_a == (0.01, 0.0, -0.01)
    f.write_text("[power]\nx = 1\n")
    with pytest.raises(InvalidParameterError, match="unknown table"):
        load_switching_params(f)


def test_log_simulate_switching_flags_need_switching(tmp_path, capsys):
    from mhe_qp.cli import main

    out = tmp_path / "x.csv"
    with pytest.raises(SystemExit) as exc:
        main(["log", "simulate", "--dead-time", "1e-6", "-o", str(out)])
    assert exc.value.code == 2 and "--switching" in capsys.readouterr().err
    assert not out.exists()


SWEEP_SPEC = """\
mode = "grid"
seed = 1
duration = 0.12
inverter = "switching"
[switching]
device = "igbt"
[firmware]
dead_time_nominal = 1.5e-6
[conditions]
speed_rpm = 500.0
dead_time_s = 2e-6
[[estimators]]
name = "EKF"
kind = "ekf"
"""


def test_sweep_on_the_switching_inverter(tmp_path):
    from mhe_qp.studies.sweep import SweepError, load_spec, make_tasks, run_task

    f = tmp_path / "spec.toml"
    f.write_text(SWEEP_SPEC)
    spec, ests = load_spec(f)
    (task,) = make_tasks(spec, ests)
    assert task.drive["inverter"] == "switching"
    rows = {r["estimator"]: r for r in run_task(task)}
    assert set(rows) == {"EKF", "EKF, exact voltage"}
    assert all(not r["error"] and r["samples"] > 0 for r in rows.values())
    f.write_text(SWEEP_SPEC.replace('device = "igbt"', 'device = "igbt"\nr_on = -2.0'))
    with pytest.raises(SweepError, match=r"switching\.r_on"):
        load_spec(f)


def test_compensation_by_the_reference_current():
    kw = {
        "duration": 0.03,
        "speed_profile": ((0.0, 500.0),),
        "startup": "none",
        "inverter": "switching",
        "dead_time": 1e-6,
    }
    fw = {"dead_time_nominal": 1e-6, "comp_threshold_a": 0.2}
    by_meas = simulate_drive(DriveConfig(**kw, firmware=fw))
    by_ref = simulate_drive(DriveConfig(**kw, firmware={**fw, "comp_current": "reference"}))
    none = simulate_drive(DriveConfig(**kw))
    assert not np.array_equal(by_meas.switching.d_abc, by_ref.switching.d_abc)

    def err(r):
        return np.median(np.abs(r.switching.u_true - r.u_ab)[100:])

    # either way the compensation takes out at least a third of the voltage error
    assert err(by_meas) < 0.7 * err(none) and err(by_ref) < 0.7 * err(none)


def test_minimum_pulse_drops_short_pulses():
    from mhe_qp.drive.plant import Pmsm
    from mhe_qp.drive.switching import SwitchingInverter
    from mhe_qp.model.motor import MotorParams

    plant = Pmsm(MotorParams(), 1e-4)
    sw = SwitchingParams.ideal().model_copy(update={"t_min": 2e-6})
    inv = SwitchingInverter(plant, sw, 300.0, 1e-4, 0.0)
    # 1 µs high and 1 µs low pulses are dropped; 3 µs ones stay
    assert inv.effective_duties((0.01, 0.99, 0.03)) == [0.0, 1.0, 0.03]
    v = inv.period((0.01, 0.99, 0.5), 0.0)
    assert v[0] == pytest.approx(0.0, abs=1e-9) and v[1] == pytest.approx(300.0, abs=1e-9)
    assert v[2] == pytest.approx(150.0, abs=1e-9)


def test_fcs_mpc_on_the_switching_inverter_tracks_like_on_the_average_one():
    kw = {"duration": 0.08, "speed_profile": ((0.0, 800.0),), "startup": "none"}
    kw["current_controller"] = "mpc"
    avg = simulate_drive(DriveConfig(**kw))
    sw = simulate_drive(DriveConfig(**kw, inverter="switching"))
    assert not sw.lost_control
    assert abs(sw.rpm[-200:].mean() - avg.rpm[-200:].mean()) < 10.0
