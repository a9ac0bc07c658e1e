"""The inverter's voltage error as the estimators model it (``[inverter_model]``, DESIGN §8).

A drive's log holds the voltage its firmware *commanded*; the motor receives

    u_applied = u_logged − Δu(i),   Δv_x = V_err · s(i_x) + r_inv · i_x   (x = a, b, c)

per phase, with s the smoothed sign s(i) = i / √(i² + i_0²) (−1 … 1, slope 1/i_0 at zero;
only +, ×, ÷ and √, so the generated C needs nothing but ``sqrt``), V_err the error voltage
(dead time · V_dc / T_pwm minus the firmware's nominal compensation, plus the device drop,
V) and r_inv a resistive part (Ω). Δu_αβ is the amplitude-invariant Clarke transform of
(Δv_a, Δv_b, Δv_c), which removes the common mode (DESIGN §5, §8); the phase currents are
i_a = i_α, i_b = −½ i_α + (√3/2) i_β, i_c = −½ i_α − (√3/2) i_β. The resistive part is the
Clarke transform of r_inv · i_abc = r_inv · i_αβ: a series resistance, which the models add to
the motor's R (the exact ZOH step then integrates it exactly).

Which current: the state's current at the start of the period, i_k for the voltage held over
[t_k, t_{k+1}) (the average inverter model of :class:`mhe_qp.drive.plant.Inverter` takes the
same current); what a period sees when its current crosses zero inside it is not modelled.

Modes (:class:`InverterModelConfig`):

``off``
    u_applied = u_logged.
``fixed``
    V_err and r_inv as configured (from commissioning or an inverter file).
``estimate``
    V_err a state of the speed-state MHE and of the EKF (the last state, a random walk whose
    prior mean is ``v_err``, variance ``p0_v_err``); r_inv as configured.
``auto`` (default)
    ``fixed`` when the log declares its voltage commanded and the values come from a
    commissioning fit (``commissioned``, set from a commissioned inverter file), else ``off``
    (:func:`resolve_mode`). Never ``estimate``, and not a nominal inverter file's values: on
    the switching-level cases an estimated V_err trades against the angle during the start
    (it locked some onto a wrong angle) and a nominal V_err made most cases worse than no
    model (mhe_qp/docs/inverter_model.md); both are asked for by name.

Excitation. V_err is told apart from a resistance or a back-EMF error only when the current
signs change: at a steady current V_err · s(i) is a constant voltage, as an R error's. The
random walk of V_err therefore runs on the sign pattern's changes, not on time: its process
noise over the step from i_k to i_{k+1} is q_v_err · max(e_k, :data:`EXCITATION_FLOOR`) with
the excitation e_k = ½ Σ_x |s(i_x,k+1) − s(i_x,k)| (one phase's full zero crossing is 1; a
turn of the current vector, six). At standstill or a steady DC current V_err's variance no
longer grows, so the estimate holds what the last zero crossings taught it and moves only by
as much as its (shrinking) variance lets the data move it. The excitation is computed from the
measured currents of the sample leaving the window and the next one, in the arrival EKF's time
update (Python and C alike); inside the window V_err's random walk has the floor's variance.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from mhe_qp.errors import InvalidParameterError

__all__ = [
    "EXCITATION_FLOOR",
    "InverterModel",
    "InverterModelConfig",
    "delta_u_ab",
    "excitation",
    "phase_signs",
    "resolve_mode",
    "smooth_sign",
]

#: Excitation (in phase zero crossings) that V_err's random walk has per step even when no
#: current sign changes: its variance in the window, which the C's noise-on-every-state
#: recursion needs > 0, and the arrival's at a steady current.
EXCITATION_FLOOR = 1e-4
_SQRT3 = math.sqrt(3.0)
_HALF_SQRT3 = 0.5 * _SQRT3

_Real = Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]
_NonNeg = Annotated[float, Field(ge=0.0, le=1e6, allow_inf_nan=False)]
_Pos = Annotated[float, Field(gt=0.0, le=1e6, allow_inf_nan=False)]


class InverterModelConfig(BaseModel):
    """``[inverter_model]``: the inverter voltage-error model of the estimators.

    Attributes
    ----------
    mode : {"auto", "off", "fixed", "estimate"}
        See the module docstring; ``auto`` is ``fixed`` on a log that declares its voltage
        commanded when the values are ``commissioned``, else ``off``.
    v_err : float
        Error voltage V_err (V): the value (``fixed``) or the prior mean (``estimate``);
        negative where the firmware's compensation exceeds the true error.
    r_inv : float
        Resistive part of the inverter per phase (Ω), added to the motor's R.
    i_smooth : float
        Width i_0 of the smoothed sign s(i) = i / √(i² + i_0²) (A).
    q_v_err : float
        ``estimate``: process noise of V_err per unit of excitation (V² per phase zero
        crossing).
    p0_v_err : float
        ``estimate``: variance of V_err after a reset (V²).
    commissioned : bool
        ``v_err``, ``r_inv`` and ``i_smooth`` come from a commissioning fit (a commissioned
        inverter file sets it); ``auto`` fixes the model at them on a commanded log.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)

    mode: Literal["auto", "off", "fixed", "estimate"] = "auto"
    v_err: _Real = 0.0
    r_inv: _NonNeg = 0.0
    i_smooth: _Pos = 0.05
    q_v_err: _Pos = 1e-5
    p0_v_err: _Pos = 1.0
    commissioned: bool = False


def resolve_mode(config: InverterModelConfig, voltage: str | None = None) -> str:
    """The mode ``config`` means for a log whose voltage is ``voltage``.

    Parameters
    ----------
    config : InverterModelConfig
    voltage : {"commanded", "exact", "measured", "reconstructed"} or None
        What the log's voltage column holds, as the log declares it; None: not declared.
        ``reconstructed``: the reader has already turned the duties into the applied
        voltage with the commissioned per-period model (:mod:`mhe_qp.logio.period_voltage`).

    Returns
    -------
    str
        ``"off"``, ``"fixed"`` or ``"estimate"``: ``auto`` is ``fixed`` for a commanded
        voltage when ``config`` holds commissioned values (``config.commissioned``), and
        ``off`` otherwise; the other modes are what they say.

    Raises
    ------
    InvalidParameterError
        On an unknown ``voltage``.
    """
    if voltage not in (None, "commanded", "exact", "measured", "reconstructed"):
        raise InvalidParameterError(
            "the log's voltage must be declared commanded, exact, measured or reconstructed, "
            f"got {voltage!r}"
        )
    if config.mode != "auto":
        return config.mode
    return "fixed" if voltage == "commanded" and config.commissioned else "off"


@dataclass(frozen=True)
class InverterModel:
    """The inverter model a built estimator model carries (a resolved, non-off mode).

    Parameters
    ----------
    estimate : bool
        V_err a state (True) or the fixed ``v_err`` (False).
    v_err : float
        Error voltage, or its prior mean (V).
    r_inv : float
        Resistive part (Ω), ≥ 0.
    i_smooth : float
        Width of the smoothed sign (A), > 0.
    q_v_err : float
        Process noise of V_err per phase zero crossing (V²), > 0 (``estimate``).
    p0_v_err : float
        Variance of V_err after a reset (V²), > 0 (``estimate``).

    Raises
    ------
    InvalidParameterError
        On a value out of range.
    """

    estimate: bool
    v_err: float = 0.0
    r_inv: float = 0.0
    i_smooth: float = 0.05
    q_v_err: float = 1e-5
    p0_v_err: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.estimate, bool):
            raise InvalidParameterError(f"estimate must be a bool, got {self.estimate!r}")
        _check("v_err", self.v_err, least=None)
        _check("r_inv", self.r_inv, least="ge")
        for name in ("i_smooth", "q_v_err", "p0_v_err"):
            _check(name, getattr(self, name), least="gt")
        for name in ("v_err", "r_inv", "i_smooth", "q_v_err", "p0_v_err"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @classmethod
    def from_config(
        cls, config: InverterModelConfig, voltage: str | None = None
    ) -> InverterModel | None:
        """The model of ``config`` for a log whose voltage is ``voltage`` (None when off)."""
        mode = resolve_mode(config, voltage)
        if mode == "off":
            return None
        return cls(
            mode == "estimate",
            config.v_err,
            config.r_inv,
            config.i_smooth,
            config.q_v_err,
            config.p0_v_err,
        )

    @property
    def q_window(self) -> float:
        """V_err's process noise per step inside the window (V²): the floor's."""
        return self.q_v_err * EXCITATION_FLOOR

    def q_excess(self, e: float) -> float:
        """The arrival's V_err noise beyond :attr:`q_window` at excitation ``e`` (V²)."""
        return self.q_v_err * max(e - EXCITATION_FLOOR, 0.0)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready fields (for generation metadata and cache keys)."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _check(name: str, v: object, *, least: str | None) -> None:
    """Refuse a non-number, a non-finite one, and one below 0 (``ge``) or not above (``gt``)."""
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if ok and least is not None:
        ok = v >= 0 if least == "ge" else v > 0
    if not ok:
        bound = {None: "", "ge": " >= 0", "gt": " > 0"}[least]
        raise InvalidParameterError(
            f"inverter_model.{name} must be a finite number{bound}, got {v!r}"
        )


def smooth_sign(i: Any, i0: float, sqrt: Callable[[Any], Any] = math.sqrt) -> Any:
    """s(i) = i / √(i² + i_0²): the smoothed sign of a current ``i`` (A), width ``i0`` (A).

    ``sqrt`` is the square root of ``i``'s type (``casadi.sqrt`` for CasADi expressions).
    """
    return i / sqrt(i * i + i0 * i0)


def phase_signs(i_a: Any, i_b: Any, i0: float, sqrt: Callable[[Any], Any] = math.sqrt):
    """(s(i_a), s(i_b), s(i_c)) of the αβ current (i_α, i_β) (A)."""
    pa = i_a
    pb = -0.5 * i_a + _HALF_SQRT3 * i_b
    pc = -0.5 * i_a - _HALF_SQRT3 * i_b
    return smooth_sign(pa, i0, sqrt), smooth_sign(pb, i0, sqrt), smooth_sign(pc, i0, sqrt)


def delta_u_ab(
    i_a: Any, i_b: Any, v_err: Any, i0: float, sqrt: Callable[[Any], Any] = math.sqrt
) -> tuple[Any, Any]:
    """Δu_αβ = Clarke(V_err · s(i_abc)) (V) at the αβ current (i_α, i_β) (A).

    The resistive part r_inv · i is not included (it is the model's series resistance).
    Works on floats and CasADi expressions alike (``sqrt`` of their type).
    """
    sa, sb, sc = phase_signs(i_a, i_b, i0, sqrt)
    return v_err * ((2.0 * sa - sb - sc) / 3.0), v_err * ((sb - sc) / _SQRT3)


def excitation(i0_ab: Any, i1_ab: Any, i0: float) -> float:
    """The excitation ½ Σ_x |s(i'_x) − s(i_x)| from one αβ current to the next (A).

    In phase zero crossings: one phase's full crossing is 1 (see the module docstring).
    """
    s0 = phase_signs(float(i0_ab[0]), float(i0_ab[1]), i0)
    s1 = phase_signs(float(i1_ab[0]), float(i1_ab[1]), i0)
    return 0.5 * sum(abs(b - a) for a, b in zip(s0, s1, strict=True))
