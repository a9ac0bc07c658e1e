"""Prefixes, output paths and formulations the C generator accepts or refuses (issue 12)."""

from __future__ import annotations

import shutil
import subprocess

import pytest
from mhe_qp.formulations import FORMULATIONS

from mhe_qp.codegen.generator import check_prefix, comment_text
from mhe_qp.errors import InvalidParameterError

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")

STRICT = "-Wall -Wextra -Werror -pedantic"
#: Awkward but valid prefixes: close to the generated code's own names, libm, keywords.
AWKWARD = {
    "x": "condensed",
    "A1_b2": "condensed",
    "cg_x": "condensed",
    "cg_kkt": "fullspace",
    "real": "condensed",
    "mhe_wrap": "condensed",
    "m": "condensed",
    "Main": "paper",
}
REFUSED = [
    "_Bool",
    "_Mhe",
    "a__b",
    "mhe_",
    "cg",
    "rng",
    "casadi",
    "CasADi_x",
    "example_main",
    "test",
    "int",
    "bool",
    "1abc",
    "a-b",
    "",
    "a" * 32,
]


def _cli(argv, capsys):
    from mhe_qp.cli import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    return exc.value.code, capsys.readouterr().err


def _run(cmd):
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, " ".join(map(str, cmd)) + "\n" + proc.stdout + proc.stderr
    return proc


def _build_both(out):
    """The package's Makefile and its CMake project, both strict C99."""
    _run(["make", "-C", str(out)])
    assert (out / "example_main").exists()
    build = out / "build"
    _run(["cmake", "-S", str(out), "-B", str(build), f"-DCMAKE_C_FLAGS={STRICT}"])
    _run(["cmake", "--build", str(build)])


@pytest.mark.parametrize("prefix", AWKWARD)
def test_awkward_prefix_builds_with_make_and_cmake(prefix, tmp_path, capsys):
    out = tmp_path / prefix
    argv = ["codegen", "--formulation", AWKWARD[prefix], "-N", "2", "--prefix", prefix]
    code, err = _cli([*argv, "--out", str(out)], capsys)
    assert code == 0, err
    _build_both(out)


@pytest.mark.skipif(shutil.which("cmake") is None, reason="no cmake")
def test_out_path_with_comment_end_spaces_and_unicode(tmp_path, capsys):
    out = tmp_path / "we*" / "ird dir é ü ??"
    code, err = _cli(["codegen", "-N", "1", "--out", str(out)], capsys)
    assert code == 0, err
    header = (out / "mhe.h").read_text()
    assert "*/" not in header.split("*/", 1)[1].split("#ifndef")[0]  # one comment, one end
    assert "we* /ird dir é ü ?\\?" in header
    _build_both(out)
    _run([str(out / "example_main")])


@pytest.mark.parametrize("prefix", REFUSED)
def test_reserved_or_colliding_prefix_is_refused_in_one_line(prefix, tmp_path, capsys):
    with pytest.raises(InvalidParameterError):
        check_prefix(prefix)
    code, err = _cli(["codegen", "--prefix", prefix, "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and err.startswith("mhe-qp: error: ") and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_comment_text():
    assert comment_text("a */ b /* c") == "a * / b / * c"
    assert comment_text("x\ny\t\x1b") == "x\\x0ay\\x09\\x1b"
    assert "??" not in comment_text("???/")
    assert comment_text("ünï cödé") == "ünï cödé"


@pytest.mark.parametrize("name", FORMULATIONS)
def test_every_registered_formulation_generates_or_refuses(name, tmp_path, capsys):
    out = tmp_path / "c"
    code, err = _cli(["codegen", "--formulation", name, "-N", "2", "--out", str(out)], capsys)
    if code == 2:
        assert err.startswith("mhe-qp: error: ") and err.count("\n") == 1, err
        assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == []
        return
    assert code == 0, err
    proc = _run(["make", "-C", str(out), "run"])  # strict build; exit 0: final error < 5°
    assert "angle error" in proc.stdout
