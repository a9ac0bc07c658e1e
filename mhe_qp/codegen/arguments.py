"""What the entry points of a generated package accept, and the status of a refusal.

Every exported function checks its arguments before it touches the state (DESIGN §9 lists
the statuses of a step): a NULL pointer, a non-finite angle or speed, a speed beyond
:func:`omega_max` or a negative count is refused with
``<PREFIX>_STATUS_INVALID_ARGUMENT`` (:data:`STATUS_INVALID_ARGUMENT`). ``init`` and
``restart`` then still leave a usable state (started at θ = 0, ω = 0), so that an estimator
given a NaN at start-up recovers at its next samples instead of carrying the NaN.
"""

from __future__ import annotations

import math

from mhe_qp.errors import InvalidParameterError
from mhe_qp.model.bounds import IMPLAUSIBLE_FACTOR, plausible_limits
from mhe_qp.model.motor import MotorParams

__all__ = ["STATUS_INVALID_ARGUMENT", "omega_max", "sample_limits"]

#: Status of a refused argument (distinct from the per-sample statuses −1 … −4).
STATUS_INVALID_ARGUMENT = -5


def omega_max(motor: MotorParams) -> float:
    """Largest electrical speed ``init``/``restart`` accept (rad/s).

    :data:`~mhe_qp.model.bounds.IMPLAUSIBLE_FACTOR` times the rated electrical speed, the
    factor the plausible current and voltage limits use.
    """
    return IMPLAUSIBLE_FACTOR * motor.rated_rpm * 2.0 * math.pi / 60.0 * motor.pole_pairs


def sample_limits(
    motor: MotorParams, i_max: float | None = None, u_max: float | None = None
) -> dict[str, float]:
    """The plausible-sample limits of a generated package: beyond them a sample is bad.

    Parameters
    ----------
    motor : MotorParams
        Gives the defaults (:func:`mhe_qp.model.bounds.plausible_limits`).
    i_max, u_max : float, optional
        Largest plausible |i_α|, |i_β| (A) and |u_α|, |u_β| (V); None takes the motor's.

    Returns
    -------
    dict
        ``{"i_max": A, "u_max": V}``, both positive and finite.

    Raises
    ------
    InvalidParameterError
        If a given limit is not a positive finite number.
    """
    i_def, u_def = plausible_limits(motor.R, motor.psi_f, motor.pole_pairs, motor.rated_rpm)
    limits = {}
    for name, value, default in (("i_max", i_max, i_def), ("u_max", u_max, u_def)):
        v = float(default if value is None else value)
        if not (math.isfinite(v) and v > 0):
            raise InvalidParameterError(f"{name} must be a positive finite number, got {value!r}")
        limits[name] = v
    return limits
