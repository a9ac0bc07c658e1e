"""`mhe-qp compare`: a small sweep end to end, its JSON schema, and its bad-input handling."""

import json

import numpy as np
import pytest
from _helpers import run_cli as cli
from mhe_qp.solvers_compare.harness import CompareConfig, run_compare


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


def _dense_kkt_solution(qp) -> np.ndarray:
    """x* of an equality-constrained (or unconstrained) QP from numpy's dense KKT solve."""
    P = qp.P.dense
    if qp.m == 0:
        return np.linalg.solve(P, -qp.q)
    A = qp.A.dense
    assert np.array_equal(qp.l, qp.u), "the study's QPs here are equality-constrained"
    K = np.block([[P, A.T], [A, np.zeros((qp.m, qp.m))]])
    return np.linalg.solve(K, np.concatenate([-qp.q, qp.l]))[: qp.n]


def test_windows_are_shared_and_reference_agrees(monkeypatch):
    """Every formulation sees the same windows; the reference is right by an independent solve."""
    import mhe_qp.solvers_compare.harness as harness

    seen: dict[str, list] = {}
    refs: list = []
    build, reference = harness.build_formulation, harness.reference_solve

    class Recording:
        def __init__(self, form, name):
            self._form, self._log = form, seen.setdefault(name, [])

        def __getattr__(self, attr):
            return getattr(self._form, attr)

        def qp(self, w, *args, **kwargs):
            self._log.append(w)
            return self._form.qp(w, *args, **kwargs)

    def recording_build(name, *args, **kwargs):
        return Recording(build(name, *args, **kwargs), name)

    def recording_reference(qp):
        ref = reference(qp)
        refs.append((qp, ref))
        return ref

    monkeypatch.setattr(harness, "build_formulation", recording_build)
    monkeypatch.setattr(harness, "reference_solve", recording_reference)
    cfg = CompareConfig(
        horizons=[2],
        solvers=["kkt-ldl", "osqp"],
        formulations=["condensed", "fullspace"],
        windows=5,
        repeats=1,
    )
    res = run_compare(cfg)
    # the same windows, in the same order, for both formulations (after one warm-up window)
    a, b = seen["condensed"], seen["fullspace"]
    assert len(a) == len(b) == cfg.windows + 1
    for wa, wb in zip(a, b, strict=True):
        for f in ("y", "u", "x_prior"):
            np.testing.assert_array_equal(getattr(wa, f), getattr(wb, f))
        assert wa.omega_e == wb.omega_e
    assert len({w.y.tobytes() for w in a[1:]}) == cfg.windows  # distinct windows
    # the reference each solver is judged against is the dense-KKT optimum
    assert len(refs) == 2 * cfg.windows
    for qp, ref in refs:
        x = _dense_kkt_solution(qp)
        assert ref.found
        np.testing.assert_allclose(ref.x, x, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(x).max()))
    rows = {(r.formulation, r.solver): r for r in res.results}
    assert len(rows) == 4 and all(r.success_rate == 1.0 for r in rows.values())
    # kkt-ldl is the reference's own method: exact; OSQP, an independent one, is close, not exact
    for f in cfg.formulations:
        assert rows[(f, "kkt-ldl")].max_deviation <= 1e-12
        assert 0.0 < rows[(f, "osqp")].max_deviation < 1e-5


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
