"""Reading a parameter file (motor, inverter): TOML text, one line per way it can fail."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["read_toml_table"]


def read_toml_table(
    path: str | Path, error: type[Exception], kind: str, table: str
) -> dict[str, Any]:
    """The keys of a parameter file: its top level, or its one table ``[table]``.

    Parameters
    ----------
    path : str or Path
        The TOML file.
    error : exception class
        Raised (with one line naming the file) when the file cannot be read or parsed.
    kind : str
        What the file is, for the messages (``"motor"``, ``"inverter"``).
    table : str
        A file holding only this table is read as the table's keys.

    Raises
    ------
    error
        If the file is missing or unreadable, not UTF-8, or not TOML.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise error(f"{p}: {kind} file is not UTF-8 text") from None
    except OSError as exc:
        raise error(f"{p}: cannot read {kind} file ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{p}: invalid TOML ({exc})") from None
    if set(data) == {table} and isinstance(data[table], dict):
        data = data[table]
    return data
