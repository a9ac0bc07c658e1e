"""`mhe-qp compare`: a small sweep end to end, its JSON schema, and its bad-input handling."""

import json

import pytest

from mhe_qp.cli import main
from solvers_compare.harness import CompareConfig, run_compare


def cli(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def test_small_sweep_json_and_plot(tmp_path, capsys):
    js, png = tmp_path / "c.json", tmp_path / "c.png"
    code, out, _ = cli(
        [
            "compare",
            "--horizons",
            "1,5",
            "--solvers",
            "kkt,kkt-ldl,condensed-chol,osqp",
            "--formulations",
            "condensed,fullspace",
            "--windows",
            "12",
            "--repeats",
            "2",
            "--json",
            str(js),
            "--plot",
            str(png),
        ],
        capsys,
    )
    assert code == 0
    assert "★" in out
    doc = json.loads(js.read_text())
    assert set(doc["meta"]) >= {"versions", "cpu", "settings"}
    assert doc["meta"]["settings"]["eps_abs"] == 1e-9
    rows = {(r["formulation"], r["solver"], r["horizon"]): r for r in doc["results"]}
    # kkt cannot solve fullspace (singular Q): it is reported as failing, not dropped
    assert rows[("fullspace", "kkt", 5)]["success_rate"] == 0.0
    # condensed-chol only accepts the unconstrained (condensed) QP
    assert ("fullspace", "condensed-chol", 1) not in rows
    for key in [("condensed", "condensed-chol", 1), ("fullspace", "kkt-ldl", 5)]:
        r = rows[key]
        assert r["success_rate"] == 1.0
        assert r["max_deviation"] <= 1e-9
        assert r["windows"] == 12
        assert set(r["time_us"]) == {"median", "p95", "max"}
        assert r["time_us"]["median"] <= r["time_us"]["p95"] <= r["time_us"]["max"]
        assert r["build_time_us"]["median"] > 0
    assert rows[("fullspace", "osqp", 5)]["max_deviation"] < 1e-6
    assert sum(r["fastest"] for r in doc["results"]) == 2  # one per horizon
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_blas_is_single_threaded_during_a_sweep():
    from threadpoolctl import threadpool_info

    seen = []

    def progress(_desc, _advance):
        seen.extend(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")

    cfg = CompareConfig(horizons=[1], solvers=["kkt"], formulations=["paper"], windows=2)
    run_compare(cfg, progress=progress)
    assert seen and set(seen) == {1}


def test_windows_are_shared_and_reference_agrees():
    cfg = CompareConfig(
        horizons=[2],
        solvers=["kkt-ldl"],
        formulations=["condensed", "fullspace"],
        windows=5,
        repeats=1,
    )
    res = run_compare(cfg)
    assert [r.success_rate for r in res.results] == [1.0, 1.0]
    assert all(r.max_deviation < 1e-12 for r in res.results)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["compare", "--solvers", "nope"], "unknown solver 'nope'; available: kkt"),
        (["compare", "--formulations", "xyz"], "unknown formulation 'xyz'; available: paper"),
        (["compare", "--horizons", "0"], "horizon must be an integer between 1 and 500"),
        (["compare", "--horizons", "501"], "horizon must be an integer between 1 and 500"),
        (["compare", "--horizons", "a,b"], "--horizons must be comma-separated integers"),
        (["compare", "--windows", "0"], "windows must be"),
        (["compare", "--plot", "x.pdf"], "--plot must name a .png file"),
        (
            ["compare", "--json", "no/such/dir/c.json"],
            "--json: folder 'no/such/dir' does not exist",
        ),
        (["compare", "--seed", "-5"], "seed must be a non-negative integer"),
        (["compare", "--budget", "-1"], "budget must be a positive number of seconds"),
        (["compare", "--rpm", "nan"], "rpm must be finite"),
    ],
)
def test_bad_input_one_line_exit_2(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = cli(argv, capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], err
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
