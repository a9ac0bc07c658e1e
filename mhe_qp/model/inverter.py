"""Inverter parameters: what a drive's firmware and its power stage do to the logged voltage.

An *inverter file* (TOML, top-level keys or an ``[inverter]`` table, like the motor file)
describes the 2-level inverter whose duties or commanded voltage a log holds (DESIGN §8).
It is kept apart from :class:`~mhe_qp.model.motor.MotorParams`: the motor is the estimator's
model, the inverter says how far the logged voltage is from the voltage the motor received.

Per phase x ∈ {a, b, c}, duty d_x (share of the period the upper switch is told to conduct,
as loaded into the timer), DC link V_dc, dead time t_d, PWM period T_pwm, phase current i_x
(positive out of the inverter leg into the motor)::

    v_x ≈ d_x V_dc − Δv_x(i_x),   Δv_x(i) = V_err·s(i / i_smooth) + r_inv·i

with s a sign that ramps linearly through zero over ±i_smooth. From the nominal values,
against the voltage of the duties as loaded (d_x V_dc): V_err = t_d V_dc / T_pwm plus the
device's constant drop, r_inv the device's resistance, whether or not the duties carry the
firmware's compensation (a compensating firmware loads d_x = d_ref,x + sgn(i_x) t_d,nom /
T_pwm, and the dead time takes the full t_d off that). Against a *commanded* voltage that a
compensating firmware logs (u_αβ or u_dq: its reference, the compensation left out) only
the mismatch (t_d − t_d,nom) V_dc / T_pwm is left, i.e. 0 with the nominal t_d, plus the
drop. From a standstill commissioning (``mhe-qp identify inverter fit``) per-phase values
``v_err``, ``r_inv``, ``i_smooth`` replace the nominal ones. The device drops are those of
DESIGN §8 at a duty near ½:

==========  ==================================  =====================================
device      constant drop (part of V_err)       resistive part r_inv
==========  ==================================  =====================================
ideal       0                                   0
mosfet      0 (synchronous rectification)       r_on
igbt        (v_ce0 + v_f) / 2                   (r_ce + r_f) / 2
==========  ==================================  =====================================

``delay`` is the firmware's computational delay as the log shows it: a firmware that logs the
duty it has just computed from i_k (applied from t_{k+1} on) has ``delay = 1``, and the
reader moves the voltage columns down by that many rows (DESIGN §5: row k holds the voltage
applied over [t_k, t_k + T_s)). ``voltage`` says what the log's voltage is: ``commanded`` (what
the firmware set: the inverter's error is in it), ``measured`` (phase or line voltages
measured and averaged over the period) or ``exact`` (a simulation's applied average voltage).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

from mhe_qp.errors import MheQpError
from mhe_qp.model.bounds import MAX_CURRENT_A, MAX_TS_S, MAX_VOLTAGE_V
from mhe_qp.model.inverter_period import PeriodInverter
from mhe_qp.model.tomlfile import read_toml_table

__all__ = ["DEVICES", "VOLTAGE_KINDS", "InverterError", "InverterFileError", "InverterParams"]

#: Device types of the power stage.
DEVICES: tuple[str, ...] = ("ideal", "mosfet", "igbt")
#: What the logged voltage is.
VOLTAGE_KINDS: tuple[str, ...] = ("commanded", "measured", "exact")
#: Largest accepted dead time (s): beyond it a value is a unit slip (µs written as s).
MAX_DEAD_TIME_S = 1e-3


class InverterFileError(MheQpError, ValueError):
    """An inverter TOML file is missing, unreadable, or has unknown or invalid keys."""


def _tuple(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


_Volt = Annotated[float, Field(ge=0.0, le=MAX_VOLTAGE_V, allow_inf_nan=False)]
_Ohm = Annotated[float, Field(ge=0.0, le=1e6, allow_inf_nan=False)]
_Amp = Annotated[float, Field(gt=0.0, le=MAX_CURRENT_A, allow_inf_nan=False)]
_SignedAmp = Annotated[float, Field(ge=-MAX_CURRENT_A, le=MAX_CURRENT_A, allow_inf_nan=False)]
_SignedOhm = Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]
_Phase3 = Annotated[tuple[_Volt, _Volt, _Volt], BeforeValidator(_tuple)]
_Phase3Ohm = Annotated[tuple[_SignedOhm, _SignedOhm, _SignedOhm], BeforeValidator(_tuple)]
_Phase3Amp = Annotated[tuple[_Amp, _Amp, _Amp], BeforeValidator(_tuple)]
_Phase3Off = Annotated[tuple[_SignedAmp, _SignedAmp, _SignedAmp], BeforeValidator(_tuple)]
_Gain = Annotated[float, Field(gt=0.5, lt=2.0, allow_inf_nan=False)]
_Phase3Gain = Annotated[tuple[_Gain, _Gain, _Gain], BeforeValidator(_tuple)]

#: The class the error models report (V, Ω, A per phase a, b, c).
InverterError = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, ...]]


class InverterParams(BaseModel):
    """A 2-level inverter and the firmware that logs its voltage (all SI).

    Attributes
    ----------
    dead_time : float
        Nominal dead time t_d per switching edge pair (s).
    t_pwm : float or "auto"
        PWM period T_pwm (s); ``"auto"``: the log's sample time (one sample per period).
    pwm : {"center", "edge"}
        Centre-aligned (currents sampled at the carrier peak) or edge-aligned PWM.
    v_dc : float or None
        DC-link voltage (V) when the log has no ``v_dc`` column.
    compensated : bool
        The logged duties already carry the firmware's dead-time compensation, computed
        with ``dead_time``.
    delay : int
        Rows by which the logged voltage or duty is early (0 … 3): 1 for a firmware that logs
        the duty it has just computed from i_k.
    device : {"ideal", "mosfet", "igbt"}
        Power devices (their drops, see the module docstring).
    r_on : float
        MOSFET on-resistance (Ω).
    v_ce0, r_ce : float
        IGBT threshold voltage (V) and slope resistance (Ω).
    v_f, r_f : float
        Free-wheeling diode forward voltage (V) and slope resistance (Ω).
    voltage : {"commanded", "measured", "exact"}
        What the log's voltage is (the module docstring).
    i_rated : float or None
        Rated peak phase current of the inverter (A): the commissioning plan's largest
        current is half of it unless given.
    v_err, r_inv, i_smooth : 3 floats or None
        Commissioned V–I curve per phase a, b, c: error voltage (V), resistive slope (Ω),
        half-width of the zero-current ramp (A). None: not commissioned.
    i_offset : 3 floats or None
        Current-sensor offsets per phase found with the PWM off (A). The reader removes them
        only with the per-period model (a firmware that removes its own offsets has ~0 here).
    i_gain : 3 floats or None
        Relative gains of three current sensors (-, mean 1), from the commissioning's
        zero-sum test; the reader divides the three sampled phase currents by them (after
        the offsets), with the per-period model only.
    comp_threshold : float
        The firmware compensation's sign threshold (A): sgn_th(i) = clamp(i / threshold, −1, 1);
        0 the plain sign. Used to recover the duties from a commanded voltage.
    comp_lag : int
        Rows between the sampled current the compensation took and the row whose duty it set
        (0 … 3; 1 with the one-period computational delay).
    period_dead_time, period_c_node, period_v_drop, period_r, period_inductance : float or None
        The commissioned per-period model (:mod:`mhe_qp.model.inverter_period`): effective dead
        time (s), node capacitance (F), the devices' constant drop (V), their resistance beyond
        the motor file's R (Ω), the inductance the ripple is computed with (H). When all are
        given the reader turns duties (or a commanded voltage, via the compensation above) into
        the applied voltage period by period and declares it ``reconstructed``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)

    dead_time: Annotated[float, Field(ge=0.0, le=MAX_DEAD_TIME_S, allow_inf_nan=False)] = 0.0
    t_pwm: Annotated[float, Field(gt=0.0, le=MAX_TS_S, allow_inf_nan=False)] | Literal["auto"] = (
        "auto"
    )
    pwm: Literal["center", "edge"] = "center"
    v_dc: Annotated[float, Field(gt=0.0, le=MAX_VOLTAGE_V, allow_inf_nan=False)] | None = None
    compensated: bool = False
    delay: int = Field(0, ge=0, le=3)
    device: Literal["ideal", "mosfet", "igbt"] = "ideal"
    r_on: _Ohm = 0.0
    v_ce0: _Volt = 0.0
    r_ce: _Ohm = 0.0
    v_f: _Volt = 0.0
    r_f: _Ohm = 0.0
    voltage: Literal["commanded", "measured", "exact"] = "commanded"
    i_rated: _Amp | None = None
    v_err: _Phase3 | None = None
    r_inv: _Phase3Ohm | None = None
    i_smooth: _Phase3Amp | None = None
    i_offset: _Phase3Off | None = None
    i_gain: _Phase3Gain | None = None
    comp_threshold: Annotated[float, Field(ge=0.0, le=MAX_CURRENT_A, allow_inf_nan=False)] = 0.0
    comp_lag: int = Field(1, ge=0, le=3)
    period_dead_time: (
        Annotated[float, Field(ge=0.0, le=MAX_DEAD_TIME_S, allow_inf_nan=False)] | None
    ) = None
    period_c_node: Annotated[float, Field(ge=0.0, le=1e-3, allow_inf_nan=False)] | None = None
    period_v_drop: _Volt | None = None
    period_r: _SignedOhm | None = None
    period_inductance: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] | None = None

    # ------------------------------------------------------------------ model
    @property
    def commissioned(self) -> bool:
        """Whether the file holds a commissioned V–I curve (``v_err``, ``r_inv``, ``i_smooth``)."""
        return self.v_err is not None and self.r_inv is not None and self.i_smooth is not None

    @property
    def period_model(self) -> PeriodInverter | None:
        """The commissioned per-period model, or None when the file has none (all ``period_*``)."""
        vals = (self.period_dead_time, self.period_c_node, self.period_v_drop, self.period_r)
        if any(v is None for v in vals) or self.period_inductance is None:
            return None
        td, c, v0, r = (float(v) for v in vals)
        return PeriodInverter(td, c, v0, r, v0, r)

    def resolved_t_pwm(self, ts: float) -> float:
        """T_pwm (s): the configured one, else the log's sample time ``ts``."""
        return float(ts) if self.t_pwm == "auto" else float(self.t_pwm)

    def device_drop(self) -> tuple[float, float]:
        """(constant drop V, resistive part Ω) of the conducting devices at a duty near ½."""
        if self.device == "mosfet":
            return 0.0, self.r_on
        if self.device == "igbt":
            return 0.5 * (self.v_ce0 + self.v_f), 0.5 * (self.r_ce + self.r_f)
        return 0.0, 0.0

    def nominal_error_voltage(self, v_dc: float, ts: float, *, from_duties: bool) -> float:
        """V_err from the nominal values (V): dead-time part + the device's constant drop.

        Parameters
        ----------
        v_dc : float
            DC-link voltage (V).
        ts : float
            Sample time (s), the PWM period when ``t_pwm = "auto"``.
        from_duties : bool
            The voltage is that of the duties as loaded (d_x V_dc): the dead time's full
            t_d V_dc / T_pwm. Otherwise (a commanded u_αβ or u_dq) the part a compensating
            firmware has already removed is left out (``compensated``: 0).
        """
        full = self.dead_time * v_dc / self.resolved_t_pwm(ts)
        dead = full if from_duties or not self.compensated else 0.0
        return dead + self.device_drop()[0]

    def error_model(self, v_dc: float | None, ts: float, *, from_duties: bool) -> InverterError:
        """Per-phase (V_err V, r_inv Ω, i_smooth A) for Δv_x = V_err s(i/i_smooth) + r_inv i.

        The commissioned curve when the file has one (it was fitted against the voltage
        the commissioning log held, duties or commanded), else the nominal values
        (:meth:`nominal_error_voltage`; ``v_dc`` is then needed, from the log or the file;
        i_smooth is then 0: a plain sign).

        Raises
        ------
        InverterFileError
            Without a commissioned curve and without any DC-link voltage.
        """
        if self.commissioned:
            return self.v_err, self.r_inv, self.i_smooth  # type: ignore[return-value]
        vdc = v_dc if v_dc is not None else self.v_dc
        if vdc is None and self.dead_time == 0.0:
            vdc = 0.0  # no dead time: V_dc does not matter
        if vdc is None:
            raise InverterFileError(
                "inverter: no DC-link voltage for the nominal error voltage; give v_dc in the "
                "inverter file or a v_dc column"
            )
        v = self.nominal_error_voltage(float(vdc), ts, from_duties=from_duties)
        r = self.device_drop()[1]
        return (v, v, v), (r, r, r), (0.0, 0.0, 0.0)

    # ------------------------------------------------------------------ files
    @classmethod
    def from_dict(cls, data: dict, *, source: str = "inverter") -> InverterParams:
        """Validate a mapping (as read from TOML); unknown keys are refused.

        Raises
        ------
        InverterFileError
            One line naming ``source`` and the key.
        """
        try:
            return cls.model_validate(dict(data))
        except ValidationError as exc:
            e = exc.errors()[0]
            key = ".".join(
                str(x) for x in e["loc"] if not str(x).startswith(("literal[", "constr"))
            )
            msg = "unknown key" if e["type"] == "extra_forbidden" else e["msg"]
            if e["type"] != "extra_forbidden" and "input" in e:
                msg += f", got {e['input']!r}"
            known = ", ".join(cls.model_fields)
            hint = f" (known keys: {known})" if e["type"] == "extra_forbidden" else ""
            raise InverterFileError(f"{source}: {key or 'top level'}: {msg}{hint}") from None

    @classmethod
    def from_toml(cls, path: str | Path) -> InverterParams:
        """Load an inverter file (top-level keys, or an ``[inverter]`` table).

        Raises
        ------
        InverterFileError
            If the file is missing, not UTF-8, not TOML, or has unknown or invalid keys.
        """
        data = read_toml_table(path, InverterFileError, "inverter", "inverter")
        return cls.from_dict(data, source=str(Path(path)))

    def to_dict(self) -> dict:
        """TOML-ready mapping (None values left out, tuples as lists)."""
        out = {}
        for k, v in self.model_dump(mode="python").items():
            if v is None:
                continue
            out[k] = list(v) if isinstance(v, tuple) else v
        return out

    def to_toml(self, comments: list[str] | None = None) -> str:
        """The inverter file text, as an ``[inverter]`` table, ``comments`` on top."""
        lines = [f"# {c}" for c in comments or []] + ["[inverter]"]
        for k, v in self.to_dict().items():
            lines.append(f"{k} = {_toml_value(v)}")
        return "\n".join(lines) + "\n"

    def replace(self, **changes: Any) -> InverterParams:
        """A validated copy with fields replaced (a value of None is skipped).

        Raises
        ------
        InverterFileError
            On an invalid value (named).
        """
        data = self.model_dump(mode="python")
        data.update({k: v for k, v in changes.items() if v is not None})
        return InverterParams.from_dict(data, source="command line")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def dead_time_from_option(value: float | None) -> float | None:
    """Check ``--dead-time S``: None, or a dead time in seconds.

    Raises
    ------
    InverterFileError
        On a negative, non-finite or absurd value (µs written as s).
    """
    if value is None:
        return None
    if not (math.isfinite(value) and 0.0 <= value <= MAX_DEAD_TIME_S):
        raise InverterFileError(
            f"--dead-time must be 0 … {MAX_DEAD_TIME_S:g} s (e.g. 2e-6 for 2 µs), got {value!r}"
        )
    return float(value)
