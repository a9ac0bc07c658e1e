"""mhe-qp sweep: seeded runs on Dask, identical for 1 and 2 workers, resumable, atomic."""

import json

import pytest
from _helpers import run_cli, spec_refusal

from mhe_qp.studies.sweep import (
    SweepError,
    load_spec,
    make_tasks,
    read_results,
    run_sweep,
    summarise,
)

TINY = """\
mode = "grid"
seed = 3
duration = 0.15
theta0 = 1.0

[conditions]
speed_rpm = [300.0, 1000.0]
r_error = [1.0, 1.3]
seed = [1, 2]

[[estimators]]
name = "EKF"
kind = "ekf"
"""


@pytest.fixture
def tiny(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(TINY)
    return p


def _strip(rows):
    return [dict(r.items()) for r in rows]


def test_one_and_two_dask_workers_give_the_same_rows(tiny, tmp_path):
    pytest.importorskip("distributed")
    spec, ests = load_spec(tiny)
    one = run_sweep(spec, ests, tmp_path / "w1", workers=1)
    two = run_sweep(spec, ests, tmp_path / "w2", workers=2)
    assert one.tasks == 8 and one.ran == 8 and len(one.rows) == 8
    assert _strip(one.rows) == _strip(two.rows)
    # and the same without Dask
    assert _strip(run_sweep(spec, ests, tmp_path / "w0", workers=0).rows) == _strip(one.rows)


def test_interrupted_sweep_resumes_without_redoing_finished_runs(tiny, tmp_path):
    spec, ests = load_spec(tiny)
    out = tmp_path / "out"
    first = run_sweep(spec, ests, out, workers=0)
    files = sorted((out / "runs").glob("run-*.parquet"))
    assert len(files) == 8
    for f in files[2:5]:
        f.unlink()
    (out / "runs" / ".run-00009-x.parquet.1234.tmp").write_bytes(b"half")  # a killed write
    again = run_sweep(spec, ests, out, workers=0)
    assert (again.done_before, again.ran) == (5, 3)
    assert again.rows == first.rows
    assert not list((out / "runs").glob(".*"))
    assert run_sweep(spec, ests, out, workers=0).ran == 0


def test_a_changed_spec_does_not_reuse_old_runs(tiny, tmp_path):
    from mhe_qp.logio.outputs import FolderNotOwnedError

    spec, ests = load_spec(tiny)
    out = tmp_path / "out"
    run_sweep(spec, ests, out, workers=0)
    tiny.write_text(TINY.replace("seed = 3", "seed = 3\ntheta0 = 0.5").replace("theta0 = 1.0", ""))
    spec2, ests2 = load_spec(tiny)
    with pytest.raises(FolderNotOwnedError, match="another sweep spec"):  # its runs are kept
        run_sweep(spec2, ests2, out, workers=0)
    assert len(read_results(out)) == 8
    res = run_sweep(spec2, ests2, tmp_path / "out2", workers=0)
    assert res.ran == 8 and len(res.rows) == 8


def test_monte_carlo_points_come_from_the_seed(tmp_path):
    p = tmp_path / "mc.toml"
    p.write_text(
        'mode = "montecarlo"\nseed = 5\nsamples = 4\n[conditions]\nspeed_rpm = [200.0, 900.0]\n'
        'load_nm = {choices = [0.0, 1.0]}\n[[estimators]]\nname = "EKF"\nkind = "ekf"\n'
    )
    a = make_tasks(*load_spec(p))
    b = make_tasks(*load_spec(p))
    assert [t.point for t in a] == [t.point for t in b]
    assert all(200 <= t.point["speed_rpm"] <= 900 for t in a)
    assert len({t.point["seed"] for t in a}) == 4


def test_summary_per_estimator():
    rows = [
        {"estimator": "a", "run": j, "theta_rms_deg": v, "lost_angle": j == 2, "error": ""}
        for j, v in enumerate([1.0, 2.0, 30.0])
    ]
    (s,) = summarise(rows)
    assert s["theta_rms_median_deg"] == 2.0 and s["theta_rms_worst_deg"] == 30.0
    assert s["worst_run"] == 2 and s["lost_share"] == pytest.approx(1 / 3)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('mode = "grid"\n', "estimators"),
        ('[conditions]\nspeed = 1\n[[estimators]]\nname = "e"\n', "unknown condition"),
        ('[conditions]\nnoise_std = -1.0\n[[estimators]]\nname = "e"\n', "must be >= 0"),
        ('[[estimators]]\nkind = "ekf"\n', "needs a name"),
        ('[[estimators]]\nname = "e"\nmhe = {horizon = -1}\n', "estimators[0] (e): [mhe] horizon"),
        ('[[estimators]]\nname = "e"\nconfig = "nope.toml"\n', "cannot read estimator file"),
        ("mode = [\n", "invalid TOML"),
    ],
)
def test_bad_specs_are_one_line(tmp_path, text, message):
    msg = spec_refusal(tmp_path, load_spec, text, SweepError)
    assert message in msg, msg


def test_cli_sweep_summary_plots_and_errors(tiny, tmp_path, capsys):
    out = tmp_path / "res"
    code, stdout, err = run_cli(["sweep", str(tiny), "--out", str(out), "--workers", "0"], capsys)
    assert code == 0, err
    assert "θ rms median" in stdout and "EKF" in stdout and "runs/min" in stdout
    assert json.loads((out / "summary.json").read_text())["swept"] == [
        "speed_rpm",
        "r_error",
        "seed",
    ]
    assert (out / "theta_rms_vs_r_error.png").read_bytes()[:4] == b"\x89PNG"
    assert len(read_results(out)) == 8
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.txt").write_text("mine")
    code, _, err = run_cli(["sweep", str(tiny), "--out", str(tmp_path / "other")], capsys)
    assert code == 2 and "did not write" in err and err.count("\n") == 1
    code, _, err = run_cli(["sweep", str(tiny), "--out", str(out), "--workers", "-1"], capsys)
    assert code == 2 and "--workers" in err


def test_an_interrupted_sweep_keeps_its_finished_runs_intact(tiny, tmp_path, monkeypatch):
    import pyarrow.parquet as pq

    import mhe_qp.studies.sweep as sweep

    spec, ests = load_spec(tiny)
    out = tmp_path / "out"
    real = sweep.run_task
    calls = []

    def flaky(task):
        calls.append(task.index)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real(task)

    monkeypatch.setattr(sweep, "run_task", flaky)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, ests, out, workers=0)
    files = sorted((out / "runs").iterdir())
    assert [f.name.startswith("run-") for f in files] == [True] * 3  # no temporary files
    for f in files:
        assert pq.read_table(f).num_rows == 1
    monkeypatch.setattr(sweep, "run_task", real)
    assert run_sweep(spec, ests, out, workers=0).ran == 5
