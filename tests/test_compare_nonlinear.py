"""`mhe-qp compare` on the nonlinear (speed-state) formulation: its recorded RTI QPs."""

import json

import numpy as np
import pytest
from _helpers import run_cli as cli
from mhe_qp.solvers_compare.harness import (
    CompareConfig,
    compare_formulations,
    nonlinear_qps,
    run_compare,
)

import mhe_qp.estimators.speed_mhe as speed_mhe
from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.config import NonlinearConfig
from mhe_qp.solvers import SOLVERS, SolverSettings, solve

#: The 4-state random-walk model with the covariances the speed-state MHE had before ψ_f and
#: T_L became its default (DAQP does not solve the default's QPs: weights up to 1/q_ψ = 1e11).
RANDOM_WALK = {
    "flux_state": False,
    "load_state": False,
    "q_diag": (0.003, 0.003, 1e-6, 50.0),
    "p0_diag": (0.1, 0.1, 10.0, 200.0),
    "gate": 0.0,
}


def _arrays(qp):
    return [qp.P.indptr, qp.P.indices, qp.P.data, qp.q, qp.A.indptr, qp.A.indices, qp.A.data]


def test_nonlinear_is_in_all_after_the_qp_formulations():
    names = compare_formulations()
    assert names[-1] == "nonlinear" and names[0] == "paper"
    assert "nonlinear" in CompareConfig().formulations


def test_small_sweep_nonlinear_rows(tmp_path, capsys):
    js = tmp_path / "c.json"
    solvers = ["kkt-ldl", "kkt-banded", "osqp", "condensed-chol", "kkt"]
    argv = ["compare", "--horizons", "1,2", "--formulations", "nonlinear", "--windows", "4"]
    argv += ["--repeats", "1", "--solvers", ",".join(solvers), "--json", str(js)]
    code, out, _ = cli(argv, capsys)
    assert code == 0
    assert "nonlinear" in out
    doc = json.loads(js.read_text())
    rows = {(r["solver"], r["horizon"]): r for r in doc["results"]}
    assert {r["formulation"] for r in doc["results"]} == {"nonlinear"}
    for n in (1, 2):
        for s in ("kkt-ldl", "kkt-banded", "osqp"):
            r = rows[(s, n)]
            assert r["correct"] and r["success_rate"] == 1.0 and r["windows"] == 4, r
            assert r["max_deviation"] <= r["tolerance"]
            assert r["build_time_us"]["median"] > 0
        assert rows[("kkt-ldl", n)]["max_deviation"] == 0.0  # the reference's own method
        # the window's θ and ω beyond the prior have no cost of their own: P is singular
        assert rows[("kkt", n)]["success_rate"] == 0.0
        assert ("condensed-chol", n) not in rows  # equality QPs: skipped, not dropped silently
    skipped = {(s["solver"], s["horizon"]) for s in doc["meta"]["skipped"]}
    assert skipped == {("condensed-chol", 1), ("condensed-chol", 2)}


def test_recorded_qps_are_the_estimators(monkeypatch):
    """The recorded QPs are the very objects the estimator hands to the registry."""
    handed = []

    def recording_solve(qp, *args, **kwargs):
        handed.append(qp)
        return solve(qp, *args, **kwargs)

    monkeypatch.setattr(speed_mhe, "solve", recording_solve)
    cfg = CompareConfig(horizons=[3], windows=6, formulations=["nonlinear"])
    rec = nonlinear_qps(cfg, 3)
    # samples 1 … N fill the window (N QPs), then one QP per recorded sample
    assert len(handed) == 3 + cfg.windows
    assert all(a is b for a, b in zip(rec.qps, handed[3:], strict=True))
    nl = NonlinearConfig()  # the default model: [i_α, i_β, θ, ω] + ψ_f + T_L
    nx = 4 + nl.flux_state + nl.load_state
    for qp, x, x_k in zip(rec.qps, rec.x, rec.x_k, strict=True):
        assert qp.kind.value == "equality"
        assert qp.n == 4 * nx + 3 * nx  # x_s … x_k and w_s … w_{k−1}: every state noisy
        sol = solve(qp, "kkt-ldl", SolverSettings())
        assert sol.found
        np.testing.assert_allclose(sol.x, x, rtol=0, atol=1e-12 * max(1.0, np.abs(x).max()))
        np.testing.assert_array_equal(x[3 * nx : 4 * nx], x_k)  # the estimator's output
    assert len({qp.A.data.tobytes() for qp in rec.qps}) == cfg.windows  # relinearised


def test_recording_is_deterministic():
    cfg = CompareConfig(horizons=[2], windows=5, formulations=["nonlinear"])
    a, b = nonlinear_qps(cfg, 2), nonlinear_qps(cfg, 2)
    for qa, qb in zip(a.qps, b.qps, strict=True):
        for x, y in zip(_arrays(qa), _arrays(qb), strict=True):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(qa.l, qb.l)
    other = nonlinear_qps(CompareConfig(horizons=[2], windows=5, seed=1), 2)
    assert not np.array_equal(a.qps[0].q, other.qps[0].q)


def test_recorded_qps_are_the_formulations_not_the_startup_models():
    """The tracking run starts at the truth: no start-up model (its QPs are another model's),
    as no ψ_f hold and no mirror start; the recorded windows are those of the run without."""
    cfg = CompareConfig(horizons=[2], windows=5, formulations=["nonlinear"])
    without = CompareConfig(
        horizons=[2], windows=5, formulations=["nonlinear"],
        weights={"nonlinear": {"startup_s": 0.0}},
    )  # fmt: skip
    for qa, qb in zip(nonlinear_qps(cfg, 2).qps, nonlinear_qps(without, 2).qps, strict=True):
        for x, y in zip(_arrays(qa), _arrays(qb), strict=True):
            np.testing.assert_array_equal(x, y)


@pytest.mark.skipif("qpsolvers:daqp" not in SOLVERS, reason="qpsolvers' DAQP not installed")
def test_osqp_does_not_change_what_the_next_backend_solves():
    """OSQP's update rebinds the data of the A it was set up with; a later backend is unaffected."""
    cfg = CompareConfig(
        horizons=[1],
        solvers=["osqp", "qpsolvers:daqp"],
        formulations=["nonlinear"],
        windows=6,
        repeats=1,
        weights={"nonlinear": RANDOM_WALK},
    )
    rows = {r.solver: r for r in run_compare(cfg).results}
    assert rows["osqp"].correct
    assert rows["qpsolvers:daqp"].correct, rows["qpsolvers:daqp"]


def test_nonlinear_options():
    base = nonlinear_qps(CompareConfig(horizons=[1], windows=2), 1)
    cfg = CompareConfig(horizons=[1], windows=2, weights={"nonlinear": {"r_var": 0.04}})
    assert not np.array_equal(nonlinear_qps(cfg, 1).qps[0].P.data, base.qps[0].P.data)
    with pytest.raises(InvalidParameterError, match=r"has no option.*bogus"):
        CompareConfig(horizons=[1], weights={"nonlinear": {"bogus": 1.0}})
    with pytest.raises(InvalidParameterError, match="iterations"):
        CompareConfig(horizons=[1], weights={"nonlinear": {"iterations": 2}})
    with pytest.raises(InvalidParameterError, match="r_var"):
        CompareConfig(horizons=[1], weights={"nonlinear": {"r_var": -1.0}})


def test_config_file_nonlinear_table_reaches_compare(tmp_path, capsys):
    toml = tmp_path / "est.toml"
    toml.write_text('[mhe]\nformulation = "nonlinear"\nhorizon = 2\n[nonlinear]\nr_var = 0.04\n')
    js = tmp_path / "c.json"
    argv = ["compare", "--config", str(toml), "--horizons", "1", "--formulations", "nonlinear"]
    argv += ["--windows", "2", "--repeats", "1", "--solvers", "kkt-ldl", "--json", str(js)]
    code, _, err = cli(argv, capsys)
    assert code == 0, err
    weights = json.loads(js.read_text())["meta"]["settings"]["weights"]
    assert weights["nonlinear"]["r_var"] == 0.04 and "iterations" not in weights["nonlinear"]
