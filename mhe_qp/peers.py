"""Peer estimators from other projects, behind the :class:`~mhe_qp.estimator.Estimator` Protocol.

:class:`MotulatorObserver` wraps motulator's sensorless flux observer with speed estimation
(``motulator.drive.control.sm``: ``create_speed_flux_observer``, Hinkkanen, Saarakkala, Awan,
Mölsä, Tuovinen, "Observers for sensorless synchronous motor drives: Framework for design and
analysis", IEEE TIA 2018) with the gains motulator's own sensorless current-vector controller
uses: in motulator 0.18 (``CurrentVectorControllerCfg`` with ``alpha_o = None``, ``J = None``,
``k_o = None``) that is ``alpha_o = 2π·50 rad/s`` (``default_alpha_o(sensorless=True,
J=None)``, matched to the sampling as exp(−α_o T_s)), k_θ = 2α_o, k_ω = α_o², no load-torque
state, k_o(ω_m) = 0.25 R_s (1/L_d + 1/L_q) + 0.2|ω_m| and no PM-flux adaptation.

Voltage. motulator's observer ``update`` predicts the flux from t_k to t_{k+1} with
``u_s_zoh``, "the stator voltage averaged over the ongoing sampling period" (its
``ObserverOutputs``): in this project's convention that is u_k, the average over
[t_k, t_{k+1}), which this Protocol delivers one call later, with i_{k+1}. So each ``step`` at
t_k first completes the previous sample's update with u_{k−1} and then computes the output at
t_k from i_k; θ̂_k is the observer's angle at t_k (it is a predictor: i_k corrects the state
that leads to θ̂_{k+1}). ``voltage="mean"`` feeds ½(u_{k−2} + u_{k−1}) instead, the
two-period average motulator's control laws use (``ObserverOutputs.u_s``), for comparison.

motulator ≥ 0.18 needs Python ≥ 3.12; it is the optional extra ``peers`` of mhe-qp. Without
it :func:`motulator_available` is False and the battery reports the peer as not installed.
This module imports nothing of mhe-qp at load time (a model is any object with ``R``, ``L``,
``psi_f`` and ``pole_pairs``).
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence

__all__ = ["MotulatorObserver", "motulator_available", "motulator_version"]

_INVALID = -1


def motulator_available() -> bool:
    """Whether motulator (with its synchronous-machine observers) can be imported."""
    try:
        import motulator.drive.control._sm_observers
        import motulator.drive.control.sm  # noqa: F401
    except Exception:  # ImportError, or a motulator too old for this API
        return False
    return True


def motulator_version() -> str | None:
    """Motulator's version, or None when it is not installed."""
    try:
        from importlib.metadata import version

        return version("motulator")
    except Exception:
        return None


class MotulatorObserver:
    """motulator's sensorless speed and flux observer as an :class:`Estimator`.

    Parameters
    ----------
    motor : object
        Estimator model with ``R`` (Ω), ``L`` (H, surface PMSM: L_d = L_q), ``psi_f`` (Wb),
        ``pole_pairs``.
    ts : float
        Sample time T_s (s).
    alpha_o : float, optional
        Speed-estimation pole (rad/s); default motulator's sensorless default.
    voltage : {"zoh", "mean"}
        The voltage fed to ``update`` (see the module docstring).

    Raises
    ------
    ImportError
        If motulator is not installed.
    ValueError
        On an unknown ``voltage``.
    """

    def __init__(
        self, motor, ts: float, alpha_o: float | None = None, voltage: str = "zoh"
    ) -> None:
        from motulator.drive.control import sm

        # the factory motulator's CurrentVectorController calls (not re-exported by sm)
        from motulator.drive.control._sm_observers import create_speed_flux_observer

        if voltage not in ("zoh", "mean"):
            raise ValueError(f"voltage must be 'zoh' or 'mean', got {voltage!r}")
        self.voltage = voltage
        self.ts = float(ts)
        self.pole_pairs = int(motor.pole_pairs)
        self._par = sm.SynchronousMachinePars(
            n_p=int(motor.pole_pairs),
            R_s=float(motor.R),
            L_d=float(motor.L),
            L_q=float(motor.L),
            psi_f=float(motor.psi_f),
        )
        self._alpha_o = alpha_o
        self._create = create_speed_flux_observer
        self.reset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Forget the past; start from electrical angle θ0 (rad) and speed ω0 (rad/s)."""
        obs = self._create(self._par, self._alpha_o, self.ts)
        obs.flux_observer.theta_m = float(theta0)
        obs.w_M = float(omega0) / self.pole_pairs
        self._obs = obs
        self._out = None  # output at the previous sample, waiting for its voltage
        self._u_prev2 = 0j
        self.theta_e, self.omega_e = float(theta0), float(omega0)

    def step(self, i_ab: Sequence[float], u_ab_prev: Sequence[float]) -> tuple[float, float, int]:
        """Take i_k (A) and u_{k−1} (V); return (θ̂_e rad, ω̂_e rad/s, status)."""
        ia, ib = float(i_ab[0]), float(i_ab[1])
        ua, ub = float(u_ab_prev[0]), float(u_ab_prev[1])
        if not all(map(math.isfinite, (ia, ib, ua, ub))):
            return self.theta_e, self.omega_e, _INVALID
        u1 = complex(ua, ub)
        if self._out is not None:
            out = self._out
            u = u1 if self.voltage == "zoh" else 0.5 * (u1 + self._u_prev2)
            out.u_s_zoh = cmath.exp(-1j * out.theta_c) * u
            self._obs.update(self.ts, out)
        self._u_prev2 = u1
        out = self._obs.compute_output(0j, complex(ia, ib))
        self._out = out
        self.theta_e = math.remainder(float(out.theta_m), 2.0 * math.pi)
        self.omega_e = float(out.w_m)
        return self.theta_e, self.omega_e, 0
