"""``mhe-qp estimate``'s default backend: compiled where it can be, Python otherwise (one line)."""

from __future__ import annotations

import pytest
from _helpers import run_cli

from mhe_qp.logio.logsim import simulate_drive_log, write_log_csv
from mhe_qp.model.motor import MotorParams


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("logs") / "drive.csv"
    write_log_csv(path, simulate_drive_log(MotorParams(), 1000.0, 0.15, seed=3))
    return path


@pytest.fixture
def cache(tmp_path, monkeypatch):
    pytest.importorskip("mhe_qp.codegen.binding")
    from mhe_qp.codegen.build import find_compiler
    from mhe_qp.codegen.errors import CompileError

    try:
        find_compiler()
    except CompileError:
        pytest.skip("no C compiler")
    monkeypatch.setenv("MHE_QP_CACHE", str(tmp_path / "cache"))


def _label(stdout: str) -> str:
    """The summary's first line (``OUT: n rows, … ; mhe nonlinear N=2 (c)``)."""
    return next(x for x in stdout.splitlines() if " rows, " in x)


def test_default_is_the_compiled_backend(log_path, tmp_path, capsys, cache):
    code, out, err = run_cli(
        ["estimate", "-i", str(log_path), "-o", str(tmp_path / "e.csv")], capsys
    )
    assert code == 0, err
    assert _label(out).endswith("(c)") and "python backend" not in err


def test_backend_python_still_selects_python(log_path, tmp_path, capsys, cache):
    argv = ["estimate", "-i", str(log_path), "-o", str(tmp_path / "e.csv"), "--backend", "python"]
    code, out, err = run_cli(argv, capsys)
    assert code == 0, err
    assert _label(out).endswith("(python)") and "python backend" not in err


def test_a_file_naming_the_backend_is_kept(log_path, tmp_path, capsys, cache):
    cfg = tmp_path / "est.toml"
    cfg.write_text('backend = "python"\n[mhe]\nhorizon = 2\n')
    argv = ["estimate", "-i", str(log_path), "-o", str(tmp_path / "e.csv"), "--config", str(cfg)]
    code, out, _ = run_cli(argv, capsys)
    assert code == 0 and _label(out).endswith("(python)")
    cfg.write_text("[mhe]\nhorizon = 2\n")  # no backend key: the default applies
    code, out, _ = run_cli(argv, capsys)
    assert code == 0 and _label(out).endswith("(c)")


def test_no_compiler_falls_back_to_python_in_one_line(log_path, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))  # no cc, gcc or clang on it
    code, out, err = run_cli(
        ["estimate", "-i", str(log_path), "-o", str(tmp_path / "e.csv")], capsys
    )
    assert code == 0, err
    assert _label(out).endswith("(python)")
    (line,) = [x for x in err.splitlines() if "python backend" in x]
    assert "no C compiler" in line


def test_an_estimator_without_c_code_says_so(log_path, tmp_path, capsys, cache):
    argv = ["estimate", "-i", str(log_path), "-o", str(tmp_path / "e.csv"), "--estimator", "ekf"]
    code, _, err = run_cli(argv, capsys)
    assert code == 0, err
    (line,) = [x for x in err.splitlines() if "python backend" in x]
    assert "ekf" in line
