"""A command's claim on the folder it fills, held until the command ends, and what goes with it.

:func:`claim_folder` enters :func:`mhe_qp.logio.outputs.owned_folder` and leaves it when the
command's click context closes (after it returns or raises), so a command claims its
folder in one line, after its options are checked and before its long work.
:func:`check_folder_outputs` refuses an ``--out`` folder (or a file in it) that cannot be
written, before any work. The studies that fill a folder run by run (``sweep``, ``study
robustness``, ``tune``) share their Dask and progress options and :func:`run_with_progress`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

import typer

from mhe_qp.logio.outputs import FolderClaim, owned_folder

__all__ = [
    "PLOTS_OPTION",
    "PROGRESS_OPTION",
    "SCHEDULER_OPTION",
    "SHOW_SPEC_OPTION",
    "check_folder_outputs",
    "claim_folder",
    "run_with_progress",
]

_T = TypeVar("_T")

SCHEDULER_OPTION = typer.Option(
    None, "--scheduler", help="A running Dask scheduler, tcp://HOST:PORT."
)
PLOTS_OPTION = typer.Option(True, "--plots/--no-plots", help="Write the PNG plots.")
SHOW_SPEC_OPTION = typer.Option(False, "--show-spec", help="Print the built-in spec.")
PROGRESS_OPTION = typer.Option(True, "--progress/--no-progress", help="Progress bar on stderr.")


def claim_folder(
    ctx: typer.Context,
    path: Path,
    *,
    command: str,
    spec: Any,
    force: bool = False,
    option: str = "--out",
) -> FolderClaim:
    """Claim ``path`` for ``command`` until ``ctx`` closes; say where ``--force`` moved things.

    Raises
    ------
    FolderNotOwnedError, FolderInUseError, OutputError
        As :func:`~mhe_qp.logio.outputs.owned_folder`.
    """
    cm = owned_folder(path, command=command, spec=spec, force=force, option=option)
    claim = cm.__enter__()
    ctx.call_on_close(lambda: cm.__exit__(None, None, None))
    if claim.moved_to is not None:
        typer.echo(
            f"mhe-qp: moved {len(claim.moved)} entries of {path} aside to {claim.moved_to}",
            err=True,
        )
    return claim


def check_folder_outputs(out: Path, names: Iterable[str], *, option: str = "--out") -> None:
    """Refuse ``out`` as a folder to write, or any of ``names`` inside it, before any work.

    Raises
    ------
    OutputError
        As :func:`~mhe_qp.logio.atomic.check_output_dir` and
        :func:`~mhe_qp.logio.atomic.check_output`.
    """
    from mhe_qp.logio.atomic import check_output, check_output_dir

    check_output_dir(out, option=option)
    if out.is_dir():
        for name in names:
            check_output(out / name, option=option)


def run_with_progress(label: str, run: Callable[..., _T], *, show: bool) -> _T:
    """``run(on_done=...)`` under a transient progress bar on a terminal's stderr, else ``run()``.

    Parameters
    ----------
    label
        The bar's bold title (the command's name).
    run
        The work; with a bar it is called with ``on_done(done, total)``, which moves the bar.
    show
        The command's ``--progress``; no bar either when stderr is not a terminal.
    """
    from rich.console import Console

    err = Console(stderr=True)
    if not (show and err.is_terminal):
        return run()
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(TextColumn(f"[bold]{label}"), *columns, console=err, transient=True) as bar:
        task = bar.add_task(label, total=None)
        return run(on_done=lambda d, n: bar.update(task, completed=d, total=n))
