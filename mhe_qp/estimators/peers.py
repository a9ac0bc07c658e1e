"""Peer estimators from other projects, behind the :class:`~.mhe.Estimator` Protocol.

Two peers of the battery (DESIGN §7), both the sensorless flux observer with speed estimation
of M. Hinkkanen, S. E. Saarakkala, H. A. A. Awan, E. Mölsä, T. Tuovinen, "Observers for
sensorless synchronous motor drives: Framework for design and analysis", IEEE Trans. Ind.
Appl. 54(6), 2018 (doi:10.1109/TIA.2018.2858753), with the gains motulator's sensorless
current-vector controller uses:

- :class:`FluxObserver`, this project's own implementation (numpy-free, pure Python), always
  available;
- :class:`MotulatorObserver`, a wrapper of motulator's implementation
  (``motulator.drive.control.sm``: ``create_speed_flux_observer``), the optional extra
  ``peers`` (motulator ≥ 0.18 needs Python ≥ 3.12).

The observer (surface PMSM, L_d = L_q = L; electrical angles and speeds)
-------------------------------------------------------------------------
Coordinates: the estimated rotor frame at θ̂; x^s = e^{jθ̂} x for a vector x in it. State: the
stator flux ψ̂ (Vs, estimated rotor frame), the angle θ̂ and the speed ω̂ (rad, rad/s). With
the current i = e^{−jθ̂} i^s (A) and the voltage u = e^{−jθ̂} u^s (V):

    e   = L i + ψ_f − ψ̂                       flux error (current model − voltage model)
    ψ_a = ψ̂ − L i  (= ψ_f on the current model) auxiliary flux (paper §III; real here)
    ε   = −Im{e / ψ_a} = −Im{e}/ψ_f          angle-error signal (rad; ≈ θ − θ̂)
    dψ̂/dt = u − R i − jω_c ψ̂ + k₁ e + k₂ e*,  k₁ = k_o,  k₂ = k_o ψ_a/ψ_a* = k_o
    dθ̂/dt = ω_c = ω̂ + k_θ ε,   dω̂/dt = k_ω ε         (PLL-type speed estimator, no J)

k₂ = k₁ψ_a/ψ_a* is the paper's decoupling choice: the correction k_o(e + e*) = 2k_o Re{e} acts
along ψ_a only, so the flux correction does not disturb the angle loop, and the angle loop
(k_θ, k_ω) is, linearised, a critically damped pair at −α. Gains (motulator 0.18's defaults
for a sensorless drive without an inertia model):

    α_o = 2π·50 rad/s,  α = (1 − e^{−α_o T_s})/T_s  (the pole matched to exp(−α_o T_s))
    k_θ = 2α,  k_ω = α²,  k_o(ω̂) = σ₀ + 0.2|ω̂|,  σ₀ = ¼R(1/L_d + 1/L_q) = R/(2L)

(σ₀ puts the zero-speed poles at 0 and −2σ₀; the 0.2|ω̂| term keeps them damped as the speed
rises.) No PM-flux adaptation, no load-torque state.

Discretisation at T_s. At t_k the output is computed from i_k and the state; the update from
t_k to t_{k+1} then corrects the flux at t_k (forward Euler on the correction term) and
predicts it exactly over the period, with ω_c, the current term R i and the voltage held:
u^s constant in stator coordinates (the inverter's voltage over [t_k, t_{k+1})), R i and the
correction constant in the observer frame. Integrating ψ^s over the period gives

    ψ̂_{k+1} = Φ (ψ̂_k + T_s (2k_o Re{e_k} + u_k)) − Γ R i_k,
    Φ = e^{−jω_c T_s},  Γ = (1 − Φ)/(jω_c) = T_s e^{−jω_c T_s/2} sin(ω_c T_s/2)/(ω_c T_s/2),
    θ̂_{k+1} = θ̂_k + T_s ω_c,   ω̂_{k+1} = ω̂_k + T_s k_ω ε_k,

with e_k, ε_k, ω_c, k_o(ω̂_k), i_k and u_k = e^{−jθ̂_k} u^s_k all at t_k. The observer is a
predictor: θ̂_k uses i_{k−1} and earlier, and i_k corrects the state leading to θ̂_{k+1}. The
angle is wrapped to (−π, π] at each step. A start: ψ̂ = ψ_f (on the d axis of the estimate),
θ̂ = θ0, ω̂ = ω0.

Voltage. The update from t_k to t_{k+1} needs u_k, the average over the ongoing period
[t_k, t_{k+1}) (motulator's ``u_s_zoh``, "the stator voltage averaged over the ongoing sampling
period"). This Protocol delivers u_k one call later, with i_{k+1}. So each ``step`` at t_k
first completes the previous sample's update with u_{k−1} and then computes the output at t_k
from i_k. ``voltage="mean"`` feeds ½(u_{k−2} + u_{k−1}) instead, the two-period average that
motulator's control laws use (``ObserverOutputs.u_s``), for comparison: a voltage centred at
t_{k−1} rather than over [t_{k−1}, t_k), which costs about ω T_s/2 of back-EMF phase.

Validation against motulator 0.18.0 (Python 3.12, numpy 2.5; not a dependency: the tests do
not need it). Five battery logs (quick: 1000 rpm with a 0.5 N·m step, ±300 rpm reversal,
70 rpm, the wrong-model case, the 3-pole-pair 8 kHz motor), both run from θ0 = 0, ω0 = 0
through :class:`MotulatorObserver`'s update sequence, 16 400 samples: θ̂ agrees sample by
sample to max |Δθ̂| = 1.7·10⁻¹⁴ rad and ω̂ to 7.7·10⁻¹³ rad/s on four logs, and to
3.2·10⁻¹³ rad and 3.1·10⁻¹¹ rad/s on the wrong-model log ("zoh"; "mean": 1.9·10⁻¹⁴ and
4.8·10⁻¹³ rad, 2.9·10⁻¹³ and 4.7·10⁻¹¹ rad/s). The discretisation is the same; the
differences are rounding (another order of operations, sin(x)/x against numpy's sinc, and
motulator's k₂ = k_o ψ_a/ψ_a* with ψ_a = (Li + ψ_f) − Li, which is real only to rounding),
amplified where the observer slips (the wrong-model log, ψ_f +10 %, loses lock repeatedly).

On the battery (``mhe-qp study estimators --quick``; every estimator starts at θ0 = 0, ω0 = 0
against a rotor at 1 rad). At 1000 rpm the observer converges in 0.04 s, holds a 0.2° steady
bias and 0.07° of noise, and lags the 0.5 N·m step by up to 3.5° (no inertia model: a type-2
angle loop, as in motulator's default without J): θ rms 0.92° after 0.1 s against the tuned
EKF's 0.03°. At 70–170 rpm the start from the wrong angle does not converge within the 0.3 s
log (9–62° rms), while the same observer started on the truth tracks those logs to 0.05–0.11°
rms. A ψ_f error biases the angle by about (2k_o/ω̂)·Δψ_f/ψ_f rad, large on this motor, whose
σ₀ = R/(2L) = 317 rad/s is comparable to ω̂ = 419 rad/s at 1000 rpm: ψ_f +10 % predicts 11°,
and started on the truth the observer settles at 12–16° and slips a pole now and then; in the
wrong-model case (R +20 %, L −10 %, ψ_f +10 %) it does not hold lock (58° rms).

Status codes: 0 valid; −1 non-finite or implausible input (beyond ``i_max``/``u_max``), the
state untouched (the pending update too) and the last θ̂, ω̂ returned.

This module imports nothing of mhe-qp at load time (a model is any object with ``R``, ``L``,
``psi_f`` and ``pole_pairs``; ``rated_rpm`` is used for the default plausibility bounds).
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence

__all__ = ["FluxObserver", "MotulatorObserver", "motulator_available", "motulator_version"]

_INVALID = -1
_TWO_PI = 2.0 * math.pi
#: motulator 0.18's default speed-estimation pole of a sensorless drive (rad/s).
DEFAULT_ALPHA_O = 2.0 * math.pi * 50.0
#: Speed-dependent part of the observer gain k_o = σ₀ + 0.2|ω̂| (-).
K_O_SPEED = 0.2
_VOLTAGES = ("zoh", "mean")


class FluxObserver:
    """The Hinkkanen et al. (2018) sensorless flux observer with speed estimation.

    This project's own implementation (see the module docstring for the equations, the
    discretisation and the agreement with motulator); an :class:`~mhe_qp.estimators.mhe.Estimator`.

    Parameters
    ----------
    motor : object
        Estimator model with ``R`` (Ω), ``L`` (H, surface PMSM: L_d = L_q), ``psi_f`` (Wb),
        ``pole_pairs`` (-) and, for the default bounds, ``rated_rpm`` (rpm; 2000 if absent).
    ts : float
        Sample time T_s (s).
    alpha_o : float, optional
        Speed-estimation pole α_o (rad/s), placed at exp(−α_o T_s); default 2π·50 rad/s,
        motulator's sensorless default. k_θ = 2α, k_ω = α² with α = (1 − e^{−α_o T_s})/T_s.
    voltage : {"zoh", "mean"}
        The voltage of the update from t_{k−1} to t_k: u_{k−1} (``"zoh"``, the average over
        that period) or ½(u_{k−2} + u_{k−1}) (``"mean"``).
    i_max, u_max : float, optional
        Largest plausible |current| (A) and |voltage| (V) of one αβ component; a sample
        beyond is refused (status −1). Default: :func:`mhe_qp.model.bounds.plausible_limits`.

    Attributes
    ----------
    k_theta : float
        Angle gain k_θ (rad/s).
    k_omega : float
        Speed gain k_ω (rad/s²).
    sigma0 : float
        Zero-speed observer gain σ₀ = R/(2L) (rad/s).
    psi_s : complex
        Stator flux estimate ψ̂ in the estimated rotor frame, at the last sample (Vs).
    theta_e, omega_e : float
        The last output θ̂ (rad, wrapped to (−π, π]) and ω̂ (rad/s), electrical.

    Raises
    ------
    ValueError
        On an unknown ``voltage``, or a non-positive T_s, α_o, R, L, ψ_f, i_max or u_max.
    """

    def __init__(
        self,
        motor,
        ts: float,
        *,
        alpha_o: float = DEFAULT_ALPHA_O,
        voltage: str = "zoh",
        i_max: float | None = None,
        u_max: float | None = None,
    ) -> None:
        if voltage not in _VOLTAGES:
            raise ValueError(f"voltage must be 'zoh' or 'mean', got {voltage!r}")
        self.voltage = voltage
        self.ts = _positive("ts", ts)
        self.R = _positive("R", motor.R)
        self.L = _positive("L", motor.L)
        self.psi_f = _positive("psi_f", motor.psi_f)
        self.pole_pairs = int(motor.pole_pairs)
        self.alpha_o = _positive("alpha_o", alpha_o)
        alpha = -math.expm1(-self.alpha_o * self.ts) / self.ts
        self.k_theta = 2.0 * alpha
        self.k_omega = alpha * alpha
        self.sigma0 = 0.25 * self.R * (2.0 / self.L)
        if i_max is None or u_max is None:
            from mhe_qp.model.bounds import plausible_limits

            i_lim, u_lim = plausible_limits(
                self.R, self.psi_f, self.pole_pairs, float(getattr(motor, "rated_rpm", 2000.0))
            )
            i_max = i_lim if i_max is None else i_max
            u_max = u_lim if u_max is None else u_max
        self.i_max = _positive("i_max", i_max)
        self.u_max = _positive("u_max", u_max)
        self.reset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Forget the past; start from electrical angle θ0 (rad) and speed ω0 (rad/s).

        The flux estimate starts at ψ_f on the estimated d axis.
        """
        self.psi_s = complex(self.psi_f)
        self._theta = math.remainder(float(theta0), _TWO_PI)
        self._omega = float(omega0)
        self._pending: tuple[complex, float, float] | None = None  # (i, e_d, ω_c) at t_{k−1}
        self._u_prev2 = 0j
        self._eps = 0.0
        self.theta_e, self.omega_e = self._theta, self._omega

    def step(self, i_ab: Sequence[float], u_ab_prev: Sequence[float]) -> tuple[float, float, int]:
        """Process one sample, as :meth:`mhe_qp.estimators.mhe.Estimator.step`.

        i_k (A), u_{k−1} (V) in (u_{k−1} unused on the first call after :meth:`reset` except
        as u_{k−2} of the next call with ``voltage="mean"``); θ̂_e (rad), ω̂_e (rad/s) and the
        status out: 0 valid, −1 non-finite or implausible input (state untouched).
        """
        ia, ib = float(i_ab[0]), float(i_ab[1])
        ua, ub = float(u_ab_prev[0]), float(u_ab_prev[1])
        if not (
            math.isfinite(ia) and math.isfinite(ib) and math.isfinite(ua) and math.isfinite(ub)
        ):
            return self.theta_e, self.omega_e, _INVALID
        if max(abs(ia), abs(ib)) > self.i_max or max(abs(ua), abs(ub)) > self.u_max:
            return self.theta_e, self.omega_e, _INVALID
        u_s = complex(ua, ub)
        ts = self.ts
        if self._pending is not None:  # the update t_{k−1} → t_k, now that u_{k−1} is known
            i_r, e_d, w_c = self._pending
            u_avg = u_s if self.voltage == "zoh" else 0.5 * (u_s + self._u_prev2)
            rot = cmath.exp(-1j * self._theta)  # stator → estimated rotor frame at t_{k−1}
            k_o = self.sigma0 + K_O_SPEED * abs(self._omega)
            half = cmath.exp(-0.5j * w_c * ts)
            x = 0.5 * w_c * ts
            gamma = ts * half * (math.sin(x) / x if x != 0.0 else 1.0)
            self._omega += ts * self.k_omega * self._eps
            self.psi_s = half * half * (
                self.psi_s + ts * (2.0 * k_o * e_d + rot * u_avg)
            ) - gamma * (self.R * i_r)
            self._theta = math.remainder(self._theta + ts * w_c, _TWO_PI)
        self._u_prev2 = u_s
        # the output at t_k and the signals of the next update
        i_r = cmath.exp(-1j * self._theta) * complex(ia, ib)
        e = self.L * i_r + self.psi_f - self.psi_s
        self._eps = -e.imag / self.psi_f
        self._pending = (i_r, e.real, self._omega + self.k_theta * self._eps)
        self.theta_e, self.omega_e = self._theta, self._omega
        return self.theta_e, self.omega_e, 0


def _positive(name: str, value) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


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

    ``create_speed_flux_observer(par, alpha_o, T_s)`` with motulator's defaults (in 0.18, as
    ``CurrentVectorControllerCfg`` with ``alpha_o = None``, ``J = None``, ``k_o = None``:
    ``default_alpha_o(sensorless=True, J=None)`` = 2π·50 rad/s matched to exp(−α_o T_s),
    k_θ = 2α_o, k_ω = α_o², no load-torque state, k_o(ω_m) = 0.25 R_s (1/L_d + 1/L_q) +
    0.2|ω_m|, no PM-flux adaptation), driven through the same sequence as
    :class:`FluxObserver`: each ``step`` first calls ``update`` with the previous sample's
    output and ``u_s_zoh`` = u_{k−1} (or the ``"mean"`` voltage), then ``compute_output``
    with i_k.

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
