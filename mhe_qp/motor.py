"""Motor parameters of a surface PMSM.

Conventions: SI units; ``pole_pairs`` converts mechanical to electrical quantities
(ω_e = p·ω_m); rpm is always mechanical and appears only at the user-facing edge.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, fields
from pathlib import Path

from mhe_qp.errors import MotorFileError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["MotorParams", "omega_e_to_rpm", "rpm_to_omega_e"]


@dataclass(frozen=True)
class MotorParams:
    """Parameters of a surface PMSM (defaults: the motor of Zhuo & Du).

    Parameters
    ----------
    R : float
        Stator resistance (Ω).
    L : float
        Synchronous inductance, L_d = L_q (H).
    psi_f : float
        Permanent-magnet flux linkage, peak (Wb).
    pole_pairs : int
        Number of pole pairs (-).
    J : float
        Rotor inertia (kg·m²).
    rated_rpm : float
        Rated mechanical speed (rpm).
    """

    R: float = 1.9
    L: float = 3e-3
    psi_f: float = 0.1
    pole_pairs: int = 4
    J: float = 0.00018
    rated_rpm: float = 2000.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise MotorFileError(f"motor parameter {f.name!r} must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0:
                raise MotorFileError(f"motor parameter {f.name!r} must be positive, got {value!r}")
        if int(self.pole_pairs) != self.pole_pairs:
            raise MotorFileError(
                f"motor parameter 'pole_pairs' must be an integer, got {self.pole_pairs!r}"
            )

    @classmethod
    def from_dict(
        cls, data: dict, *, source: str = "motor", required: tuple[str, ...] = ()
    ) -> MotorParams:
        """Build from a mapping, rejecting unknown keys.

        Parameters
        ----------
        data : dict
            Keys among ``R, L, psi_f, pole_pairs, J, rated_rpm`` (SI units, rpm).
        source : str
            Name used in error messages (e.g. the file path).
        required : tuple of str
            Keys that must be present; the others default to the paper's motor.

        Raises
        ------
        MotorFileError
            On an unknown key, a missing required key, or a non-positive value.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise MotorFileError(
                f"{source}: unknown key(s) {', '.join(map(repr, unknown))}; "
                f"known keys are {', '.join(sorted(known))}"
            )
        missing = [k for k in required if k not in data]
        if missing:
            raise MotorFileError(
                f"{source}: missing required key(s) {', '.join(map(repr, missing))}"
            )
        try:
            return cls(**data)
        except MotorFileError as exc:
            raise MotorFileError(f"{source}: {exc}") from None

    @classmethod
    def from_toml(cls, path: str | Path, *, required: tuple[str, ...] = ()) -> MotorParams:
        """Load from a TOML file (top-level keys, or a ``[motor]`` table).

        Parameters
        ----------
        path : str or Path
            TOML file with keys ``R`` (Ω), ``L`` (H), ``psi_f`` (Wb), ``pole_pairs``,
            ``J`` (kg·m²), ``rated_rpm`` (rpm).
        required : tuple of str
            Keys that must be present.

        Raises
        ------
        MotorFileError
            If the file is missing, is not valid TOML, or has unknown or invalid keys.
        """
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise MotorFileError(f"{p}: cannot read motor file ({exc.strerror})") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise MotorFileError(f"{p}: invalid TOML ({exc})") from None
        if set(data) == {"motor"} and isinstance(data["motor"], dict):
            data = data["motor"]
        return cls.from_dict(data, source=str(p), required=required)


def rpm_to_omega_e(rpm: float, pole_pairs: int) -> float:
    """Convert a mechanical speed in rpm to an electrical speed (rad/s)."""
    return rpm * 2.0 * math.pi / 60.0 * pole_pairs


def omega_e_to_rpm(omega_e: float, pole_pairs: int) -> float:
    """Convert an electrical speed (rad/s) to a mechanical speed in rpm."""
    return omega_e * 60.0 / (2.0 * math.pi * pole_pairs)
