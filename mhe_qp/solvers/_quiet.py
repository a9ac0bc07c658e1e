"""Silence C-level output that a solver library prints regardless of its verbosity options."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

__all__ = ["quiet_stdout"]


@contextlib.contextmanager
def quiet_stdout(enabled: bool = True) -> Iterator[None]:
    """Redirect file descriptor 1 to /dev/null inside the block.

    Used only around one-off calls (library banners printed when a solver object is
    first created), never inside a timed solve: the two ``dup2`` calls cost microseconds.

    Parameters
    ----------
    enabled : bool
        False makes this a no-op (``verbose`` settings).
    """
    if not enabled:
        yield
        return
    try:
        sys.stdout.flush()
        fd = sys.stdout.fileno() if hasattr(sys.stdout, "fileno") else 1
    except (OSError, ValueError):  # pytest capture or a closed stream: use fd 1
        fd = 1
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
            try:
                yield
            finally:
                os.dup2(saved, fd)
    finally:
        os.close(saved)
