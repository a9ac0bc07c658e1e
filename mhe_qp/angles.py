"""Angle wrapping: the one function every estimator, metric and plot uses."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["wrap_angle", "wrap_angle_array"]

_TWO_PI = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """Wrap an angle to (−π, π] (rad): −π maps to +π, +π stays +π."""
    w = math.fmod(a + math.pi, _TWO_PI)
    if w <= 0.0:
        w += _TWO_PI
    return w - math.pi


def wrap_angle_array(a: np.ndarray) -> np.ndarray:
    """Element-wise :func:`wrap_angle` of an array (rad), range (−π, π]."""
    w = np.fmod(np.asarray(a, dtype=float) + math.pi, _TWO_PI)
    w = np.where(w <= 0.0, w + _TWO_PI, w)
    return w - math.pi
