"""A first estimator battery (DESIGN §7): ``python -m scenarios.battery [--quick]``.

Logs. Each case is one run of the project's drive (:mod:`mhe_qp.drive`) closed on the true
angle and speed, as a sensored test bench records it: dq PI current control, one-sample
delay, 0.02 A current noise, 5 mA ADC quantisation, rotor starting at θ = 1 rad (so no
estimator starts on the truth); the log is (i_k measured, u_k applied over [t_k, t_{k+1}),
θ_k, ω_k true). Every estimator then runs offline on the same log from θ0 = 0, ω0 = 0.

Metrics over the whole log after a fixed 0.1 s (never a window chosen to skip a transient):
θ rms and max (electrical degrees), speed rms (mechanical rpm); and θ rms over the 0.1 s
after each event (load step, speed step, start and zero crossing of a reversal), the worst
event reported.

Cases: 1000 rpm with a 0.5 N·m load step; 500 → 700 → 500 rpm steps; 170 and 70 rpm steady;
±300 rpm reversal at 1500 rpm/s; a slow reversal ±60 rpm at 300 rpm/s through zero speed; and
the 1000 rpm load-step log estimated with R +20 %, L −10 %, ψ_f +10 % (every estimator gets
the same wrong model).

Estimators: the EKF (q_diag tuned on the battery's nominal cases: the grid below, the best
geometric mean of θ rms over the six nominal cases; R = 0.1² A², P₀ the defaults), the same
EKF with an innovation gate (4.0, see :mod:`mhe_qp.ekf`), the paper's φ-form MHE
(``condensed``, ``condensed-chol``, N = 2, its defaults), and the speed-state MHE
(:mod:`mhe_qp.speed_mhe`, RTI, the tuned EKF's Q and R, filtering prior) at N = 2 and 10,
plus, on the wrong-model case, N = 2 with the ψ_f state and N = 0 with it (exactly an EKF on
[i, θ, ω, ψ_f]). A last case adds one-sample current glitches (±3 A every 20 ms) to the
1000 rpm log, where the gate matters (there the speed-state MHE also runs with the same
gate). Seeds fixed (seed 1 for every log and for the glitches).
"""

from __future__ import annotations

import argparse
import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

import formulations
from formulations import nonlinear
from mhe_qp.angles import wrap_angle_array
from mhe_qp.drive import DriveConfig, simulate_drive
from mhe_qp.drive.sim import model_with_mismatch
from mhe_qp.ekf import DEFAULT_P0_DIAG, DEFAULT_R_VAR, Ekf
from mhe_qp.motor import MotorParams
from mhe_qp.speed_mhe import SpeedStateMhe

#: Metrics start here (s).
CONVERGENCE_S = 0.1
#: Length of the per-event window (s).
EVENT_S = 0.1
#: Innovation gate of the gated EKF (Mahalanobis distance; 6·10⁻⁴ false rejections).
GATE = 4.0
#: EKF tuning grid, diag over [i_α, i_β, ω, θ] (A², A², (rad/s)², rad²).
Q_I_GRID = (3e-4, 0.003, 0.03, 0.3)
Q_OMEGA_GRID = (50.0, 500.0, 5000.0)
Q_THETA_GRID = (1e-6, 1e-4)
#: Current glitches of the glitch case: one every GLITCH_EVERY_S, ±GLITCH_A on one component.
GLITCH_EVERY_S = 0.02
GLITCH_A = 3.0
SEED = 1
_RPM = 60.0 / (2.0 * math.pi)


@dataclass(frozen=True)
class Case:
    """One battery case: the drive that makes the log and the estimators' model."""

    name: str
    config: DriveConfig
    events: tuple[float, ...]
    model: MotorParams | None = None  # estimators' model (None: the true motor)
    glitches: bool = False  # add current-sensor glitches to the log


@dataclass(frozen=True)
class Log:
    """A sensored-bench log: measured i_k, applied u_k over [t_k, t_{k+1}), truth."""

    i: np.ndarray
    u: np.ndarray
    theta_e: np.ndarray
    omega_e: np.ndarray
    ts: float


def _drive(duration: float, speed, load=((0.0, 0.1),)) -> DriveConfig:
    return DriveConfig(
        duration=duration,
        speed_profile=tuple(speed),
        load_profile=tuple(load),
        startup="none",
        noise_std=0.02,
        adc_lsb=0.005,
        theta0=1.0,
        seed=SEED,
    )


def cases(quick: bool) -> list[Case]:
    """The battery's cases; ``quick`` shortens each log (events move with it)."""
    d = 0.3 if quick else 0.5
    t1 = 0.5 * d  # load / speed step time
    load_step = _drive(d, ((0.0, 1000.0),), ((0.0, 0.0), (t1, 0.0), (t1, 0.5)))
    wrong = model_with_mismatch(MotorParams(), r=1.2, l=0.9, psi_f=1.1)
    ts1, ts2 = (0.12, 0.2) if quick else (0.15, 0.3)
    # the reversals keep their full 0.5 s even when quick: ±300 rpm at 1500 rpm/s and
    # ±60 rpm at 300 rpm/s both take 0.4 s, from 0.05 s
    rev = ((0.0, 300.0), (0.05, 300.0), (0.45, -300.0))
    slow = ((0.0, 60.0), (0.05, 60.0), (0.45, -60.0))
    return [
        Case("1000 rpm, 0.5 N·m step", load_step, (t1,)),
        Case(
            "500→700→500 rpm",
            _drive(d, ((0.0, 500.0), (ts1, 500.0), (ts1, 700.0), (ts2, 700.0), (ts2, 500.0))),
            (ts1, ts2),
        ),
        Case("170 rpm", _drive(d, ((0.0, 170.0),)), ()),
        Case("70 rpm", _drive(d, ((0.0, 70.0),)), ()),
        Case("±300 rpm, 1500 rpm/s", _drive(0.5, rev), (0.05, 0.25)),
        Case("±60 rpm, 300 rpm/s (slow)", _drive(0.5, slow), (0.05, 0.25)),
        Case("1000 rpm step, wrong model", load_step, (t1,), wrong),
        Case("1000 rpm step, current glitches", load_step, (t1,), glitches=True),
    ]


def make_log(case: Case) -> Log:
    """Run the drive closed on the true angle and record what a bench logger sees."""
    r = simulate_drive(case.config, {}, "true")
    if r.lost_control:
        raise RuntimeError(f"the sensored drive lost control in case {case.name!r}")
    i = r.i_meas
    if case.glitches:  # one-sample spikes, sign and component drawn with a fixed seed
        i = i.copy()
        rng = np.random.default_rng(SEED)
        every = round(GLITCH_EVERY_S / case.config.ts)
        for k in range(every // 2, i.shape[0], every):
            i[k, rng.integers(2)] += GLITCH_A * rng.choice((-1.0, 1.0))
    return Log(i, r.u_ab, r.theta, r.omega, case.config.ts)


def run_estimator(est, log: Log) -> tuple[np.ndarray, np.ndarray, float]:
    """θ̂, ω̂ over the log from θ0 = 0, ω0 = 0, and the mean step time (µs)."""
    est.reset(0.0, 0.0)
    n = log.i.shape[0]
    th, w = np.empty(n), np.empty(n)
    step, i, u = est.step, log.i.tolist(), log.u.tolist()
    t0 = time.perf_counter()
    for k in range(n):
        th[k], w[k], _ = step(i[k], u[k - 1] if k else u[0])
    return th, w, (time.perf_counter() - t0) / n * 1e6


def metrics(th: np.ndarray, w: np.ndarray, log: Log, events: tuple[float, ...]) -> dict:
    """θ rms / max (electrical °), speed rms (rpm) after CONVERGENCE_S; worst event θ rms."""
    k0 = round(CONVERGENCE_S / log.ts)
    e = np.degrees(wrap_angle_array(th - log.theta_e))
    ew = (w - log.omega_e) / MotorParams().pole_pairs * _RPM
    ev = [
        float(np.sqrt(np.mean(e[round(t / log.ts) : round((t + EVENT_S) / log.ts)] ** 2)))
        for t in events
    ]
    return {
        "theta_rms": float(np.sqrt(np.mean(e[k0:] ** 2))),
        "theta_max": float(np.abs(e[k0:]).max()),
        "speed_rms": float(np.sqrt(np.mean(ew[k0:] ** 2))),
        "event_rms": max(ev) if ev else math.nan,
    }


def _ekf_q(q_i: float, q_w: float, q_th: float) -> tuple[float, float, float, float]:
    return (q_i, q_i, q_w, q_th)


def tune_ekf(logs: list[tuple[Case, Log]], quick: bool) -> tuple[tuple, list[str]]:
    """Best EKF q_diag of the grid (geometric mean of θ rms over the nominal cases)."""
    grid = list(itertools.product(Q_I_GRID, Q_OMEGA_GRID, Q_THETA_GRID))
    if quick:
        grid = [g for g in grid if g[2] == 1e-6]
    nominal = [(c, lg) for c, lg in logs if c.model is None and not c.glitches]
    scores = []
    for g in grid:
        q = _ekf_q(*g)
        rms = [
            metrics(*run_estimator(Ekf(q_diag=q), lg)[:2], lg, c.events)["theta_rms"]
            for c, lg in nominal
        ]
        scores.append((float(np.exp(np.mean(np.log(rms)))), q))
    scores.sort()
    lines = [f"EKF grid ({len(grid)} points), geometric-mean θ rms over nominal cases:"]
    lines += [f"  q_diag={q}: {s:.3f}°" for s, q in scores[:3]]
    return scores[0][1], lines


def estimators(
    q_diag: tuple, model: MotorParams | None, flux: bool, gated: bool
) -> dict[str, Callable]:
    """Factories of the battery's estimators for one case (``model``: the estimators')."""
    m = model or MotorParams()
    qn = (q_diag[0], q_diag[1], q_diag[3], q_diag[2])  # [i_α, i_β, θ, ω]
    p0 = (DEFAULT_P0_DIAG[0], DEFAULT_P0_DIAG[1], DEFAULT_P0_DIAG[3], DEFAULT_P0_DIAG[2])
    sw = {"q_diag": qn, "r_var": DEFAULT_R_VAR, "p0_diag": p0}
    out: dict[str, Callable] = {
        "EKF (tuned)": lambda: Ekf(m, q_diag=q_diag),
        f"EKF (tuned, gate {GATE})": lambda: Ekf(m, q_diag=q_diag, gate=GATE),
        "paper MHE (condensed, N=2)": lambda: formulations.make_estimator(
            "condensed", "condensed-chol", 2, motor=m
        ),
        "speed MHE N=2 (RTI)": lambda: SpeedStateMhe(nonlinear.build, 2, motor=m, weights=sw),
        "speed MHE N=10 (RTI)": lambda: SpeedStateMhe(nonlinear.build, 10, motor=m, weights=sw),
    }
    if gated:
        for n in (2, 10):
            out[f"speed MHE N={n} (RTI, gate {GATE})"] = lambda n=n: SpeedStateMhe(
                nonlinear.build, n, motor=m, weights=sw, gate=GATE
            )
    if flux:
        sf = {**sw, "flux_state": True}
        out["speed MHE N=2 + ψ_f state"] = lambda: SpeedStateMhe(
            nonlinear.build, 2, motor=m, weights=sf
        )
        # N = 0 is exactly an EKF on [i, θ, ω, ψ_f]: is the gain the window's or the state's?
        out["N=0 + ψ_f state (= EKF with ψ_f)"] = lambda: SpeedStateMhe(
            nonlinear.build, 0, motor=m, weights=sf
        )
    return out


def battery(quick: bool) -> list[str]:
    """Run everything; the report as text lines (one markdown table)."""
    t_start = time.perf_counter()
    logs = [(c, make_log(c)) for c in cases(quick)]
    q_diag, lines = tune_ekf(logs, quick)
    lines.append(f"chosen EKF q_diag = {q_diag} (R = {DEFAULT_R_VAR} A², P₀ = {DEFAULT_P0_DIAG})")
    lines.append("")
    lines.append(
        "| case | estimator | θ rms ° | θ max ° | speed rms rpm | worst event θ rms ° | µs/step |"
    )
    lines.append("|---|---|---|---|---|---|---|")
    for c, lg in logs:
        for name, make in estimators(q_diag, c.model, c.model is not None, c.glitches).items():
            th, w, us = run_estimator(make(), lg)
            m = metrics(th, w, lg, c.events)
            ev = "–" if math.isnan(m["event_rms"]) else f"{m['event_rms']:.3f}"
            lines.append(
                f"| {c.name} | {name} | {m['theta_rms']:.3f} | {m['theta_max']:.2f} | "
                f"{m['speed_rms']:.2f} | {ev} | {us:.0f} |"
            )
    lines.append("")
    lines.append(f"(wall time {time.perf_counter() - t_start:.0f} s)")
    return lines


def main() -> None:
    """Print the battery's table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--quick", action="store_true", help="0.3 s logs (reversals 0.5 s), smaller EKF grid"
    )
    a = ap.parse_args()
    print("\n".join(battery(a.quick)))


if __name__ == "__main__":
    main()
