"""Start from any rotor angle: several estimators from angles spread over the turn, keep one.

A back-EMF estimator started more than about 90° from the true angle can lock onto the
mirror solution and stay there (measured for the active-flux EKF: 155° rms when started 2 rad
off). :class:`MultiStart` runs ``n`` copies started at θ0 + 2πj/n for ``samples`` samples, sums
each copy's squared Mahalanobis innovation (``nu2``) over that time, and from then on runs
only the copy with the smallest sum. Meanwhile it returns the copy that is best so far, with
status 1 (converging), or −1 for a sample every copy refused (not counted towards the choice).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from mhe_qp.errors import InvalidParameterError

__all__ = ["MultiStart"]


class MultiStart:
    """``n`` copies of an estimator from spread start angles; the most consistent one wins.

    Parameters
    ----------
    make : callable
        Returns a new estimator with ``reset``, ``step`` and an ``nu2`` attribute (the squared
        innovation of its last step), e.g. ``lambda: EkfSalient(motor, ts)``.
    n : int
        Number of start angles (>= 2).
    samples : int
        Samples before the choice (>= 1).
    skip : int
        Samples at the start left out of the sums (the covariances are still large).

    Raises
    ------
    InvalidParameterError
        On n < 2, samples < 1 or skip >= samples.
    """

    def __init__(
        self, make: Callable[[], object], *, n: int = 4, samples: int = 500, skip: int = 100
    ) -> None:
        if n < 2 or samples < 1 or not 0 <= skip < samples:
            raise InvalidParameterError(
                f"need n >= 2 and 0 <= skip < samples, got n={n}, samples={samples}, skip={skip}"
            )
        self.copies = [make() for _ in range(n)]
        self.samples, self.skip = samples, skip
        self.reset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Restart every copy, the j-th at θ0 + 2πj/n (electrical rad), all at ω0 (rad/s)."""
        n = len(self.copies)
        for j, c in enumerate(self.copies):
            c.reset(theta0 + 2.0 * math.pi * j / n, omega0)
        self.score = [0.0] * n
        self.k, self.chosen = 0, None

    @property
    def current(self) -> object:
        """The chosen copy, or the best so far."""
        if self.chosen is not None:
            return self.chosen
        return self.copies[min(range(len(self.copies)), key=self.score.__getitem__)]

    def __getattr__(self, name: str) -> object:
        # sigma_theta, theta_e, … of the current copy (only names not found on MultiStart)
        if name.startswith("_") or "copies" not in self.__dict__:
            raise AttributeError(name)
        return getattr(self.current, name)

    def step(self, i_ab: Sequence[float], u_ab_prev: Sequence[float]) -> tuple[float, float, int]:
        """Take i_k (A) and u_{k−1} (V); return (θ̂_e rad, ω̂_e rad/s, status)."""
        if self.chosen is not None:
            return self.chosen.step(i_ab, u_ab_prev)
        out = [c.step(i_ab, u_ab_prev) for c in self.copies]
        if all(o[2] < 0 for o in out):  # a refused sample: nothing counted, the best so far
            th, w, _ = out[min(range(len(out)), key=self.score.__getitem__)]
            return th, w, -1
        self.k += 1
        if self.k > self.skip:
            for j, c in enumerate(self.copies):
                self.score[j] += c.nu2
        best = min(range(len(out)), key=self.score.__getitem__)
        if self.k >= self.samples:
            self.chosen = self.copies[best]
            return out[best]
        th, w, status = out[best]
        return th, w, max(status, 1)  # converging until the choice
