"""The speed-state MHE's options beyond its model (:class:`SpeedOptions`), checked once.

Shared by :class:`mhe_qp.estimators.speed_mhe.SpeedStateMhe` and the generated C
(:mod:`mhe_qp.codegen.speed_mhe`); :func:`mhe_qp.estimators.factory.speed_options` makes them
from the ``[nonlinear]`` table.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING

from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.config import NonlinearConfig
from mhe_qp.estimators.formulation import check_positive

if TYPE_CHECKING:
    from mhe_qp.estimators.speed_qp import NonlinearModel

__all__ = ["SpeedOptions"]

_NL = NonlinearConfig()  # the defaults live in mhe_qp.estimators.config


def _count(name: str, value: object, least: int) -> int:
    """``value`` as int if it is an integer (NumPy's too; not a bool) >= ``least``, else raise."""
    if isinstance(value, bool) or not (isinstance(value, numbers.Integral) and value >= least):
        raise InvalidParameterError(f"{name} must be an integer >= {least}, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class SpeedOptions:
    """The speed-state MHE's options beyond its model, shared by Python and the generated C.

    :class:`SpeedStateMhe` takes them as keyword arguments and the C generator
    (:func:`mhe_qp.codegen.speed_mhe.generate_speed_c`, :func:`mhe_qp.codegen.make_c_estimator`)
    as this object; :func:`mhe_qp.estimators.factory.speed_options` makes it from ``[nonlinear]``.
    They
    are checked here, once.

    Parameters
    ----------
    gate : float or None
        Innovation gate (Mahalanobis distance), None = none (see :class:`SpeedStateMhe`).
    gate_max_skips : int
        Consecutive rejections after which the next sample is used anyway.
    iterations : int
        Gauss–Newton iterations per sample (1: the real-time iteration).
    psi_hold : int
        Samples ψ_f is held after a reset (needs the ψ_f state).
    mirror_start : int
        Samples the mirror start (θ0 + π, −ω0) runs at most beside the first (needs the gate).
    mirror_margin : float
        Lead of one start's score (Σ min(d², gate²)) over the other's at which the pick is
        made before ``mirror_start`` samples (0: only at the end; 0 without a mirror start).
    startup : int
        Samples after a reset that run on the model's :meth:`startup_variant` (the speed a
        random walk, no torque coupling), 0 = none.
    startup_q_omega : float
        The start-up model's q_ω ((rad/s)² per step), > 0 with a start-up (0 without one).

    Raises
    ------
    InvalidParameterError
        On a value out of range, or a mirror start without the gate.
    """

    gate: float | None = None
    gate_max_skips: int = _NL.gate_max_skips
    iterations: int = _NL.iterations
    psi_hold: int = 0
    mirror_start: int = 0
    mirror_margin: float = 0.0
    startup: int = 0
    startup_q_omega: float = _NL.startup_q_omega

    def __post_init__(self) -> None:
        if self.gate is not None:
            object.__setattr__(self, "gate", check_positive("gate", self.gate))
        for name, least in (("gate_max_skips", 1), ("iterations", 1), ("psi_hold", 0),
                            ("mirror_start", 0), ("startup", 0)):  # fmt: skip
            object.__setattr__(self, name, _count(name, getattr(self, name), least))
        m = self.mirror_margin
        if isinstance(m, bool) or not (isinstance(m, numbers.Real) and math.isfinite(m) and m >= 0):
            raise InvalidParameterError(f"mirror_margin must be a finite number >= 0, got {m!r}")
        # no mirror start, no margin: one meaning, one cache key
        object.__setattr__(self, "mirror_margin", float(m) if self.mirror_start else 0.0)
        q = self.startup_q_omega
        if isinstance(q, bool) or not (isinstance(q, numbers.Real) and math.isfinite(q) and q >= 0):
            raise InvalidParameterError(f"startup_q_omega must be a finite number >= 0, got {q!r}")
        if self.startup:
            q = check_positive("startup_q_omega", q)
        # no start-up, no q_ω: one meaning, one cache key
        object.__setattr__(self, "startup_q_omega", float(q) if self.startup else 0.0)
        if self.mirror_start and self.gate is None:
            raise InvalidParameterError(
                "mirror_start scores the starts by the gate's d²: give gate"
            )

    def check_model(self, flux_state: bool) -> None:
        """Refuse ``psi_hold`` on a model without the ψ_f state."""
        if self.psi_hold and not flux_state:
            raise InvalidParameterError("psi_hold needs the ψ_f state (flux_state = true)")

    def startup_model(self, model: NonlinearModel) -> NonlinearModel | None:
        """The model of the first ``startup`` samples (None without a start-up).

        None too where the variant is the model itself (a random-walk speed of variance
        ``startup_q_omega`` already, as the EKF's model): nothing would change.

        Raises
        ------
        InvalidParameterError
            If the model has no ``startup_variant``.
        """
        if not self.startup:
            return None
        variant = getattr(model, "startup_variant", None)
        if variant is None:
            raise InvalidParameterError(
                "startup needs a model with startup_variant (formulations.nonlinear), "
                f"got {model!r}"
            )
        su = variant(self.startup_q_omega)
        same = not getattr(model, "mechanical", False) and tuple(su.q_diag) == tuple(model.q_diag)
        return None if same else su

    def for_model(self, model: NonlinearModel) -> tuple[SpeedOptions, NonlinearModel | None]:
        """These options for ``model`` and its start-up model (:meth:`startup_model`).

        The options lose a start-up that changes nothing (a model that is already its own
        start-up variant): one meaning, one generated package and cache key. The start-up
        model is built once.

        Raises
        ------
        InvalidParameterError
            As :meth:`startup_model`.
        """
        su = self.startup_model(model)
        if self.startup and su is None:
            return replace(self, startup=0), None  # normalised to 0 by __post_init__
        return self, su

    def as_dict(self) -> dict:
        """The options as keyword arguments of :class:`SpeedStateMhe` (JSON-ready)."""
        return asdict(self)
