"""The before/after comparisons: the identical figures counted, each changed one listed."""

from __future__ import annotations

import json

from mhe_qp.scenarios.benchmarks import before_after_compare as cmp


def _battery(path, theta_rms: float, best: str, verdict: str) -> None:
    ests = {
        "EKF": {"theta_rms": 0.03, "theta_max": 0.1, "convergence_s": None},
        "MHE": {"theta_rms": theta_rms, "theta_max": 0.2, "convergence_s": 0.05},
    }
    doc = {
        "ekf_q_diag": [1, 2, 3, 4],
        "cases": [{"name": "170 rpm", "estimators": ests, "best": best}],
        "verdict": [{"target": "t", "value": verdict, "met": True}],
    }
    (path / "battery").mkdir(parents=True)
    (path / "battery" / "battery.json").write_text(json.dumps(doc))


def test_battery_counts_the_identical_figures_and_lists_the_changed_ones(tmp_path):
    before, after = tmp_path / "b", tmp_path / "a"
    _battery(before, 0.858, "MHE", "0.9×")
    _battery(after, 3.452, "EKF", "1.1×")
    lines = cmp.battery(before, after)
    assert "figures (case × estimator × metric): 4 identical, 1 changed" in lines
    assert "  170 rpm | MHE | theta_rms: 0.858 → 3.452" in lines
    assert "  170 rpm | best: MHE → EKF" in lines
    assert any(ln.startswith("  target 't': 0.9× (met True) → 1.1×") for ln in lines)
    assert lines[-1].endswith("none")  # no θ max crossed 30°
    same = cmp.battery(before, before)
    assert "figures (case × estimator × metric): 5 identical, 0 changed" in same


def test_bench_c_gives_the_change_of_instructions_per_step(tmp_path):
    for side, n in (("b", 697.6), ("a", 709.6)):
        (tmp_path / side).mkdir()
        rows = [{"formulation": "condensed", "horizon": 2, "real": "double", "instructions": n}]
        (tmp_path / side / "benchc.json").write_text(json.dumps({"rows": rows}))
    lines = cmp.bench_c(tmp_path / "b", tmp_path / "a")
    assert lines[1] == "condensed | 2 | double | 697.6 → 709.6 (+12.0)"


def test_estimate_compares_the_metrics_and_every_row(tmp_path):
    truth = {"theta_err_deg": {"rms": 0.0113, "max": 0.0368}, "speed_err_rpm": {"rms": 0.73}}
    for side, valid, last in (("b", 2497, "0.2"), ("a", 2206, "0.25")):
        d = tmp_path / side
        d.mkdir()
        (d / "est_x.json").write_text(json.dumps({"truth": truth, "valid": valid}))
        (d / "est_x.csv").write_text(f"t,theta_hat,omega_hat\n0,0.1,10\n1e-4,{last},11\n")
    (line,) = cmp.estimate(tmp_path / "b", tmp_path / "a", ("x",))[1:]
    assert line == "x | 0.0113 = | 0.0368 = | 0.7300 = | max |Δ| = 0.05 | 2497 → 2206"
    lines = cmp.estimate(tmp_path / "b", tmp_path / "b", ("x", "y"))
    assert lines[1].endswith("| bit-identical | 2497 → 2497")
    assert lines[2] == "y | refused on both sides"


def test_compare_names_the_rows_the_time_budget_cut(tmp_path):
    def row(solver: str, dev: float, note: str, correct: bool = True) -> dict:
        keys = {"formulation": "condensed", "solver": solver, "horizon": 2, "windows": 50}
        return {**keys, "max_deviation": dev, "correct": correct, "success_rate": 1.0, "note": note}

    sides = {
        "b": [row("osqp", 1e-6, ""), row("daqp", 1e-9, ""), row("piqp", 2e-7, "")],
        "a": [
            row("osqp", 3e-6, "budget: 35 windows"),
            row("daqp", 1e-9, ""),
            row("piqp", 5e-7, ""),
        ],
    }
    for side, rows in sides.items():
        (tmp_path / side).mkdir()
        (tmp_path / side / "compare.json").write_text(json.dumps({"results": rows}))
    lines = cmp.compare(tmp_path / "b", tmp_path / "a")
    assert lines[1] == "correct flag the same on 3 of 3 (3 correct after)"
    assert lines[2].startswith("largest deviation identical on 1 of 3; of the 2 others, 1 ran on")
