"""Stream a drive log in the formats firmware records (phase currents, duties, dq voltages).

:class:`PhaseLogStream` reads a delimited text log (``.gz`` too) in blocks, exactly as
:class:`~mhe_qp.logio.logs.LogStream`, but finds its currents and voltage among the column sets
of :mod:`mhe_qp.logio.phases` and converts each chunk to the αβ quantities the estimators
read; its chunks are the same :class:`~mhe_qp.logio.logs.LogChunk`.

Checked on the raw columns, before the conversion, each a :class:`~mhe_qp.logio.logs.LogDataError`
naming the line and the column: a duty outside [0, 1] (a duty in percent is named as such),
a ``v_dc`` ≤ 0 or not finite, a missing third phase when ``abc`` is asked for, duties without
any DC-link voltage, a ``theta_fw`` in degrees (it wraps by 360). Under the ``hold``
bad-sample policy a bad duty or ``v_dc`` makes its row a bad sample instead. Then the αβ
values pass the checks of every log (finite increasing ``t``, steady T_s, plausible current
and voltage; a message names the converted column and the first file column it comes from).

The inverter file's ``delay`` moves the voltage down by that many rows (row k then holds the
voltage applied over [t_k, t_k + T_s), DESIGN §5); the first ``delay`` rows, whose voltage
the log does not hold, are left out (``dropped_rows``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mhe_qp.errors import InvalidParameterError
from mhe_qp.logio import phases
from mhe_qp.logio.logs import (
    REQUIRED_COLUMNS,
    TRUTH_COLUMNS,
    LogChunk,
    LogDataError,
    LogStream,
    refuse_shared_columns,
)
from mhe_qp.logio.period_voltage import PeriodReading
from mhe_qp.model import bounds
from mhe_qp.model.inverter import InverterParams

__all__ = [
    "VOLTAGE_CHOICES",
    "PhaseArrayLogStream",
    "PhaseLogStream",
    "drive_options",
    "is_drive_header",
    "sniff_header",
    "use_phase_reader",
]

#: Values of ``voltage=``: the first voltage source found, or one named.
VOLTAGE_CHOICES: tuple[str, ...] = ("auto", *phases.VOLTAGE_SOURCES)
_DELIMITERS = (",", ";", "\t")
_DUTY_SLACK = 1e-9  # rounding of a duty printed from a timer count


def sniff_header(path: str | Path) -> list[str] | None:
    """The header cells of a text log (``.gz`` too), lower-case; None if it cannot be read."""
    import csv
    import gzip

    p = Path(path)
    try:
        opener = gzip.open if p.name.lower().endswith(".gz") else open
        with opener(p, "rb") as f:
            for _ in range(1000):
                raw = f.readline(bounds.MAX_LINE_BYTES + 2)
                if not raw:
                    return None
                text = raw.decode("utf-8", errors="replace").lstrip("\ufeff").rstrip("\r\n")
                if text.strip():
                    break
            else:
                return None
    except (OSError, EOFError):
        return None
    counts = {d: text.count(d) for d in _DELIMITERS}
    delim = max(_DELIMITERS, key=lambda d: (counts[d], d == ","))
    try:
        return [c.strip().lower() for c in next(csv.reader([text], delimiter=delim))]
    except csv.Error:
        return None


def is_drive_header(names: list[str], rename: dict[str, str]) -> bool:
    """Whether a header needs the drive-format reader (it lacks the αβ columns, has others)."""
    have = set(names)
    for canon, name in rename.items():
        if name.lower() in have:
            have.add(canon)
    if all(c in have for c in REQUIRED_COLUMNS):
        return False
    return any(c in have for c in phases.DRIVE_COLUMNS)


def drive_options(path: str | Path, fmt: str, kw: dict) -> dict:
    """Take ``inverter``, ``abc``, ``voltage`` (the drive formats' options) out of ``kw``."""
    out = {
        "inverter": kw.pop("inverter", None),
        "abc": bool(kw.pop("abc", False)),
        "voltage": kw.pop("voltage", "auto"),
    }
    return out


def use_phase_reader(
    path: str | Path, rename: dict[str, str], drive: dict, names: list[str] | None = None
) -> bool:
    """Whether a log goes through the drive reader (the options or its columns ask for it).

    ``names``: the log's column names (Parquet, MATLAB); a text log's header is read.
    """
    if drive["inverter"] is not None or drive["abc"] or drive["voltage"] != "auto":
        return True
    names = sniff_header(path) if names is None else [n.lower() for n in names]
    return names is not None and is_drive_header(names, rename)


class PhaseLogStream(PeriodReading, LogStream):
    """A drive log of phase currents and duties (or dq / measured voltages), as αβ chunks.

    Parameters
    ----------
    path : str or Path
        Delimited text log (``.gz`` decompressed on the fly).
    inverter : InverterParams, optional
        The inverter file: ``v_dc`` (when the log has no column), ``delay`` (rows).
    abc : bool
        Require three phase currents ``i_a, i_b, i_c`` (their sum is then checked).
    voltage : str
        ``"auto"`` (the first voltage source of :data:`mhe_qp.logio.phases.VOLTAGE_SOURCES`
        the header has) or one of them by name.
    **kw
        As :class:`~mhe_qp.logio.logs.LogStream` (``ts``, ``on_bad_sample``, ``motor``,
        ``i_max``, ``u_max``, ``columns``, ``block_bytes``, ``fast``).

    Attributes
    ----------
    current_source, voltage_source : str
        The column sets used (keys of ``CURRENT_SOURCES`` and ``VOLTAGE_SOURCES``).
    voltage_kind : str
        ``commanded``, ``measured``, ``exact`` (from the source and the inverter file) or
        ``unspecified`` (an αβ voltage without an inverter file).
    abc_sum : phases.AbcSum or None
        Statistics of i_a + i_b + i_c so far (three phase currents only).
    dropped_rows : int
        Rows left out at the start (the ``delay``).

    Raises
    ------
    LogDataError
        On every problem of :class:`~mhe_qp.logio.logs.LogStream` and those of the module
        docstring.
    InvalidParameterError
        On an unknown ``voltage`` choice.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        inverter: InverterParams | None = None,
        abc: bool = False,
        voltage: str = "auto",
        **kw,
    ) -> None:
        if voltage not in VOLTAGE_CHOICES:
            raise InvalidParameterError(
                f"--voltage-columns {voltage!r}: choose one of {', '.join(VOLTAGE_CHOICES)}"
            )
        self.inverter = inverter
        self._abc = bool(abc)
        self._voltage_choice = voltage
        self._delay = inverter.delay if inverter is not None else 0
        self._carry: np.ndarray | None = None
        self._view: list[tuple[str, int]] | None = None
        self.dropped_rows = 0
        self.abc_sum: phases.AbcSum | None = None
        self._vdc_sum, self._vdc_rows = 0.0, 0
        super().__init__(path, **kw)

    @property
    def v_dc_mean(self) -> float | None:
        """Mean DC-link voltage of the rows read so far (V); None without duties."""
        return self._vdc_sum / self._vdc_rows if self._vdc_rows else None

    # ------------------------------------------------------------------ header
    def _read_header(self) -> None:
        limit = bounds.MAX_LINE_BYTES
        while True:
            raw = self._f.readline(limit + 2)
            if len(raw) > limit and not (raw.endswith(b"\n") and len(raw.rstrip(b"\r\n")) <= limit):
                raise self._too_long(self._line + 1)
            self.bytes_done += len(raw)
            if not raw:
                raise LogDataError(
                    self.path, "empty file; expected a header row naming the columns", line=1
                )
            self._line += 1
            text = raw.decode("utf-8", errors="replace")
            if self._line == 1:
                text = text.lstrip("\ufeff")
            if text.strip():
                break
        self._header_line = self._line
        text = text.rstrip("\r\n")
        counts = {d: text.count(d) for d in _DELIMITERS}
        self.delimiter = max(_DELIMITERS, key=lambda d: (counts[d], d == ","))
        self.columns = [c.strip() for c in self._split(text, self._header_line)]
        known = {*REQUIRED_COLUMNS, *TRUTH_COLUMNS, *phases.DRIVE_COLUMNS}
        index: dict[str, int] = {}
        for j, name in enumerate(self.columns):
            key = name.lower()
            if key in index and key in known:
                raise self._header_error(
                    f"column {name!r} appears twice (columns {index[key] + 1} and {j + 1})",
                    column=j + 1,
                    name=name,
                )
            index.setdefault(key, j)
        for canon, name in self._rename.items():
            j = index.get(name.lower())
            if j is None:
                raise self._header_error(f"--columns {canon}={name}: no column {name!r}")
            index[canon] = j
        self._select(index)

    def _select(self, index: dict[str, int]) -> None:
        """Pick the current and voltage sources among the columns of ``index`` (name → j)."""
        cur = self._pick_currents(index)
        vol = self._pick_voltage(index)
        self.has_truth = all(c in index for c in TRUTH_COLUMNS)
        self._cur = phases.CURRENT_SOURCES[self.current_source][: len(cur)]
        self._vol = vol
        used = ("t", *cur, *vol) + (TRUTH_COLUMNS if self.has_truth else ())
        self._used = used
        self._usecols = tuple(index[c] for c in used)
        refuse_shared_columns(self.path, self._used, self._usecols, self.columns, self._rename)
        if self.current_source == "abc":
            self.abc_sum = phases.AbcSum()
        if self.voltage_source in phases.MEASURED_SOURCES:
            self.voltage_kind = "measured"
        elif self.inverter is not None:
            self.voltage_kind = self.inverter.voltage
        else:
            self.voltage_kind = (
                "unspecified" if self.voltage_source == "alpha_beta" else "commanded"
            )
        self._use_period_model()

    def _header_error(self, message: str, **where) -> LogDataError:
        return LogDataError(self.path, message, line=self._header_line, **where)

    def _found(self) -> str:
        shown = ", ".join(self.columns)
        return shown[:200] + "…" if len(shown) > 200 else shown or "nothing"

    def _pick_currents(self, index: dict[str, int]) -> tuple[str, ...]:
        if "t" not in index:
            raise self._header_error(f"required column 't' missing (found: {self._found()})")
        if self._abc:
            miss = [c for c in ("i_a", "i_b", "i_c") if c not in index]
            if miss:
                raise self._header_error(
                    f"--abc: no column {', '.join(map(repr, miss))} (three phase currents i_a, "
                    f"i_b, i_c; found: {self._found()}); map them with --columns i_c=NAME, or "
                    "leave out --abc for two phases"
                )
            self.current_source = "abc"
            return phases.CURRENT_SOURCES["abc"]
        if self._period_wants_abc(index):  # three sensors whose gains the file knows
            self.current_source = "abc"
            return phases.CURRENT_SOURCES["abc"]
        for name, cols in phases.CURRENT_SOURCES.items():
            if all(c in index for c in cols):
                self.current_source = name
                return cols
        raise self._header_error(
            "no current columns: need i_alpha, i_beta or phase currents i_a, i_b[, i_c] "
            f"(found: {self._found()})"
        )

    def _pick_voltage(self, index: dict[str, int]) -> tuple[str, ...]:
        inv_vdc = self.inverter is not None and self.inverter.v_dc is not None
        choices = (
            phases.VOLTAGE_SOURCES
            if self._voltage_choice == "auto"
            else {self._voltage_choice: phases.VOLTAGE_SOURCES[self._voltage_choice]}
        )
        if self._voltage_choice == "auto" and self._period_wants_duties(index, inv_vdc):
            choices = {"duties": phases.VOLTAGE_SOURCES["duties"]}
        for name, cols in choices.items():
            if name == "duties" and "v_dc" not in index and inv_vdc:
                cols = cols[:3]
            if all(c in index for c in cols):
                self.voltage_source = name
                return cols
        if all(c in index for c in ("d_a", "d_b", "d_c")) and "duties" in choices:
            raise self._header_error(
                "duties d_a, d_b, d_c need the DC-link voltage: a v_dc column, or v_dc in the "
                "inverter file (--inverter)"
            )
        wanted = "; ".join(", ".join(c) for c in choices.values())
        raise self._header_error(
            f"no voltage columns: need one of {wanted} (found: {self._found()})"
        )

    # ------------------------------------------------------------------ chunks
    def _cell_error(self, row, col, first, line_nos, message) -> LogDataError:
        if self._view is None:
            return super()._cell_error(row, col, first, line_nos, message)
        name, column = self._view[col]
        return LogDataError(
            self.path,
            message,
            line=self._line_of(row, first, line_nos),
            column=column,
            name=name,
            unit=self._unit,
        )

    def _bad_raw(self, ok: np.ndarray, col: int, first, line_nos, what) -> None:
        """Raise (fail) on the first row where ``ok`` is False in raw column ``col``."""
        r = int(np.argmin(ok))
        raise self._cell_error(r, col, first, line_nos, what(r))

    def _check_duties(self, arr: np.ndarray, first, line_nos) -> np.ndarray:
        """Duties in [0, 1], v_dc > 0: raise under ``fail``; else NaN the row's voltage cells."""
        c0 = 1 + len(self._cur)
        vol = arr[:, c0 : c0 + len(self._vol)]
        bad = np.zeros(arr.shape[0], dtype=bool)
        with np.errstate(invalid="ignore"):
            for j, name in enumerate(self._vol):
                x = vol[:, j]
                if name == "v_dc":
                    ok = np.isfinite(x) & (x > 0)

                    def msg(r, x=x):
                        return f"v_dc = {x[r]:g} V; the DC-link voltage must be positive (volts)"

                else:
                    ok = np.isfinite(x) & (x >= -_DUTY_SLACK) & (x <= 1 + _DUTY_SLACK)
                    fin = x[np.isfinite(x)]
                    pct = bool(fin.size and fin.min() >= 0 and 1.5 < fin.max() <= 100.0)

                    def msg(r, x=x, name=name, pct=pct):
                        hint = "; it looks like percent: divide the duties by 100" if pct else ""
                        return (
                            f"duty {name} = {x[r]:g} is outside [0, 1] (the share of the period "
                            f"the upper switch conducts){hint}"
                        )

                if not ok.all():
                    if self.policy == "fail":
                        self._bad_raw(ok, c0 + j, first, line_nos, msg)
                    bad |= ~ok
        vol[bad, :] = np.nan
        return arr

    def _convert(self, arr: np.ndarray, lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u (m, 2), i (m, 2)) in αβ from the raw columns."""
        nc = len(self._cur)
        cur = arr[:, 1 : 1 + nc]
        vol = arr[:, 1 + nc : 1 + nc + len(self._vol)]
        if self.current_source == "alpha_beta":
            i_al, i_be = cur[:, 0], cur[:, 1]
        elif self.current_source == "abc":
            self.abc_sum.add(*self._sensor_corrected(cur[:, :3]), lines)
            i_al, i_be = phases.clarke(cur[:, 0], cur[:, 1], cur[:, 2])
        else:
            i_al, i_be = phases.clarke_two(cur[:, 0], cur[:, 1])
        src = self.voltage_source
        if src == "alpha_beta":
            u_al, u_be = vol[:, 0], vol[:, 1]
        elif src == "duties":
            vdc = vol[:, 3] if vol.shape[1] == 4 else float(self.inverter.v_dc)
            fin = np.isfinite(vdc) if vol.shape[1] == 4 else np.ones(vol.shape[0], dtype=bool)
            self._vdc_sum += float(np.sum(np.broadcast_to(vdc, fin.shape)[fin]))
            self._vdc_rows += int(np.count_nonzero(fin))
            u_al, u_be = phases.duties_to_alpha_beta(vol[:, 0], vol[:, 1], vol[:, 2], vdc)
        elif src == "dq":
            self._check_angle_unit(vol[:, 2], lines)
            u_al, u_be = phases.dq_to_alpha_beta(vol[:, 0], vol[:, 1], vol[:, 2])
        elif src == "phase":
            u_al, u_be = phases.clarke(vol[:, 0], vol[:, 1], vol[:, 2])
        else:
            u_al, u_be = phases.line_to_alpha_beta(vol[:, 0], vol[:, 1])
        return np.column_stack([u_al, u_be]), np.column_stack([i_al, i_be])

    def _check_angle_unit(self, th: np.ndarray, lines: np.ndarray) -> None:
        """Refuse a ``theta_fw`` in degrees: it wraps by ≈ 360 and stays within ±360.

        An angle in radians, wrapped, jumps by 2π; unwrapped it does not jump at all.
        """
        fin = th[np.isfinite(th)]
        if fin.size < 2 or float(np.max(np.abs(fin))) > 360.5:
            return
        jumps = np.abs(np.diff(fin))
        wraps = (jumps > 300.0) & (jumps < 361.0)
        if wraps.any():
            r = int(np.argmax(wraps)) + 1
            raise LogDataError(
                self.path,
                f"theta_fw jumps by {jumps[r - 1]:.4g}: it looks like degrees (wrapping at "
                "360); write the firmware's angle in electrical rad",
                line=int(lines[np.flatnonzero(np.isfinite(th))[r]]),
                column=self._usecols[self._used.index("theta_fw")] + 1,
                name=self._rename.get("theta_fw", "theta_fw"),
            )

    def _shift(self, arr: np.ndarray, u: np.ndarray, first, line_nos):
        """Apply the delay: u moves down ``delay`` rows; the first chunk loses ``delay`` rows."""
        d = self._delay
        if d == 0:
            return arr, u, first, line_nos
        if self._carry is None:
            if arr.shape[0] <= d:
                raise LogDataError(
                    self.path,
                    f"the inverter file's delay = {d} row(s) leaves no row: the first block has "
                    f"{arr.shape[0]}",
                    line=self._line_of(0, first, line_nos),
                )
            self._carry = u[-d:]
            self.dropped_rows = d
            u = u[:-d]
            arr = arr[d:]
            if line_nos is None:
                first += d
            else:
                line_nos = line_nos[d:]
            return arr, u, first, line_nos
        full = np.vstack([self._carry, u])
        self._carry = full[-d:]
        return arr, full[: u.shape[0]], first, line_nos

    def _check(self, arr: np.ndarray, first: int, line_nos: np.ndarray | None) -> LogChunk:
        self._view = None
        if self.voltage_source == "duties":
            arr = self._check_duties(arr, first, line_nos)
        lines = (
            line_nos if line_nos is not None else np.arange(first, first + arr.shape[0])
        ).astype(np.int64)
        u, i = self._convert(arr, lines)
        if self._period_source is None:
            arr, u, first, line_nos = self._shift(arr, u, first, line_nos)
            i = i[-arr.shape[0] :] if i.shape[0] != arr.shape[0] else i
        else:  # the duties move with the delay, then meet the currents of their period
            pay = self._period_payload(arr)
            raw3 = self._phase_currents(arr)
            arr, pay, first, line_nos = self._shift(arr, pay, first, line_nos)
            m = arr.shape[0]
            i, raw3 = i[i.shape[0] - m :], raw3[raw3.shape[0] - m :]
            u, i = self._period_convert(pay, i, raw3, arr[:, 0])
        ntail = len(TRUTH_COLUMNS) if self.has_truth else 0
        parts = [arr[:, :1], u, i] + ([arr[:, arr.shape[1] - ntail :]] if ntail else [])
        out = np.column_stack(parts)
        col = dict(zip(self._used, self._usecols, strict=True))
        vsrc = ", ".join(self._vol)
        isrc = ", ".join(self._cur)
        self._view = [
            ("t", col["t"] + 1),
            (f"u_alpha from {vsrc}", col[self._vol[0]] + 1),
            (f"u_beta from {vsrc}", col[self._vol[0]] + 1),
            (f"i_alpha from {isrc}", col[self._cur[0]] + 1),
            (f"i_beta from {isrc}", col[self._cur[0]] + 1),
        ] + [(c, col[c] + 1) for c in (TRUTH_COLUMNS if self.has_truth else ())]
        try:
            return super()._check(out, first, line_nos)
        finally:
            self._view = None


class PhaseArrayLogStream(PhaseLogStream):
    """A drive-format log from column blocks (Parquet, MATLAB), converted like a text one.

    Parameters
    ----------
    path : Path
        The file (for messages; rows are named by number).
    names : list of str
        The file's column names, in file order.
    blocks : iterator of dict
        Blocks of rows: the file's column name → 1-D float array.
    rows : int
        Rows in the file (for the progress bar).
    rename : dict
        mhe-qp name → file name, for the columns that differ.
    inverter, abc, voltage
        As :class:`PhaseLogStream`.
    **kw
        ``ts``, ``on_bad_sample``, ``motor``, ``i_max``, ``u_max``.
    """

    def __init__(
        self,
        path: Path,
        names: list[str],
        blocks,
        rows: int,
        rename: dict[str, str],
        *,
        inverter: InverterParams | None = None,
        abc: bool = False,
        voltage: str = "auto",
        **kw,
    ) -> None:
        import time

        from mhe_qp.logio.logs import stream_options
        from mhe_qp.logio.readers import _Closer

        t_open = time.perf_counter()
        if voltage not in VOLTAGE_CHOICES:
            raise InvalidParameterError(
                f"--voltage-columns {voltage!r}: choose one of {', '.join(VOLTAGE_CHOICES)}"
            )
        ts = kw.get("ts")
        self.i_max, self.u_max = stream_options(
            ts, kw.get("on_bad_sample", "fail"), kw.get("motor"), kw.get("i_max"), kw.get("u_max")
        )
        self.policy, self._fast = kw.get("on_bad_sample", "fail"), None
        self.ts = float(ts) if ts is not None else float("nan")
        self._ts_given = ts is not None
        self.inverter, self._abc, self._voltage_choice = inverter, bool(abc), voltage
        self._delay = inverter.delay if inverter is not None else 0
        self._carry, self._view, self.dropped_rows, self.abc_sum = None, None, 0, None
        self._vdc_sum, self._vdc_rows = 0.0, 0
        self.path, self._unit, self._rename = Path(path), "row", dict(rename)
        self.columns, self._header_line = list(names), None
        index = {n.lower(): j for j, n in enumerate(names)}
        for canon, name in self._rename.items():
            if name.lower() not in index:
                raise LogDataError(self.path, f"--columns {canon}={name}: no column {name!r}")
            index[canon] = index[name.lower()]
        self._select(index)
        self._file_names = [names[j] for j in self._usecols]
        self._blocks, self._row = blocks, 0
        self._last_t, self._last_t_line = None, 0
        self.size, self.bytes_done, self._f = max(int(rows), 1), 0, _Closer()
        self._pending = self._next_chunk()
        if self._pending is None:
            raise LogDataError(self.path, "no data rows; a log needs at least one row")
        self.open_seconds = time.perf_counter() - t_open

    def _next_chunk(self):
        from mhe_qp.logio.readers import ArrayLogStream

        return ArrayLogStream._next_chunk(self)
