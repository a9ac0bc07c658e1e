"""Scenario files: every shipped one parses, bad ones raise named errors, the CLI runs one."""

from __future__ import annotations

import json

import pytest
from _helpers import tiny_scenario
from mhe_qp.scenarios.runner import (
    available_scenarios,
    build_estimator,
    load_scenario,
    run_scenario,
    write_outputs,
)

from mhe_qp.cli import main
from mhe_qp.errors import InvalidParameterError, ScenarioError
from mhe_qp.estimators.config import EstimatorConfig

GOOD = tiny_scenario(
    'name = "mhe"\nkind = "mhe"\nmhe.horizon = 2\n', 'name = "ekf"\nkind = "ekf"\n'
)


def test_every_paper_scenario_parses():
    names = available_scenarios()
    assert {f"fig{i}" for i in range(3, 10)} <= set(names)
    for n in names:
        sc = load_scenario(n)
        assert sc.estimators and sc.window[0] < sc.window[1] <= sc.config.duration
        for e in sc.estimators:  # and builds: a default that changed cannot break a figure
            assert build_estimator(e, sc.config.motor, sc.config.ts) is not None


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("bogus = 1\n" + GOOD, "bad.toml: bogus: unknown key"),
        (GOOD.replace("[drive]", "[drive]\nspeeed = 3"), r"\[drive\] speeed: unknown key"),
        (GOOD.replace('kind = "ekf"', 'kind = "ekf"\nhorizon = 3'), "'ekf': horizon: unknown key"),
        (GOOD.replace('kind = "ekf"', 'kind = "kalman"'), "'ekf'.*kind: Input should be 'mhe'"),
        (GOOD.replace("mhe.horizon = 2", "mhe.horizon = 2.5"), r"\[mhe\] horizon: .*integer"),
        (GOOD.replace("mhe.horizon = 2", 'mhe.float32 = "yes"'), r"\[mhe\] float32: .*bool"),
        (GOOD.replace('name = "tiny"', 'name = "../../x"'), "not a plain file name|name: String"),
        (GOOD.replace('name = "tiny"', 'name = "/abs/x"'), "name: String should match"),
        (GOOD.replace("window = [0.02, 0.05]", "window = [0.02, 9.0]"), "window: needs"),
        (GOOD.replace('closing = "true"', 'closing = "nope"'), "closing = 'nope'"),
        (GOOD.replace('name = "ekf"', 'name = "mhe"'), "duplicate estimator"),
        (GOOD.replace("duration = 0.05", "duration = -1"), "duration"),
        ("[motor]\nR = -1\n" + GOOD.replace('name = "tiny"\n', ""), "R"),
        ("not toml [", "invalid TOML"),
    ],
)
def test_bad_scenario_is_a_named_error(tmp_path, text, match):
    p = tmp_path / "bad.toml"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError, match=match):
        load_scenario(p)


def test_missing_scenario_lists_the_shipped_ones(tmp_path):
    with pytest.raises(ScenarioError, match="fig3"):
        load_scenario(tmp_path / "nothing.toml")


def test_run_writes_metrics_traces_and_plot(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(GOOD, encoding="utf-8")
    out = run_scenario(load_scenario(p))
    files = write_outputs(out, tmp_path / "out", None)
    m = json.loads((tmp_path / "out" / "tiny_metrics.json").read_text())
    assert set(m["estimators"]) == {"mhe", "ekf"}
    e = m["estimators"]["ekf"]
    assert set(e["theta_err_deg"]) == {"mean", "rms", "max"}
    assert isinstance(e["lost_control"], bool)
    assert m["window_s"] == [0.02, 0.05]
    assert any(f.suffix == ".png" for f in files) and any(f.suffix == ".npz" for f in files)


def test_result_figure_scales_error_axis_to_the_window_and_colours_are_distinct(tmp_path):
    import dataclasses
    import math

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from mhe_qp.scenarios.runner import result_figure, theta_error_limit

    from mhe_qp.drive import EstimatorTrace

    p = tmp_path / "tiny.toml"
    p.write_text(GOOD, encoding="utf-8")
    sc = load_scenario(p)
    run = run_scenario(sc).results[0]
    window = sc.window
    # known errors (el. deg) in place of the estimates: the largest one inside the window is
    # 10° (entered as −350°, so only a wrapped error gives it), a 40° transient lies outside
    # it and a NaN inside it is ignored; then the axis half-range is 1.2 × 10° = 12°
    inside = np.flatnonzero((run.t >= window[0]) & (run.t <= window[1]))
    outside = np.flatnonzero(run.t < window[0])
    errs = {"mhe": np.zeros(run.t.size), "ekf": np.zeros(run.t.size)}
    errs["mhe"][inside[3]] = -350.0
    errs["mhe"][inside[4]] = math.nan
    errs["ekf"][inside[5]] = -7.0
    errs["ekf"][outside[2]] = 40.0
    estimates = {
        nm: EstimatorTrace(run.theta + np.radians(e), run.omega, tr.status, tr.step_ns)
        for (nm, tr), e in zip(run.estimates.items(), errs.values(), strict=True)
    }
    r = dataclasses.replace(run, estimates=estimates)
    peak = 10.0
    assert theta_error_limit(r, window) == pytest.approx(12.0, abs=1e-9)
    assert theta_error_limit(r, None) is None
    fig = result_figure(r, "tiny", window)
    try:
        axes = fig.axes
        lo, hi = axes[2].get_ylim()
        assert lo == pytest.approx(-1.2 * peak) and hi == pytest.approx(1.2 * peak)
        for a in axes:
            colours = [matplotlib.colors.to_hex(line.get_color()) for line in a.get_lines()]
            assert len(colours) == len(set(colours)), colours
            spans = [q for q in a.patches if q.get_x() == pytest.approx(window[0])]
            assert spans, "metrics window not shaded"
        # the estimators keep their colour across panels; the currents use others
        est = {line.get_label(): line.get_color() for line in axes[2].get_lines()}
        cur = {line.get_color() for line in axes[3].get_lines()}
        assert not set(est.values()) & cur
    finally:
        plt.close(fig)


def test_cli_run_and_user_error_exit_code(tmp_path, capsys):
    p = tmp_path / "tiny.toml"
    p.write_text(GOOD, encoding="utf-8")
    with pytest.raises(SystemExit) as ok:
        main(["run", str(p), "--json", str(tmp_path / "m.json"), "--quiet"])
    assert ok.value.code in (0, None)
    assert json.loads((tmp_path / "m.json").read_text())["scenario"] == "tiny"
    bad = tmp_path / "bad.toml"
    bad.write_text("oops = 1\n", encoding="utf-8")
    with pytest.raises(SystemExit) as err:
        main(["run", str(bad)])
    assert err.value.code == 2
    assert "unknown key" in capsys.readouterr().err


def test_cli_run_table_not_truncated_in_a_pipe(tmp_path, capsys):
    p = tmp_path / "tiny.toml"
    p.write_text(GOOD, encoding="utf-8")
    with pytest.raises(SystemExit) as ok:
        main(["run", str(p), "--json", str(tmp_path / "m.json"), "--quiet"])
    assert ok.value.code in (0, None)
    cap = capsys.readouterr()
    for header in ("estimator", "closing", "θ rms", "speed rms (rpm)", "lowest rpm", "step (µs)"):
        assert header in cap.out, cap.out
    assert not any("…" in line for line in cap.out.splitlines()[1:])  # the title has t0 … t1
    assert "run closed by true: " in cap.err and "None" not in cap.err


def test_run_line_formats_times():
    from mhe_qp.cli.run import run_line

    r = {"closing": "mhe", "switch_time_s": 0.07490000000000001, "lost_time_s": None}
    r["real_time_factor"] = 0.8551
    assert run_line(r) == "run closed by mhe: switch at 0.0749 s, not lost, real-time factor 0.855"
    r.update(switch_time_s=None, lost_time_s=0.123456)
    assert run_line(r) == "run closed by mhe: no switch, lost at 0.1235 s, real-time factor 0.855"


def test_cli_study_horizon(tmp_path):
    with pytest.raises(SystemExit) as ok:
        main(
            [
                "study",
                "horizon",
                "--horizons",
                "0,2",
                "--rpm",
                "500",
                "--duration",
                "0.05",
                "--out",
                str(tmp_path),
            ]
        )
    assert ok.value.code in (0, None)
    s = json.loads((tmp_path / "horizon_study.json").read_text())
    assert [r["horizon"] for r in s["rows"]] == [0, 2, None]  # N = 0: the speed-state MHE's EKF
    assert (tmp_path / "horizon_study.png").exists()
    from mhe_qp.scenarios.study import horizon_study

    with pytest.raises(InvalidParameterError, match="between 1 and 500"):
        horizon_study([0], [500.0], estimator=EstimatorConfig(mhe={"formulation": "condensed"}))


def test_horizon_figure_integer_ticks_speed_error_and_ekf_legend():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mhe_qp.scenarios.study import horizon_figure

    def row(rpm, h, th, sp, us):
        return {"rpm": rpm, "horizon": h, "theta_err_deg": {"rms": th},
                "speed_err_rpm": {"rms": sp}, "step_us": {"median": us}}  # fmt: skip

    rows = [row(rpm, h, 0.1 / (h or 3), 0.5, 40.0 + (h or 0)) for rpm in (170.0, 1000.0)
            for h in (1, 2, None)]  # fmt: skip
    study = {"formulation": "condensed", "solver": "condensed-chol", "backend": "python"}
    fig = horizon_figure({**study, "rows": rows})
    try:
        theta, speed, step = fig.axes
        assert "speed" in speed.get_ylabel()
        for a in (theta, speed, step):
            assert list(a.get_xticks()) == [1, 2]
            labels = a.get_legend_handles_labels()[1]
            assert "EKF 170 rpm" in labels and "MHE 1000 rpm" in labels
        assert "EKF" not in theta.get_ylabel()
    finally:
        plt.close(fig)


def test_fig9_realistic_is_fig9_plus_dead_time_and_mismatch():
    """fig9_realistic parses, differs from fig9 only by its imperfections (no simulation)."""
    from mhe_qp.scenarios.lowspeed_study import CONDITIONS, _base, _condition, _estimators
    from mhe_qp.scenarios.runner import parse_scenario

    real, ideal = load_scenario("fig9_realistic"), load_scenario("fig9")
    c, c9 = real.config, ideal.config
    assert c.dead_time == pytest.approx(2e-6) and c9.dead_time == 0.0
    assert c.v_dc == 300.0 and c.ts == pytest.approx(1e-4)  # 6 V per leg, unmodelled
    m = c.controller_model
    assert pytest.approx(1.2 * c.motor.R) == m.R and pytest.approx(0.9 * c.motor.L) == m.L
    assert m.psi_f == pytest.approx(0.95 * c.motor.psi_f) and c9.model is None
    for k in ("speed_profile", "load_profile", "noise_std", "adc_lsb", "delay", "duration",
              "switch_rpm", "seed", "current_controller", "motor"):  # fmt: skip
        assert getattr(c, k) == getattr(c9, k), k
    assert real.mode == "each" and real.window == ideal.window
    assert [(e.name, e.config) for e in real.estimators] == [
        (e.name, e.config) for e in ideal.estimators
    ]
    assert "dead time" in real.description and "mismatch" in real.description
    # every condition of scenarios.lowspeed_study is a valid scenario
    base = _base()
    for _, frac, mism in CONDITIONS:
        for e in _estimators(base):
            sc = parse_scenario(_condition(base, frac, mism, e["name"], None), "study")
            assert sc.closing == e["name"] and sc.config.dead_time == pytest.approx(frac * 2e-6)
            assert (sc.config.model is not None) == mism


def test_an_estimator_file_with_its_own_motor_is_refused_in_a_scenario(tmp_path):
    """The estimators' motor is the scenario's: a file's other [motor] is refused, not dropped."""
    est = tmp_path / "est.toml"
    est.write_text('kind = "mhe"\n[motor]\nR = 1.0\nL = 0.002\npsi_f = 0.05\npole_pairs = 7\n')
    sc = tmp_path / "sc.toml"
    sc.write_text(GOOD.replace('name = "mhe"\nkind = "mhe"', 'name = "mhe"\nconfig = "est.toml"'))
    with pytest.raises(ScenarioError, match=r"\[motor\] other than the default"):
        load_scenario(sc)
