"""Motor parameters of a PMSM: surface (L_d = L_q = L) or salient (interior, L_d ≠ L_q).

Conventions: SI units; ``pole_pairs`` converts mechanical to electrical quantities
(ω_e = p·ω_m); rpm is always mechanical and appears only at the user-facing edge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

from mhe_qp.errors import MotorFileError, SalientMotorError
from mhe_qp.model.bounds import MAX_POLE_PAIRS, MAX_RPM, MOTOR_CONSTANT_RANGE
from mhe_qp.model.tomlfile import read_toml_table

__all__ = ["MotorParams", "omega_e_to_rpm", "require_surface", "rpm_to_omega_e"]

# checked against bounds.MOTOR_CONSTANT_RANGE (a typo such as L = 1e300 with R = 1e-300 made
# R/L underflow to 0 and the discretisation divide by zero)
_CONSTANTS = ("R", "L", "psi_f", "J")
_UNITS = {"R": "Ω", "L": "H", "psi_f": "Wb", "J": "kg·m²", "L_d": "H", "L_q": "H"}
# optional: None means "equal to L" (a surface machine)
_AXIS_INDUCTANCES = ("L_d", "L_q")


@dataclass(frozen=True)
class MotorParams:
    """Parameters of a PMSM (defaults: the surface motor of Zhuo & Du).

    A motor with ``L_d`` and ``L_q`` given and different is *salient* (an interior PM
    machine); with neither given, L_d = L_q = L (a surface machine). Given only
    through :meth:`from_dict` (the motor file), ``L`` defaults to the mean (L_d + L_q)/2.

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
    L_d, L_q : float or None
        Direct- and quadrature-axis inductances (H); both or neither (None: equal to L).

    Raises
    ------
    MotorFileError
        If a value is not a number, or is out of its range in :mod:`mhe_qp.model.bounds`
        (R, L, ψ_f, J, L_d, L_q within ``MOTOR_CONSTANT_RANGE``; pole pairs an integer
        1 … ``MAX_POLE_PAIRS``; 0 < rated speed ≤ ``MAX_RPM``), or if only one of L_d, L_q
        is given; the message names the key.
    """

    R: float = 1.9
    L: float = 3e-3
    psi_f: float = 0.1
    pole_pairs: int = 4
    J: float = 0.00018
    rated_rpm: float = 2000.0
    L_d: float | None = None
    L_q: float | None = None

    def __post_init__(self) -> None:
        lo, hi = MOTOR_CONSTANT_RANGE
        given = [n for n in _AXIS_INDUCTANCES if getattr(self, n) is not None]
        if len(given) == 1:
            other = "L_q" if given[0] == "L_d" else "L_d"
            raise MotorFileError(
                f"motor parameter {given[0]!r} is given without {other!r}; give both "
                "(a salient motor) or neither (a surface motor, L_d = L_q = L)"
            )
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in _AXIS_INDUCTANCES and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise MotorFileError(f"motor parameter {f.name!r} must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0:
                raise MotorFileError(f"motor parameter {f.name!r} must be positive, got {value!r}")
        for name in _CONSTANTS + tuple(given):
            value = getattr(self, name)
            if not lo <= value <= hi:
                raise MotorFileError(
                    f"motor parameter {name!r} must be within {lo:g} … {hi:g} "
                    f"({_UNITS[name]}), got {value!r}"
                )
        p = self.pole_pairs
        if int(p) != p or not 1 <= p <= MAX_POLE_PAIRS:
            raise MotorFileError(
                f"motor parameter 'pole_pairs' must be an integer 1 … {MAX_POLE_PAIRS}, got {p!r}"
            )
        object.__setattr__(self, "pole_pairs", int(p))
        if self.rated_rpm > MAX_RPM:
            raise MotorFileError(
                f"motor parameter 'rated_rpm' must be at most {MAX_RPM:g} rpm (mechanical), "
                f"got {self.rated_rpm!r}"
            )
        for name in given:
            object.__setattr__(self, name, float(getattr(self, name)))

    @property
    def Ld(self) -> float:
        """Direct-axis inductance L_d (H): ``L_d`` if given, else ``L``."""
        return self.L if self.L_d is None else self.L_d

    @property
    def Lq(self) -> float:
        """Quadrature-axis inductance L_q (H): ``L_q`` if given, else ``L``."""
        return self.L if self.L_q is None else self.L_q

    @property
    def salient(self) -> bool:
        """Whether L_d ≠ L_q (an interior PM machine)."""
        return self.Ld != self.Lq

    @property
    def saliency(self) -> float:
        """Saliency ratio L_q / L_d (-); 1 for a surface machine."""
        return self.Lq / self.Ld

    def to_dict(self) -> dict[str, float | int]:
        """The motor file's keys and values (``L_d``, ``L_q`` only for a motor that has them)."""
        return {
            f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None
        }

    @classmethod
    def from_dict(
        cls, data: dict, *, source: str = "motor", required: tuple[str, ...] = ()
    ) -> MotorParams:
        """Build from a mapping, rejecting unknown keys.

        Parameters
        ----------
        data : dict
            Keys among ``R, L, psi_f, pole_pairs, J, rated_rpm, L_d, L_q`` (SI units, rpm);
            with ``L_d`` and ``L_q`` and no ``L``, L is their mean.
        source : str
            Name used in error messages (e.g. the file path).
        required : tuple of str
            Keys that must be present; the others default to the paper's motor.

        Raises
        ------
        MotorFileError
            On an unknown key, a missing required key, or a value out of its range.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise MotorFileError(
                f"{source}: unknown key(s) {', '.join(map(repr, unknown))}; "
                f"known keys are {', '.join(sorted(known))}"
            )
        if "L" not in data and all(k in data for k in _AXIS_INDUCTANCES):
            ld, lq = data["L_d"], data["L_q"]
            if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (ld, lq)):
                data = {**data, "L": 0.5 * (ld + lq)}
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
            ``J`` (kg·m²), ``rated_rpm`` (rpm), optionally ``L_d`` and ``L_q`` (H).
        required : tuple of str
            Keys that must be present.

        Raises
        ------
        MotorFileError
            If the file is missing, is not valid TOML, or has unknown or invalid keys.
        """
        data = read_toml_table(path, MotorFileError, "motor", "motor")
        return cls.from_dict(data, source=str(Path(path)), required=required)


def require_surface(motor: MotorParams, what: str) -> None:
    """Refuse a salient motor for ``what``, a model that holds only for L_d = L_q.

    Raises
    ------
    SalientMotorError
        If ``motor.salient``; the message names ``what`` and the estimators that take it.
    """
    if motor.salient:
        raise SalientMotorError(
            f"{what} is for surface motors (L_d = L_q) and this motor is salient "
            f"(L_d = {motor.Ld:g} H, L_q = {motor.Lq:g} H); use kind = 'ekf' (its "
            "active-flux form) or a surface motor file"
        )


def rpm_to_omega_e(rpm: float, pole_pairs: int) -> float:
    """Convert a mechanical speed in rpm to an electrical speed (rad/s)."""
    return rpm * 2.0 * math.pi / 60.0 * pole_pairs


def omega_e_to_rpm(omega_e: float, pole_pairs: int) -> float:
    """Convert an electrical speed (rad/s) to a mechanical speed in rpm."""
    return omega_e * 60.0 / (2.0 * math.pi * pole_pairs)
