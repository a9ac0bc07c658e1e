"""bench-c's files: --json never leaves a temporary file, --keep takes a relative path."""

from __future__ import annotations

import json
import shutil

import pytest

from mhe_qp.cli import bench_c

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")

#: The smallest bench-c run: one build, no callgrind, no OSQP, no float check.
TINY = [
    "bench-c",
    "--horizons",
    "1",
    "--formulations",
    "condensed",
    "--reals",
    "double",
    "--calls",
    "1000",
    "--callgrind-steps",
    "0",
    "--osqp-calls",
    "0",
    "--float-steps",
    "0",
]


def _cli(argv, capsys):
    from mhe_qp.cli import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    return exc.value.code, capsys.readouterr()


def test_keep_relative_and_json(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, cap = _cli([*TINY, "--keep", "kept", "--json", "out/res.json"], capsys)
    assert code in (0, None), cap.err
    res = json.loads((tmp_path / "out" / "res.json").read_text())
    assert res["rows"][0]["median_ns"] > 0  # a figure, printed; its size is not tested
    assert (tmp_path / "kept" / "condensed_N1_double" / "harness").exists()
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["res.json"]


def test_json_to_a_directory_is_refused_before_running(tmp_path, capsys):
    target = tmp_path / "results"
    target.mkdir()
    code, cap = _cli([*TINY, "--json", str(target)], capsys)
    assert code == 2 and cap.err.startswith("mhe-qp: error: ") and cap.err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]
    assert not any(target.iterdir())


@pytest.mark.parametrize(
    "exc", [OSError("disk full"), KeyboardInterrupt()], ids=["error", "ctrl-c"]
)
def test_write_json_atomic_leaves_nothing_on_failure(exc, tmp_path, monkeypatch):
    target = tmp_path / "res.json"
    target.write_text('{"old": 1}\n')

    def boom(*_a, **_k):
        raise exc

    monkeypatch.setattr(bench_c.os, "replace", boom)
    with pytest.raises(type(exc)):
        bench_c.write_json_atomic(target, {"new": 2})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res.json"]
    assert json.loads(target.read_text()) == {"old": 1}
    monkeypatch.undo()
    bench_c.write_json_atomic(target, {"new": 2})
    assert json.loads(target.read_text()) == {"new": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res.json"]
