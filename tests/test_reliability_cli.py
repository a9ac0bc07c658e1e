"""Issue 12 items 4, 12: usage errors in one line, outputs checked first, --version, caps.

Option-parsing errors are one line and exit code 2 (``--help`` and ``--version`` exit 0);
``run``, ``compare`` and ``study`` refuse an unwritable output before computing anything;
a solve's outcome does not depend on how long it took (no wall-clock caps).
"""

from __future__ import annotations

import dataclasses
import itertools
from importlib.metadata import version
from types import SimpleNamespace

import numpy as np
import pytest
from _helpers import one_line_error, run_cli


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["codegen", "-N", "abc"], "'-N'"),
        (["estimate", "-i", "x.csv"], "'--out'"),
        (["nosuch"], "No such command 'nosuch'"),
        (["compare", "--windows", "many"], "'--windows'"),
        (["estimate", "--bogus"], "--bogus"),
    ],
)
def test_usage_errors_are_one_line(argv, fragment, capsys):
    code, _, err = run_cli(argv, capsys)
    assert fragment in one_line_error(code, err)


def test_help_and_version_exit_zero(capsys):
    code, out, _ = run_cli(["--help"], capsys)
    assert code == 0 and "estimate" in out
    code, out, _ = run_cli(["estimate", "--help"], capsys)
    assert code == 0 and "--on-bad-sample" in out
    code, out, _ = run_cli(["--version"], capsys)
    assert code == 0 and out == f"mhe-qp {version('mhe-qp')}\n"


def _must_not_run(*args, **kwargs):
    raise AssertionError("the computation ran before the outputs were checked")


def test_run_checks_outputs_first(tmp_path, monkeypatch, capsys):
    from mhe_qp.scenarios import runner

    monkeypatch.setattr(runner, "run_scenario", _must_not_run)
    ro = tmp_path / "m.json"
    ro.write_text("{}")
    ro.chmod(0o444)
    code, _, err = run_cli(["run", "fig3", "--quiet", "--json", str(ro)], capsys)
    assert "read-only" in one_line_error(code, err)
    afile = tmp_path / "file"
    afile.write_text("")
    code, _, err = run_cli(["run", "fig3", "--quiet", "--out", str(afile / "sub")], capsys)
    assert "is not a folder" in one_line_error(code, err)


def test_study_checks_outputs_first(tmp_path, monkeypatch, capsys):
    from mhe_qp.scenarios import study

    monkeypatch.setattr(study, "horizon_study", _must_not_run)
    afile = tmp_path / "file"
    afile.write_text("")
    code, _, err = run_cli(["study", "horizon", "--out", str(afile)], capsys)
    assert "is not a folder" in one_line_error(code, err)
    out = tmp_path / "out"
    out.mkdir()
    (out / "horizon_study.png").mkdir()  # a folder where the PNG goes
    code, _, err = run_cli(["study", "horizon", "--out", str(out)], capsys)
    assert "is a folder" in one_line_error(code, err)


def test_compare_checks_outputs_first(tmp_path, monkeypatch, capsys):
    from mhe_qp.solvers_compare import harness

    monkeypatch.setattr(harness, "run_compare", _must_not_run)
    ro = tmp_path / "r.json"
    ro.write_text("{}")
    ro.chmod(0o444)
    code, _, err = run_cli(["compare", "--horizons", "2", "--json", str(ro)], capsys)
    assert "--json" in one_line_error(code, err) and "read-only" in err


# ---------------------------------------------------------------------- item 4: no wall clock
def test_a_slow_clock_changes_no_result(monkeypatch):
    """Each solve seems to take 1 s: the estimates and statuses must not change."""
    import mhe_qp.solvers
    from mhe_qp import formulations
    from mhe_qp.drive.openloop import simulate_open_loop
    from mhe_qp.model.motor import MotorParams

    trace = simulate_open_loop(MotorParams(), 1000.0, 60, seed=3)

    def run() -> np.ndarray:
        try:  # a cached OSQP object agrees with a fresh one to 1e-14 only: start afresh
            from mhe_qp.solvers.osqp_ import clear_cache
        except ImportError:
            pass
        else:
            clear_cache()
        rows = []
        for name, solver in (("condensed", "condensed-chol"), ("bounded", "osqp")):
            est = formulations.make_estimator(name, solver, 3)
            est.reset(0.0, 0.0)
            for k in range(trace.y.shape[0]):
                rows.append(est.step(trace.y[k], trace.u[k - 1] if k else trace.u[0]))
        return np.array(rows)

    fast = run()
    ticks = itertools.count()
    monkeypatch.setattr(mhe_qp.solvers.time, "perf_counter_ns", lambda: next(ticks) * 10**9)
    slow = run()
    assert (slow[:, 2] >= 0).all()  # no status −2 (solver "failed" on time)
    np.testing.assert_array_equal(slow, fast)


def test_no_backend_gets_a_wall_clock_limit():
    from mhe_qp.solvers import SolverSettings

    s = SolverSettings()
    assert not any("time" in f.name for f in dataclasses.fields(SolverSettings))
    try:
        from mhe_qp.solvers.qpsolvers_ import high_accuracy_kwargs
    except ImportError:
        pass
    else:
        for name in ("clarabel", "highs", "osqp", "daqp"):
            assert "time_limit" not in high_accuracy_kwargs(name, s)
    try:
        from mhe_qp.solvers.casadi_ import plugin_options
    except ImportError:
        pass
    else:
        assert "CPUtime" not in plugin_options("qpoases", s)
    try:
        from mhe_qp.solvers import osqp_
    except ImportError:
        return
    assert "time_limit" not in osqp_._options(SimpleNamespace(m=1), s)
