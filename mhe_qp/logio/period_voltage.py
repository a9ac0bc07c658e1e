"""The applied voltage of a drive log, period by period, from a commissioned inverter file.

When the inverter file holds the per-period model (``period_*``, written by ``mhe-qp identify
inverter fit`` from a standstill log with duties), the log reader hands its rows to
:class:`PeriodVoltage`, which returns what the motor received instead of what the firmware
loaded or commanded (:func:`mhe_qp.model.inverter_period.applied_voltage`):

- duties ``d_a, d_b, d_c`` (+ ``v_dc``): used as they are;
- a commanded αβ voltage: the duties are first recovered from it with the firmware's
  compensation as the file describes it (``dead_time`` nominal, ``compensated``,
  ``comp_threshold``, ``comp_lag``; :func:`~mhe_qp.model.inverter_period.duties_from_commanded`);
- the phase currents: the sensors' offsets the commissioning measured with the PWM off
  (``i_offset``) are removed, and, where the log has the three sensors' currents and the file
  their relative gains (``i_gain``), the gains divided out, from the currents the estimator
  sees as well as from those that decide the dead time's sign; the common mode is dropped
  (the three currents sum to zero).

The state carried from one block of rows to the next is the last row's currents (the slope
of the next period is extrapolated from it) and the last ``comp_lag`` sampled currents.
"""

from __future__ import annotations

import math

import numpy as np

from mhe_qp.logio import phases
from mhe_qp.logio.phases import clarke, inverse_clarke
from mhe_qp.model.inverter import InverterParams
from mhe_qp.model.inverter_period import applied_voltage, duties_from_commanded

__all__ = ["PeriodReading", "PeriodVoltage"]


class PeriodVoltage:
    """Turns a log's duties or commanded voltage into the applied αβ voltage, block by block.

    Parameters
    ----------
    inverter : InverterParams
        With the per-period model (:attr:`InverterParams.period_model` not None).
    ts : float
        Sample time = PWM period (s) when the file's ``t_pwm`` is ``"auto"``.
    commanded : bool
        The voltage is a commanded αβ voltage (else duties).

    Raises
    ------
    ValueError
        If the inverter file has no per-period model.
    """

    def __init__(self, inverter: InverterParams, ts: float, *, commanded: bool) -> None:
        model = inverter.period_model
        if model is None:
            raise ValueError("the inverter file has no per-period model (period_* keys)")
        self.model = model
        self.inverter = inverter
        self.ts = inverter.resolved_t_pwm(ts)
        self.inductance = float(inverter.period_inductance)
        self.commanded = commanded
        off = inverter.i_offset or (0.0, 0.0, 0.0)
        self._off_ab = np.array(clarke(*(np.full(1, float(x)) for x in off))).reshape(2)
        self._i_prev: np.ndarray | None = None
        lag = inverter.comp_lag
        self._hist = np.zeros((lag, 3))

    def convert(
        self,
        volts: np.ndarray,
        v_dc: np.ndarray | float,
        i_ab: np.ndarray,
        i_phase: np.ndarray | None = None,
        three_sensors: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(u_ab (m, 2) V, i_ab (m, 2) A) of one block of rows.

        Parameters
        ----------
        volts : ndarray (m, 3) or (m, 2)
            Duties d_a, d_b, d_c, or the commanded u_α, u_β (V).
        v_dc : float or ndarray (m,)
            DC-link voltage (V).
        i_ab : ndarray (m, 2)
            The sampled αβ currents (A), offsets included.
        i_phase : ndarray (m, 3), optional
            The phase currents as the firmware sampled them (A), whose signs its
            compensation took (three sensors: with their common mode); default from ``i_ab``.
        three_sensors : bool
            ``i_phase`` are three sensors' readings: their offsets and gains (``i_gain``) are
            removed per phase before the Clarke transform.
        """
        m = i_ab.shape[0]
        if i_phase is None:
            raw3 = np.column_stack(inverse_clarke(i_ab[:, 0], i_ab[:, 1]))
        else:
            raw3 = np.asarray(i_phase, dtype=float)
        if self.commanded:
            inv = self.inverter
            lag = inv.comp_lag
            nominal = inv.dead_time if inv.compensated else 0.0
            d = duties_from_commanded(
                volts,
                raw3,
                v_dc,
                self.ts,
                dead_time_nominal=nominal,
                threshold=inv.comp_threshold,
                lag=lag,
                i_before=self._hist,
            )
            if lag:
                self._hist = np.vstack([self._hist, raw3])[-lag:]
        else:
            d = volts
        if three_sensors and i_phase is not None and self.inverter.i_gain is not None:
            off = np.asarray(self.inverter.i_offset or (0.0, 0.0, 0.0), dtype=float)
            clean = (raw3 - off) / np.asarray(self.inverter.i_gain, dtype=float)
            i_cor = np.column_stack(clarke(clean[:, 0], clean[:, 1], clean[:, 2]))
        else:
            i_cor = i_ab - self._off_ab
        i3 = np.column_stack(inverse_clarke(i_cor[:, 0], i_cor[:, 1]))
        u = applied_voltage(d, i3, v_dc, self.ts, self.inductance, self.model, i_prev=self._i_prev)
        if m:
            last = i3[-1]
            self._i_prev = last.copy() if np.isfinite(last).all() else None
        return u, i_cor


class PeriodReading:
    """The drive-log reader's part for the per-period model.

    A mixin of :class:`~mhe_qp.logio.phaselog.PhaseLogStream`: which source it reconstructs,
    its payload through the reader's delay shift, and the conversion block by block.
    """

    #: The voltage source the per-period model reconstructs ("duties", "alpha_beta"), if any,
    #: and its converter (:class:`PeriodVoltage`, made at the first block).
    _period_source: str | None = None
    _period: PeriodVoltage | None = None

    def _sensor_corrected(self, cur: np.ndarray) -> tuple[np.ndarray, ...]:
        """Three sensors' currents without the file's zero and gains, where the model is used.

        What the phase-current check sums: with the per-period model the reader removes
        ``i_offset`` and ``i_gain``, so the check sees the currents the estimator gets
        (``abc_sum.corrected`` says so); otherwise the raw columns.
        """
        inv = self.inverter
        if self._period_source is None or inv is None or inv.i_gain is None:
            return cur[:, 0], cur[:, 1], cur[:, 2]
        self.abc_sum.corrected = True
        off = np.asarray(inv.i_offset or (0.0, 0.0, 0.0), dtype=float)
        clean = (cur - off) / np.asarray(inv.i_gain, dtype=float)
        return clean[:, 0], clean[:, 1], clean[:, 2]

    def _period_wants_abc(self, index: dict[str, int]) -> bool:
        """With the per-period model and the sensors' gains, a log's i_a, i_b, i_c come first."""
        inv = self.inverter
        if inv is None or inv.period_model is None or inv.i_gain is None:
            return False
        return all(c in index for c in ("i_a", "i_b", "i_c"))

    def _period_wants_duties(self, index: dict[str, int], inv_vdc: bool) -> bool:
        """With the per-period model, a log's duties come before its commanded u_α, u_β."""
        inv = self.inverter
        if inv is None or inv.period_model is None:
            return False
        duties = all(c in index for c in ("d_a", "d_b", "d_c"))
        return duties and ("v_dc" in index or inv_vdc)

    def _use_period_model(self) -> None:
        """Reconstruct the applied voltage when the inverter file has the per-period model."""
        inv = self.inverter
        if inv is None or inv.period_model is None or self.voltage_kind != "commanded":
            return
        if self.voltage_source not in ("duties", "alpha_beta"):
            return
        if self.voltage_source == "alpha_beta" and inv.v_dc is None:
            raise self._header_error(
                "the inverter file's per-period model needs the DC-link voltage to recover the "
                "duties from u_alpha, u_beta: give v_dc in the inverter file, or log the duties"
            )
        self._period_source = self.voltage_source
        self.voltage_kind = "reconstructed"

    def _period_payload(self, arr: np.ndarray) -> np.ndarray:
        """(m, 4): the duties (or u_α, u_β, NaN) and V_dc of the rows, as the shift moves them."""
        nc = len(self._cur)
        vol = arr[:, 1 + nc : 1 + nc + len(self._vol)]
        m = arr.shape[0]
        vdc = vol[:, 3] if vol.shape[1] == 4 else np.full(m, float(self.inverter.v_dc))
        if self._period_source == "duties":
            return np.column_stack([vol[:, :3], vdc])
        return np.column_stack([vol[:, :2], np.full(m, np.nan), vdc])

    def _phase_currents(self, arr: np.ndarray) -> np.ndarray:
        """(m, 3) phase currents as the firmware sampled them (A), for its compensation."""
        cur = arr[:, 1 : 1 + len(self._cur)]
        if self.current_source == "abc":
            return cur[:, :3].copy()
        if self.current_source == "alpha_beta":
            return np.column_stack(phases.inverse_clarke(cur[:, 0], cur[:, 1]))
        return np.column_stack([cur[:, 0], cur[:, 1], -cur[:, 0] - cur[:, 1]])

    def _period_convert(self, payload: np.ndarray, i: np.ndarray, raw3: np.ndarray, t):
        """(u (m, 2), i (m, 2)): the applied voltage and the offset-free currents."""
        if self._period is None:
            ts = self.ts
            if not math.isfinite(ts) and t.size > 1:  # as LogStream infers it (9 digits)
                ts = float(f"{float(np.median(np.diff(t))):.9g}")
            commanded = self._period_source == "alpha_beta"
            self._period = PeriodVoltage(self.inverter, ts, commanded=commanded)
        volts = payload[:, :2] if self._period.commanded else payload[:, :3]
        three = self.current_source == "abc"
        return self._period.convert(volts, payload[:, 3], i, raw3, three_sensors=three)
