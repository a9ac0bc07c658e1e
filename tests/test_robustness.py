"""``mhe-qp study robustness``: seeded, identical for 1 and 2 Dask workers, resumable, one-line
spec errors, the metrics on traces whose answer is known, the EKF as the speed-state MHE at N = 0.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from _helpers import spec_refusal

from mhe_qp.cli import main
from mhe_qp.studies.robustness import (
    RobustnessError,
    ekf_as_speed_state,
    load_spec,
    make_tasks,
    run_study,
)
from mhe_qp.studies.robustness_draw import draw_build, draw_run
from mhe_qp.studies.robustness_metrics import score

#: Four runs of one build, one estimator (the EKF's step: the quickest C build).
TINY = """\
seed = 7
runs = 4
runs_per_build = 4
duration = [0.2, 0.22]
switching_share = 0.0

[[estimators]]
name = "EKF"
kind = "ekf"
"""


@pytest.fixture(scope="module")
def c_cache(tmp_path_factory):
    pytest.importorskip("mhe_qp.codegen.binding")
    from mhe_qp.codegen.build import find_compiler
    from mhe_qp.codegen.errors import CompileError

    try:
        find_compiler()
    except CompileError:
        pytest.skip("no C compiler")
    folder = tmp_path_factory.mktemp("c_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MHE_QP_CACHE", str(folder))
        yield folder


@pytest.fixture
def tiny(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(TINY)
    return p


def _same(rows) -> list[dict]:
    """Rows with NaN as None (NaN != NaN)."""
    return [{k: None if isinstance(v, float) and math.isnan(v) else v for k, v in r.items()}
            for r in rows]  # fmt: skip


def _files(folder) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in sorted((folder / "runs").glob("run-*.parquet"))}


def test_one_and_two_dask_workers_write_identical_parquet(tiny, tmp_path, c_cache):
    pytest.importorskip("distributed")
    spec, ests = load_spec(tiny)
    one = run_study(spec, ests, tmp_path / "w1", workers=1)
    two = run_study(spec, ests, tmp_path / "w2", workers=2)
    assert one.ran == two.ran == 4 and len(one.rows) == 4
    assert _files(tmp_path / "w1") == _files(tmp_path / "w2")
    assert all(not r["error"] and math.isfinite(r["theta_rms_deg"]) for r in one.rows)


def test_interrupted_study_resumes_without_losing_or_duplicating_runs(tiny, tmp_path, c_cache):
    spec, ests = load_spec(tiny)
    out = tmp_path / "out"
    first = run_study(spec, ests, out, workers=0)
    files = sorted((out / "runs").glob("run-*.parquet"))
    assert len(files) == 4
    for f in files[1:3]:
        f.unlink()
    (out / "runs" / ".run-00002-x.parquet.99.tmp").write_bytes(b"half")  # a killed write
    again = run_study(spec, ests, out, workers=0)
    assert (again.done_before, again.ran) == (2, 2)
    assert _same(again.rows) == _same(first.rows) and [r["run"] for r in again.rows] == [0, 1, 2, 3]
    assert not list((out / "runs").glob(".*"))
    assert run_study(spec, ests, out, workers=0).ran == 0


def test_draws_come_from_the_seed_and_stay_in_their_ranges():
    spec, ests = load_spec(None)
    assert [t.key for t in make_tasks(spec, ests)[:5]] == [
        t.key for t in make_tasks(*load_spec(None))[:5]
    ]
    for group in range(16):
        b = draw_build(1, group)
        assert b == draw_build(1, group)
        assert 1 <= b.motor.pole_pairs <= 8 and 50e-6 <= b.ts <= 200e-6
        assert 24.0 <= b.v_dc <= 560.0 and 50.0 <= b.power_w <= 5000.0
        # the design is consistent: rated power from the back-EMF and the rated current
        w_r = b.motor.pole_pairs * b.motor.rated_rpm * 2 * math.pi / 60
        assert math.isclose(1.5 * b.motor.psi_f * w_r * b.i_rated, b.power_w, rel_tol=1e-9)
        d = draw_run(1, group, b, duration=(0.3, 0.6), mismatch=0.2, switching_share=0.5)
        assert all(0.8 <= v <= 1.2 for v in d.errors.values())
        assert d.drive.dead_time < 0.1 * b.ts and 0.3 <= d.drive.duration <= 0.6
    assert {draw_build(1, g).horizon for g in range(8)} == {1, 2, 3, 5, 8, 10, 15, 20}
    assert {draw_build(1, g).float32 for g in range(16)} == {False, True}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("runs = 0\n[[estimators]]\nname = 'e'\n", "runs"),
        ("duration = [0.1, 0.3]\n[[estimators]]\nname = 'e'\n", "duration"),
        ("mismatch = 0.9\n[[estimators]]\nname = 'e'\n", "mismatch"),
        ("speeds = 3\n[[estimators]]\nname = 'e'\n", "speeds"),
        ("seed = 1\n", "estimators"),
        ("[[estimators]]\nkind = 'ekf'\n", "needs a name"),
        ("[[estimators]]\nname = 'e'\nhorizon = 3\n", 'horizon = "drawn"'),
        ("[[estimators]]\nname = 'e'\nprecision = 'half'\n", "precision"),
        ("[[estimators]]\nname = 'e'\nmhe = {horizon = -1}\n", "estimators[0] (e): [mhe] horizon"),
        ("[[estimators]]\nname = 'e'\n[[estimators]]\nname = 'e'\n", "used twice"),
        ("[[estimators]]\nname = 'e'\nconfig = 'nope.toml'\n", "cannot read estimator file"),
        ("runs = [\n", "invalid TOML"),
    ],
)
def test_bad_specs_are_one_line_naming_the_field(tmp_path, text, message):
    msg = spec_refusal(tmp_path, load_spec, text, RobustnessError)
    assert message in msg, msg


def _trace(e_deg: np.ndarray, status=None, sigma_deg=None, ts=1e-4):
    n = e_deg.size
    theta = np.linspace(0.0, 50.0, n)
    th = theta + np.radians(e_deg)
    sth = None if sigma_deg is None else np.radians(sigma_deg)
    st = np.zeros(n, int) if status is None else status
    return (th, np.full(n, 100.0), st, sth, theta, np.full(n, 100.0), ts, 4)


def test_metrics_of_known_traces():
    n = 4000  # 0.4 s at 100 µs; metrics from sample 1000 on
    e = np.full(n, 0.2)
    e[2000:2090] = 10.0  # 9 ms off: not lost
    m = score(_trace(e))
    assert not m["lost_angle"] and not m["persistent_bias"] and m["samples"] == 3000
    assert math.isclose(m["bias_deg"], 0.2) and math.isclose(m["theta_max_deg"], 10.0)
    e[2000:2120] = 10.0  # 12 ms off: lost from t = 0.2 s
    status = np.zeros(n, int)
    status[2050:] = -4  # "lost" raised 5 ms after the onset
    m = score(_trace(e, status, np.full(n, 0.1)))
    assert m["lost_angle"] and math.isclose(m["lost_onset_s"], 0.2)
    assert math.isclose(m["lost_raised_s"], 0.005)
    assert m["n_tracking"] == 1050 and m["n_over_3sigma"] == 50 and m["n_over_5deg"] == 50
    low = np.zeros(n, int)
    low[2000:2200] = -3  # the same stretch while the trust signal says low speed
    m = score(_trace(e, low, np.full(n, 0.1)))
    assert m["lost_angle"] and not m["lost_outside_low_speed"] and m["low_speed_share"] > 0
    e[-1000:] = 0.6  # a bias over the last 0.1 s
    assert score(_trace(e))["persistent_bias"]
    e[3000] = np.nan  # a non-finite estimate counts as off
    assert score(_trace(e))["theta_max_deg"] == 180.0


def test_the_ekf_runs_as_the_speed_state_mhe_at_n0_in_c(c_cache):
    """Its C (the study's EKF) gives the Python EKF's angle (to rounding)."""
    from mhe_qp.drive import DriveConfig, simulate_drive
    from mhe_qp.estimators.config import EstimatorConfig, apply_overrides
    from mhe_qp.estimators.factory import build_estimator

    r = simulate_drive(
        DriveConfig(duration=0.1, speed_profile=((0.0, 800.0),), startup="none", theta0=1.0, seed=2)
    )
    u_prev = np.vstack([np.zeros((1, 2)), r.u_ab[:-1]])
    ekf = apply_overrides(EstimatorConfig(), {"kind": "ekf"})
    py = build_estimator(ekf, ts=1e-4)
    py.reset(0.0, 0.0)
    th_py = np.array(
        [py.step(i, u)[0] for i, u in zip(r.i_meas.tolist(), u_prev.tolist(), strict=True)]
    )
    c = build_estimator(ekf_as_speed_state(ekf), backend="c", ts=1e-4)
    c.reset(0.0, 0.0)
    th_c = c.run(r.i_meas, u_prev)[0]
    assert np.max(np.abs(np.angle(np.exp(1j * (th_c - th_py))))) < 1e-9


def test_cli_quick(tmp_path, capsys, c_cache):
    out = tmp_path / "q"
    with pytest.raises(SystemExit) as exc:
        main(["study", "robustness", "--quick", "--out", str(out), "--workers", "0"])
    cap = capsys.readouterr()
    assert (exc.value.code or 0) == 0, cap.err
    doc = json.loads((out / "robustness.json").read_text())
    assert doc["kind"] == "mhe-qp robustness" and doc["runs"] == 40
    names = [s["estimator"] for s in doc["summary"]]
    assert names == ["EKF", "default N=2", "default, N drawn"]
    assert all(s["runs"] == 40 for s in doc["summary"])
    for png in ("robustness_cdf.png", "robustness_horizon.png", "robustness_profile.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    assert "lost angle" in cap.out and "runs/min" in cap.out
    html = tmp_path / "report.html"  # mhe-qp report takes the study's folder, plots included
    with pytest.raises(SystemExit) as exc:
        main(["report", str(out), "--out", str(html)])
    assert (exc.value.code or 0) == 0
    page = html.read_text()
    assert "Monte Carlo robustness" in page and page.count("data:image/png") == 3
    with pytest.raises(SystemExit) as exc:  # the outputs of the finished runs, nothing run
        main(["study", "robustness", "--quick", "--out", str(out), "--finished-only"])
    assert (exc.value.code or 0) == 0 and "40 of 40 runs finished" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:  # a bad spec: one line, exit code 2
        bad = tmp_path / "bad.toml"
        bad.write_text("runs = -1\n[[estimators]]\nname = 'e'\n")
        main(["study", "robustness", str(bad), "--out", str(tmp_path / "b")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "runs" in err and err.count("\n") == 1
