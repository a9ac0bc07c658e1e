"""Helpers shared by the tests: the command line run in this process, and its refusals."""

from __future__ import annotations

import pytest

from mhe_qp.cli import main
from mhe_qp.codegen.binding import find_compiler
from mhe_qp.codegen.errors import CompileError
from mhe_qp.model.motor import MotorParams

#: The salient tests' interior PM motor (L_q / L_d = 2.5).
IPM = MotorParams(
    R=0.5, L=3.5e-3, L_d=2e-3, L_q=5e-3, psi_f=0.08, pole_pairs=3, J=5e-4, rated_rpm=3000.0
)
#: The generated C's strict flags.
STRICT = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion")


def have_compiler() -> bool:
    """Whether the C compiler the bindings use is there."""
    try:
        find_compiler()
    except CompileError:
        return False
    return True


def run_cli(argv, capsys) -> tuple[int, str, str]:
    """``mhe-qp ARGV`` in this process: (exit code, stdout, stderr); paths may be Path objects."""
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in argv])
    cap = capsys.readouterr()
    return int(exc.value.code or 0), cap.out, cap.err


def one_line_error(code: int, err: str, *, warnings: bool = False) -> str:
    """The refusal's one line: exit code 2, ``mhe-qp: error: …``, no traceback, box or usage.

    ``warnings``: lines ``mhe-qp: warning …`` may come before it (a check that ran first).
    """
    assert code == 2, err
    lines = err.strip().splitlines()
    if warnings:
        lines = [x for x in lines if not x.startswith("mhe-qp: warning")]
    assert len(lines) == 1 and lines[0].startswith("mhe-qp: error: "), err
    assert "Traceback" not in err and "╭" not in err and "Usage:" not in err, err
    return lines[0]


#: A scenario of 0.05 s at 500 rpm closed on the true angle, scored over 0.02–0.05 s; its
#: ``[[estimators]]`` tables follow (:func:`tiny_scenario`).
_TINY = """\
name = "tiny"
[drive]
duration = 0.05
speed_profile = [[0.0, 500.0]]
startup = "none"
[run]
closing = "true"
[metrics]
window = [0.02, 0.05]
"""


def tiny_scenario(*estimators: str) -> str:
    """The TOML of the tiny scenario with one ``[[estimators]]`` table per body given."""
    return _TINY + "".join(f"[[estimators]]\n{body}" for body in estimators)


def spec_refusal(tmp_path, load, text: str, error: type[Exception]) -> str:
    """The message of ``load``'s refusal of a spec file holding ``text``: one line, or fail."""
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(error) as exc:
        load(p)
    msg = str(exc.value)
    assert "\n" not in msg, msg
    return msg
