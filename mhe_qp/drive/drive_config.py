"""The drive simulation's configuration: :class:`DriveConfig`, strictly validated, and its profiles.

A scenario's ``[drive]`` table sets these fields (:func:`config_fields`); a bad value raises
:class:`~mhe_qp.errors.InvalidParameterError` naming the field. Re-exported by
:mod:`mhe_qp.drive.sim`.
"""

from __future__ import annotations

import inspect
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import field, fields, replace
from typing import Annotated, Literal

import numpy as np
from pydantic import BeforeValidator, ConfigDict, Field, InstanceOf, ValidationError
from pydantic import dataclasses as pydantic_dataclasses

from mhe_qp.drive.inverter_params import FirmwareParams, SwitchingParams, check_inverter
from mhe_qp.drive.plant import INTEGRATORS
from mhe_qp.errors import InvalidParameterError
from mhe_qp.model.bounds import (
    MAX_CURRENT_A,
    MAX_LOAD_NM,
    MAX_RPM,
    MAX_SAMPLES,
    MAX_TS_S,
    MAX_VOLTAGE_V,
    MIN_TS_S,
)
from mhe_qp.model.motor import MotorParams

__all__ = [
    "CURRENT_CONTROLLERS",
    "TRUE_ANGLE",
    "DriveConfig",
    "config_fields",
    "model_with_mismatch",
    "profile_samples",
]

#: Name of the pseudo-estimator "true angle and speed" (an encoder).
TRUE_ANGLE = "true"
#: Current controllers.
CURRENT_CONTROLLERS: tuple[str, ...] = ("pi", "mpc")
#: Most RK4 sub-steps per period (more buys nothing at any T_s within the bounds).
_MAX_SUBSTEPS = 1000


# ---------------------------------------------------------------------------- configuration
def _profile(limit: float, unit: str) -> Callable[[object], tuple]:
    """Before-validator of a (t, value) profile: finite numbers, |value| ≤ limit, t sorted."""

    def number(v: object) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"must be a list of (t, value) number pairs, got {v!r}")
        f = float(v)
        if not math.isfinite(f):
            raise ValueError(f"must hold finite numbers, got {v!r}")
        return f

    def check(prof: object) -> tuple[tuple[float, float], ...]:
        if isinstance(prof, (str, bytes)) or not isinstance(prof, Sequence):
            raise ValueError(f"must be a list of (t, value) pairs, got {prof!r}")
        pts = []
        for q in prof:
            if isinstance(q, (str, bytes)) or not isinstance(q, Sequence) or len(q) != 2:
                raise ValueError(f"must be a list of (t, value) pairs, got {q!r}")
            pts.append((number(q[0]), number(q[1])))
        if not pts:
            raise ValueError("must have at least one (t, value) point")
        if any(b[0] < a[0] for a, b in itertools.pairwise(pts)):
            raise ValueError(f"times must be non-decreasing, got {tuple(pts)}")
        worst = max(abs(v) for _, v in pts)
        if worst > limit:
            raise ValueError(f"values must lie within ±{limit:g} {unit}, got {worst:g}")
        return tuple(pts)

    return check


def _one_line(exc: ValidationError) -> str:
    """The first error of a pydantic ValidationError as one line naming the field."""
    err = exc.errors(include_url=False)[0]
    msg = str(err["msg"]).removeprefix("Value error, ")
    loc = ".".join(str(p) for p in err["loc"])
    if not loc:  # a cross-field check: its message names the fields itself
        return f"DriveConfig: {msg}"
    if err["type"] == "value_error":  # a profile check: the message has the value
        return f"DriveConfig.{loc} {msg}"
    return f"DriveConfig.{loc}: {msg[:1].lower()}{msg[1:]}, got {err.get('input')!r}"


_Pos = Annotated[float, Field(gt=0.0)]
_NonNeg = Annotated[float, Field(ge=0.0)]
_SpeedProfile = Annotated[
    tuple[tuple[float, float], ...],
    BeforeValidator(_profile(MAX_RPM, "rpm")),
]
_LoadProfile = Annotated[
    tuple[tuple[float, float], ...],
    BeforeValidator(_profile(MAX_LOAD_NM, "N·m")),
]


@pydantic_dataclasses.dataclass(
    frozen=True,
    config=ConfigDict(
        strict=True, allow_inf_nan=False, arbitrary_types_allowed=True, extra="forbid"
    ),
)
class DriveConfig:
    """Everything about one simulated drive run except the estimators.

    Parameters
    ----------
    motor : MotorParams
        The simulated (true) motor.
    ts : float
        Control period T_s (s), within [``bounds.MIN_TS_S``, ``bounds.MAX_TS_S``].
    duration : float
        Simulated time (s): at least one period, at most ``bounds.MAX_SAMPLES`` periods.
    speed_profile : sequence of (t, rpm)
        Mechanical speed reference, linear between points (a step is two points at one t),
        held before the first and after the last; |rpm| ≤ ``bounds.MAX_RPM``.
    load_profile : sequence of (t, N·m)
        Load torque, same interpolation; |N·m| ≤ ``bounds.MAX_LOAD_NM``.
    speed_ramp_rpm_per_s : float
        Rate limit of the closed-loop speed reference (rpm/s), 0 = none.
    current_controller : {"pi", "mpc"}
        dq PI + SVPWM, or FCS-MPC.
    mpc_mode : {"one", "two"}
        One vector per period or two vectors with optimal duty.
    current_pi_bandwidth_hz, speed_pi_bandwidth_hz : float
        Bandwidths the current-PI and speed-PI gains are computed for (Hz); not the
        estimators' PLL frequency (``speed_bandwidth_hz`` of an MHE).
    i_max : float
        Current limit (A), ≤ ``bounds.MAX_CURRENT_A``.
    speed_filter_hz : float
        Cut-off of the first-order filter on the speed feedback (Hz).
    v_dc : float
        DC-link voltage (V), ≤ ``bounds.MAX_VOLTAGE_V``.
    dead_time : float
        Inverter dead time (s), shorter than ``ts``.
    delay : bool
        One-sample computational delay.
    noise_std : float
        Current measurement noise, standard deviation (A).
    adc_lsb : float
        Current quantisation step (A), 0 = none.
    seed : int
        Seed of the measurement noise (a non-negative integer).
    integrator : {"exact", "rk4"}
        Plant integration (see :class:`~mhe_qp.drive.plant.Pmsm`).
    substeps : int
        RK4 sub-steps per period.
    friction : float
        Viscous friction (N·m·s/rad).
    theta0 : float
        Initial rotor electrical angle (rad).
    startup : {"vf", "none"}
        Open-loop V/f start-up, or closed loop from t = 0.
    vf_boost_v : float
        V/f voltage at zero frequency (V).
    vf_ratio : float or None
        V/f ratio (V·s/rad electrical); None = ψ_f of the controller model.
    vf_accel_rpm_per_s : float
        V/f frequency ramp (rpm/s).
    switch_rpm : float
        Speed at which the loop closes (rpm).
    id_ramp_s : float
        Time for i_d to ramp to 0 after the switch (s).
    model : MotorParams or None
        Controller's motor model (decoupling, MPC prediction, V/f); None = the true motor.
    loss_theta_deg, loss_speed_frac, loss_time_s : float
        Loss-of-control criteria (see the module docstring).
    inverter : {"average", "switching"}
        The inverter's average model (:class:`~mhe_qp.drive.plant.Inverter`), or the
        switching-level inverter with its firmware (:mod:`mhe_qp.drive.switching_drive`).
    switching : SwitchingParams
        The switching inverter's devices, node capacitance, minimum pulse and timer clock.
    firmware : FirmwareParams
        The switching drive's current ADC, encoder and dead-time compensation.

    Every field is checked when the configuration is made, strictly (a bool is not a number,
    a float is not a seed, a string is not a bool, every float is finite); a bad value
    raises :class:`~mhe_qp.errors.InvalidParameterError` naming the field.
    """

    motor: InstanceOf[MotorParams] = field(default_factory=MotorParams)
    ts: Annotated[float, Field(ge=MIN_TS_S, le=MAX_TS_S)] = 1e-4
    duration: _Pos = 1.0
    speed_profile: _SpeedProfile = ((0.0, 1000.0),)
    load_profile: _LoadProfile = ((0.0, 0.0),)
    speed_ramp_rpm_per_s: _NonNeg = 0.0
    current_controller: Literal["pi", "mpc"] = "pi"
    mpc_mode: Literal["one", "two"] = "two"
    current_pi_bandwidth_hz: _Pos = 300.0
    speed_pi_bandwidth_hz: _Pos = 15.0
    i_max: Annotated[float, Field(gt=0.0, le=MAX_CURRENT_A)] = 10.0
    speed_filter_hz: _Pos = 300.0
    v_dc: Annotated[float, Field(gt=0.0, le=MAX_VOLTAGE_V)] = 300.0
    dead_time: _NonNeg = 0.0
    delay: bool = True
    noise_std: Annotated[float, Field(ge=0.0, le=MAX_CURRENT_A)] = 0.01
    adc_lsb: Annotated[float, Field(ge=0.0, le=MAX_CURRENT_A)] = 0.0
    seed: Annotated[int, Field(ge=0)] = 0
    integrator: Literal[INTEGRATORS] = "exact"  # type: ignore[valid-type]
    substeps: Annotated[int, Field(ge=1, le=_MAX_SUBSTEPS)] = 10
    friction: _NonNeg = 0.0
    theta0: float = 0.0
    startup: Literal["vf", "none"] = "vf"
    vf_boost_v: Annotated[float, Field(ge=0.0, le=MAX_VOLTAGE_V)] = 2.0
    vf_ratio: _Pos | None = None
    vf_accel_rpm_per_s: _Pos = 2000.0
    switch_rpm: Annotated[float, Field(ge=0.0, le=MAX_RPM)] = 300.0
    id_ramp_s: _Pos = 0.02
    model: InstanceOf[MotorParams] | None = None
    loss_theta_deg: Annotated[float, Field(gt=0.0, le=180.0)] = 90.0
    loss_speed_frac: _Pos = 0.5
    loss_time_s: _Pos = 0.05
    inverter: Literal["average", "switching"] = "average"
    switching: SwitchingParams = field(default_factory=SwitchingParams)
    firmware: FirmwareParams = field(default_factory=FirmwareParams)

    def __post_init__(self) -> None:
        # cross-field checks (pydantic has checked each field on its own)
        if self.duration > MAX_SAMPLES * self.ts:
            raise ValueError(
                f"duration / ts must be at most {MAX_SAMPLES} samples, got "
                f"duration = {self.duration!r} s at ts = {self.ts!r} s"
            )
        if self.n_samples < 1:
            raise ValueError(
                f"duration must be at least one period ts = {self.ts!r} s, got {self.duration!r}"
            )
        if self.dead_time >= self.ts:
            raise ValueError(
                f"dead_time must be shorter than ts = {self.ts!r} s, got {self.dead_time!r}"
            )
        check_inverter(self)

    @property
    def n_samples(self) -> int:
        """Number of control periods simulated."""
        return round(self.duration / self.ts)

    @property
    def controller_model(self) -> MotorParams:
        """The controller's motor model."""
        return self.model or self.motor


def _raise_named(cls: type) -> type:
    """Make a pydantic dataclass raise InvalidParameterError (one line, the field named)."""
    validated_init = cls.__init__

    def __init__(self, *args, **kwargs) -> None:
        try:
            validated_init(self, *args, **kwargs)
        except ValidationError as exc:
            raise InvalidParameterError(_one_line(exc)) from None

    __init__.__doc__ = validated_init.__doc__
    __init__.__signature__ = inspect.signature(cls)
    cls.__init__ = __init__
    return cls


_raise_named(DriveConfig)


def config_fields() -> list[str]:
    """Names of the :class:`DriveConfig` fields (what a scenario's ``[drive]`` table may set)."""
    return [f.name for f in fields(DriveConfig)]


def model_with_mismatch(motor: MotorParams, r: float = 1.0, l: float = 1.0, psi_f: float = 1.0):
    """The motor with R, L (L_d, L_q), ψ_f multiplied by the given factors (a model error)."""
    axes = {} if motor.L_d is None else {"L_d": motor.Ld * l, "L_q": motor.Lq * l}
    return replace(motor, R=motor.R * r, L=motor.L * l, psi_f=motor.psi_f * psi_f, **axes)


def profile_samples(points: Sequence[tuple[float, float]], t: np.ndarray) -> np.ndarray:
    """Piecewise-linear profile at times t (s).

    Linear between points, held before the first and after the last; two points at the same
    time make a step, the second value holding from that time on.
    """
    tp = np.array([q[0] for q in points], dtype=float)
    vp = np.array([q[1] for q in points], dtype=float)
    idx = np.searchsorted(tp, t, side="right")
    i0 = np.clip(idx - 1, 0, tp.size - 1)
    i1 = np.clip(idx, 0, tp.size - 1)
    span = tp[i1] - tp[i0]
    frac = np.where(span > 0, (t - tp[i0]) / np.where(span > 0, span, 1.0), 0.0)
    return vp[i0] + frac * (vp[i1] - vp[i0])
