"""Every option's help shows its [table] words: rich must not take them for markup."""

from __future__ import annotations

import re

import typer
from typer.testing import CliRunner

from mhe_qp.cli import app

_TOKEN = re.compile(r"\\?\[([a-z_]+)\]")


def _commands(cmd, path: tuple[str, ...] = ()):
    yield path, cmd
    if hasattr(cmd, "commands"):  # a group (typer's click, which may be its own copy)
        for name, sub in cmd.commands.items():
            yield from _commands(sub, (*path, name))


def test_bracketed_words_survive_in_every_help() -> None:
    root = typer.main.get_command(app)
    runner = CliRunner()
    checked = 0
    for path, cmd in _commands(root):
        wanted = {
            m.group(1) for p in cmd.params for m in _TOKEN.finditer(getattr(p, "help", None) or "")
        }
        if not wanted:
            continue
        out = runner.invoke(app, [*path, "--help"], env={"COLUMNS": "400"}).output
        for word in wanted:
            assert f"[{word}]" in out, f"mhe-qp {' '.join(path)} --help lost [{word}]"
            checked += 1
    assert checked >= 2  # log simulate's [switching], [firmware]; tune's [motor]
