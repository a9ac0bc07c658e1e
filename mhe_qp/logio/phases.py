"""Drive log formats (phase currents, duties, dq and measured voltages) → the αβ estimators read.

Conventions (DESIGN §5, §8): the peak-valued, amplitude-invariant Clarke transform with the
common mode removed, α on phase a::

    x_α = (2 x_a − x_b − x_c) / 3,   x_β = (x_b − x_c) / √3

Phase currents are positive out of the inverter into the motor. Voltages are averages over
the period [t_k, t_k + T_s) of the row (after the reader's ``delay`` shift). The column sets
a log may hold, by name (other names through ``--columns NAME=FILE_COLUMN``):

=============  ===========================  ==================================================
source         columns                      converted as
=============  ===========================  ==================================================
currents αβ    ``i_alpha, i_beta`` (A)      as they are
currents abc   ``i_a, i_b, i_c`` (A)        Clarke; their sum is checked and reported
currents ab    ``i_a, i_b`` (A)             i_c = −i_a − i_b: i_α = i_a, i_β = (i_a + 2 i_b)/√3
voltage αβ     ``u_alpha, u_beta`` (V)      as they are (commanded, unless the inverter file
                                            says ``measured`` or ``exact``)
duties         ``d_a, d_b, d_c`` (0 … 1)    pole voltages d_x·V_dc, Clarke (the common mode
               and ``v_dc`` (V) or the      cancels); duties as loaded into the timer, with
               inverter file's ``v_dc``     the firmware's compensation if ``compensated``
dq command     ``u_d, u_q`` (V),            u_α + j u_β = (u_d + j u_q)·e^{jθ_fw}: rotated by
               ``theta_fw`` (electrical     the angle the firmware used
               rad)
phase volts    ``v_a, v_b, v_c`` (V, to     Clarke (measured)
               any common reference)
line volts     ``v_ab, v_bc`` (V)           u_α = (2 v_ab + v_bc)/3, u_β = v_bc/√3 (measured)
=============  ===========================  ==================================================

The reader (:mod:`mhe_qp.logio.phaselog`) picks the first current and voltage source the
header has, in the order of the table (``voltage=`` chooses one), converts each chunk with the
functions here and hands the same :class:`~mhe_qp.logio.logs.LogChunk` as an αβ log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "CURRENT_SOURCES",
    "DRIVE_COLUMNS",
    "VOLTAGE_SOURCES",
    "clarke",
    "clarke_two",
    "dq_to_alpha_beta",
    "duties_to_alpha_beta",
    "inverse_clarke",
    "line_to_alpha_beta",
    "sign_pattern",
]

_SQRT3 = math.sqrt(3.0)

#: Current column sets, in the order they are looked for.
CURRENT_SOURCES: dict[str, tuple[str, ...]] = {
    "alpha_beta": ("i_alpha", "i_beta"),
    "abc": ("i_a", "i_b", "i_c"),
    "ab": ("i_a", "i_b"),
}
#: Voltage column sets, in the order they are looked for (``duties`` without ``v_dc`` when
#: the inverter file gives it).
VOLTAGE_SOURCES: dict[str, tuple[str, ...]] = {
    "alpha_beta": ("u_alpha", "u_beta"),
    "duties": ("d_a", "d_b", "d_c", "v_dc"),
    "dq": ("u_d", "u_q", "theta_fw"),
    "phase": ("v_a", "v_b", "v_c"),
    "line": ("v_ab", "v_bc"),
}
#: Which voltage sources hold a measured voltage (the others are what the firmware commanded).
MEASURED_SOURCES: tuple[str, ...] = ("phase", "line")
#: Every column name of the drive formats (beyond ``t`` and the αβ and truth columns).
DRIVE_COLUMNS: tuple[str, ...] = (
    "i_a",
    "i_b",
    "i_c",
    "d_a",
    "d_b",
    "d_c",
    "v_dc",
    "u_d",
    "u_q",
    "theta_fw",
    "v_a",
    "v_b",
    "v_c",
    "v_ab",
    "v_bc",
)


def clarke(x_a: np.ndarray, x_b: np.ndarray, x_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Amplitude-invariant Clarke transform of three phase quantities, common mode removed.

    Parameters
    ----------
    x_a, x_b, x_c : ndarray
        Phase quantities (A or V), any common reference.

    Returns
    -------
    x_alpha, x_beta : ndarray
        (2 x_a − x_b − x_c)/3 and (x_b − x_c)/√3, same unit.
    """
    return (2.0 * x_a - x_b - x_c) / 3.0, (x_b - x_c) / _SQRT3


def clarke_two(x_a: np.ndarray, x_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clarke transform of two phase currents with x_c = −x_a − x_b (A).

    Returns
    -------
    x_alpha, x_beta : ndarray
        x_a and (x_a + 2 x_b)/√3.
    """
    return np.asarray(x_a, dtype=float), (x_a + 2.0 * x_b) / _SQRT3


def inverse_clarke(
    x_alpha: np.ndarray, x_beta: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Phase quantities without common mode from αβ (the inverse of :func:`clarke`)."""
    half = -0.5 * np.asarray(x_alpha, dtype=float)
    k = 0.5 * _SQRT3 * np.asarray(x_beta, dtype=float)
    return np.asarray(x_alpha, dtype=float), half + k, half - k


def duties_to_alpha_beta(
    d_a: np.ndarray, d_b: np.ndarray, d_c: np.ndarray, v_dc: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """Average voltage of the duties (ideal inverter), u_α, u_β (V).

    Parameters
    ----------
    d_a, d_b, d_c : ndarray
        Duties as loaded into the timer (0 … 1): share of the period the upper switch of each
        leg conducts.
    v_dc : ndarray or float
        DC-link voltage (V).
    """
    return clarke(d_a * v_dc, d_b * v_dc, d_c * v_dc)


def dq_to_alpha_beta(
    u_d: np.ndarray, u_q: np.ndarray, theta_fw: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse Park with the firmware's angle: u_α + j u_β = (u_d + j u_q) e^{jθ_fw} (V)."""
    c, s = np.cos(theta_fw), np.sin(theta_fw)
    return u_d * c - u_q * s, u_d * s + u_q * c


def line_to_alpha_beta(v_ab: np.ndarray, v_bc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """u_α, u_β from two line-to-line voltages v_ab = v_a − v_b, v_bc = v_b − v_c (V)."""
    return (2.0 * v_ab + v_bc) / 3.0, v_bc / _SQRT3


def sign_pattern(i_alpha: np.ndarray, i_beta: np.ndarray, band: float) -> np.ndarray:
    """Clarke transform of the phase-current signs, as a complex αβ vector per sample.

    The regressor of an inverter error voltage: Δu_αβ = V_err · pattern for a plain sign per
    phase; a phase whose |i| is within ``band`` (A) counts 0 (its sign is not known there).
    """
    a, b, c = inverse_clarke(i_alpha, i_beta)
    s = [np.where(np.abs(x) > band, np.sign(x), 0.0) for x in (a, b, c)]
    al, be = clarke(*s)
    return al + 1j * be


@dataclass
class AbcSum:
    """Running statistics of i_a + i_b + i_c over a log with three phase currents (A)."""

    rows: int = 0
    sum_sq: float = 0.0  # Σ (i_a + i_b + i_c)²
    phase_sq: float = 0.0  # Σ (i_a² + i_b² + i_c²) / 3
    worst: float = 0.0  # max |i_a + i_b + i_c|
    worst_row: int = 0  # its line (text) or row
    flipped_sq: tuple[float, float, float] = (0.0, 0.0, 0.0)  # Σ with one phase's sign flipped
    corrected: bool = False  # the currents summed had the inverter file's zero and gains removed

    def add(self, i_a: np.ndarray, i_b: np.ndarray, i_c: np.ndarray, lines: np.ndarray) -> None:
        """Accumulate a chunk (``lines``: the line number of each row)."""
        s = i_a + i_b + i_c
        ok = np.isfinite(s)
        if not ok.any():
            return
        s, a, b, c, lines = s[ok], i_a[ok], i_b[ok], i_c[ok], lines[ok]
        self.rows += int(s.size)
        self.sum_sq += float(np.sum(s**2))
        self.phase_sq += float(np.sum(a**2 + b**2 + c**2)) / 3.0
        j = int(np.argmax(np.abs(s)))
        if abs(float(s[j])) > self.worst:
            self.worst, self.worst_row = abs(float(s[j])), int(lines[j])
        fl = (s - 2 * a, s - 2 * b, s - 2 * c)
        self.flipped_sq = tuple(  # type: ignore[assignment]
            f + float(np.sum(x**2)) for f, x in zip(self.flipped_sq, fl, strict=True)
        )

    @property
    def rms(self) -> float:
        """RMS of the sum (A)."""
        return math.sqrt(self.sum_sq / self.rows) if self.rows else math.nan

    @property
    def phase_rms(self) -> float:
        """RMS of one phase current (A)."""
        return math.sqrt(self.phase_sq / self.rows) if self.rows else math.nan
