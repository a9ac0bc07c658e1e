"""The closed-loop drive on the switching-level inverter and its firmware.

:class:`SwitchingDrive` is :class:`~mhe_qp.drive.sim.Drive` with the average inverter and
the αβ ADC replaced (``inverter = "switching"`` in :class:`~mhe_qp.drive.sim.DriveConfig`;
:func:`~mhe_qp.drive.sim.simulate_drive` picks it). Per period, at t_k (the carrier peak):

1. the firmware's ADC samples the three phase currents (:class:`~mhe_qp.drive.firmware.PhaseAdc`);
   the estimators get their Clarke transform and the commanded voltage of the last period;
2. a drive closed on ``"true"`` reads the encoder (:class:`~mhe_qp.drive.firmware.Encoder`)
   instead of the exact angle and speed;
3. the controllers run as in the average drive; the modulator turns the command into duties
   with the firmware's dead-time compensation (sign of the current measured at t_k, or of
   the reference), rounded to timer counts (:class:`~mhe_qp.drive.firmware.Modulator`);
4. with the computational delay those duties are loaded for [t_{k+1}, t_{k+2}), the previous
   ones run over [t_k, t_{k+1}); the inverter (:class:`~mhe_qp.drive.switching.SwitchingInverter`)
   advances the plant edge by edge.

Row k of the traces: the true state at t_k, the measured currents, the duties d_a, d_b, d_c
applied over [t_k, t_{k+1}) with the voltage the firmware logs for them (``u_ab``: the
Clarke transform of V_dc (d_x − c_x), c_x its compensation), and the exact average voltage
the motor received over the same period (``switching.u_true``).
"""

from __future__ import annotations

import cmath
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from mhe_qp.drive.firmware import Encoder, Modulator, PhaseAdc, clarke, inverse_clarke
from mhe_qp.drive.sim import Drive, DriveConfig, DriveResult
from mhe_qp.drive.switching import SwitchingInverter

__all__ = ["SwitchingDrive", "SwitchingTrace"]


@dataclass
class SwitchingTrace:
    """What the switching drive records besides :class:`~mhe_qp.drive.sim.DriveResult`.

    Attributes
    ----------
    d_abc : ndarray (n, 3)
        Duties d_a, d_b, d_c as loaded into the timer, applied over [t_k, t_{k+1}) (-).
    v_dc : float
        DC-link voltage (V).
    i_abc : ndarray (n, 3)
        Phase currents i_a, i_b, i_c as the firmware's ADC measured them at t_k (A).
    u_true : ndarray (n, 2)
        Exact average αβ voltage the motor received over [t_k, t_{k+1}) (V).
    """

    d_abc: np.ndarray
    v_dc: float
    i_abc: np.ndarray
    u_true: np.ndarray


class _ReferenceTap:
    """Wraps a current controller and keeps the dq reference of its last step."""

    def __init__(self, inner: object) -> None:
        self.inner = inner
        self.ref: tuple[float, float, float, float] | None = None

    def step(self, id_ref, iq_ref, i_a, i_b, theta, omega, *rest):
        self.ref = (id_ref, iq_ref, theta, omega)
        return self.inner.step(id_ref, iq_ref, i_a, i_b, theta, omega, *rest)

    def __getattr__(self, name: str):
        return getattr(self.inner, name)


class SwitchingDrive(Drive):
    """A :class:`~mhe_qp.drive.sim.Drive` on the switching inverter (module docstring).

    Parameters
    ----------
    config : DriveConfig
        With ``inverter = "switching"``; its ``switching`` and ``firmware`` tables.
    estimators : mapping of name → Estimator
        Streaming estimators, each reset to θ0 = 0, ω0 = 0.
    closing : str
        Estimator closing the loop, or ``"true"`` (the encoder).
    """

    def __init__(self, config: DriveConfig, estimators: Mapping[str, object], closing: str) -> None:
        super().__init__(config, estimators, closing)
        cfg, n = config, self.n
        sw, fw = cfg.switching, cfg.firmware
        self.power = SwitchingInverter(self.plant, sw, cfg.v_dc, cfg.ts, cfg.dead_time)
        self.phase_adc = PhaseAdc(fw, cfg.noise_std, n, cfg.seed)
        self.encoder = Encoder(fw.encoder_counts, self.p, cfg.ts, fw.encoder_speed_hz)
        self.modulator = Modulator(fw, cfg.v_dc, cfg.ts, sw.clock_hz)
        self._by_reference = fw.comp_current == "reference"
        if self._by_reference:
            self.current_pi = _ReferenceTap(self.current_pi)
            if self.mpc is not None:
                self.mpc = _ReferenceTap(self.mpc)
        self._advance = (1.5 if cfg.delay else 0.5) * cfg.ts
        self._pend = self.modulator.duties(0.0, 0.0, (0.0, 0.0, 0.0))
        self.d_abc = np.empty((n, 3))
        self.i_abc = np.empty((n, 3))
        self.u_true = np.empty((n, 2))

    def _sign_current(self, i_abc: tuple[float, float, float]) -> tuple[float, float, float]:
        """The phase currents whose signs the compensation takes (A)."""
        tap = self.mpc if self.mpc is not None else self.current_pi
        if not self._by_reference or not self.closed or tap.ref is None:
            return i_abc
        id_ref, iq_ref, th, w = tap.ref
        i = complex(id_ref, iq_ref) * cmath.exp(1j * (th + self._advance * w))
        return inverse_clarke(i.real, i.imag)

    def step(self, k: int) -> bool:
        """Control period k on the switching inverter (module docstring, steps 1–4).

        Returns
        -------
        bool
            Whether loss of control was detected at this sample.
        """
        plant = self.plant
        th_true, w_true = plant.theta, plant.omega
        ia_t, ib_t = plant.i_a, plant.i_b
        i_abc, (ia, ib) = self.phase_adc.measure(k, ia_t, ib_t)
        th_c, w_c, st_c = self._estimate(k, (ia, ib), self._u_last)
        if self._ci < 0:
            th_c, w_c = self.encoder.read(th_true, w_true)
            st_c = 0
        # the controllers exactly as Drive.step runs them (FCS-MPC predicts with the
        # voltage pending for [t_k, t_{k+1}))
        self._u_pend = self._pend[1]
        ua, ub, w_used = self._control(k, ia, ib, (th_c, w_c, st_c), (th_true, w_true))
        new = self.modulator.duties(ua, ub, self._sign_current(i_abc))
        if self.config.delay:
            (duty, u_cmd), self._pend = self._pend, new
        else:
            duty, u_cmd = new
        self.recorder.write(
            k, (th_true, w_true, ia_t, ib_t, plant.torque()), (ia, ib), u_cmd, w_used
        )
        self.d_abc[k] = duty
        self.i_abc[k] = i_abc
        self.u_true[k] = clarke(*self.power.period(duty, self._load[k]))
        self._u_last = u_cmd
        return self._loss.lost

    def result(self, wall_s: float = 0.0) -> DriveResult:
        """The :class:`DriveResult` so far, with its :class:`SwitchingTrace`."""
        res = super().result(wall_s)
        m = self.recorder.rows
        trace = SwitchingTrace(
            self.d_abc[:m].copy(), self.config.v_dc, self.i_abc[:m].copy(), self.u_true[:m].copy()
        )
        return replace(res, switching=trace)
