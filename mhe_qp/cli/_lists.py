"""Comma-separated lists of command-line options (``--horizons 1,2,5``), parsed in one place."""

from __future__ import annotations

from mhe_qp.errors import InvalidParameterError

__all__ = ["int_list"]


def int_list(spec: str, option: str) -> list[int]:
    """``"1,2,5"`` → ``[1, 2, 5]``, the value of ``option``; empty items are skipped.

    Raises
    ------
    InvalidParameterError
        On an item that is not an integer, or no item at all (the message names ``option``).
    """
    try:
        out = [int(s) for s in spec.split(",") if s.strip()]
    except ValueError:
        raise InvalidParameterError(
            f"{option} must be comma-separated integers, got {spec!r}"
        ) from None
    if not out:
        raise InvalidParameterError(f"{option} is empty")
    return out
