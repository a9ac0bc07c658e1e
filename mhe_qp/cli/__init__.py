"""The ``mhe-qp`` command line: the composition root that wires every package together.

Each sub-command lives in its own module exposing ``register(app)``. Errors a user can
cause (:class:`mhe_qp.errors.MheQpError`) become one line on stderr and exit code 2.
"""

from __future__ import annotations

import importlib
import sys

import typer

from mhe_qp.errors import MheQpError

__all__ = ["app", "main"]

app = typer.Typer(
    name="mhe-qp",
    help="Moving horizon estimation of PMSM rotor position and speed: "
    "formulation and QP solver study, C code generation, drive simulation.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root() -> None:
    """Moving horizon estimation of PMSM rotor position and speed."""


#: Sub-command modules, in help order.
COMMAND_MODULES: tuple[str, ...] = ("compare", "run", "study", "codegen", "bench_c", "estimate")

for _name in COMMAND_MODULES:
    importlib.import_module(f"mhe_qp.cli.{_name}").register(app)


def fail(message: str) -> None:
    """Print one error line on stderr and exit with code 2."""
    typer.echo(f"mhe-qp: error: {message}", err=True)
    raise SystemExit(2)


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point.

    BLAS runs single-threaded: the problems here are microseconds long, and a threaded
    OpenBLAS spinning up on them made a 164×164 solve take 10–90 ms instead of 50 µs.
    """
    from threadpoolctl import threadpool_limits

    try:
        with threadpool_limits(limits=1, user_api="blas"):
            app(args=argv, standalone_mode=True)
    except MheQpError as exc:
        fail(str(exc))
    except OSError as exc:  # a path that cannot be written or read, named by the OS
        where = f" {exc.filename!r}" if getattr(exc, "filename", None) else ""
        fail(f"{exc.strerror or exc}{where}")
    except KeyboardInterrupt:
        typer.echo("mhe-qp: interrupted", err=True)
        sys.exit(130)
