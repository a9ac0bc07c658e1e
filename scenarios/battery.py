"""The estimator battery (DESIGN §7): ``mhe-qp study estimators``.

Also ``python -m mhe_qp.scenarios.battery``.

Logs. Each case is one run of the project's drive (:mod:`mhe_qp.drive`) closed on the true
angle and speed, as a sensored test bench records it: dq PI current control, one-sample
delay, 0.02 A current noise, 5 mA ADC quantisation, rotor starting at θ = 1 rad (so no
estimator starts on the truth; two cases start at :data:`BAD_START_RAD`); the log is
(i_k measured, u_k commanded over [t_k, t_{k+1}), θ_k, ω_k true). Sensor faults (offset and
gain, glitches) are applied to the logged currents after the run: the bench's controller saw
clean currents, the estimators see the faulty ones. Every estimator then runs offline on the
same log from θ0 = 0, ω0 = 0.

Metrics (electrical degrees for θ, mechanical rpm for speed):

- over the whole log after a fixed :data:`CONVERGENCE_S` = 0.1 s (never a window chosen to skip
  a transient): θ rms and max, speed rms;
- over the :data:`EVENT_S` = 0.1 s after each event (load step, speed step, start and zero
  crossing of a reversal): θ rms and max, speed rms, the worst event reported;
- convergence time from θ0 = 0: the first time after which |θ err| < 2° holds until the first
  event (or the end of a log without events); NaN when it is not reached.

Cases (:func:`cases`): 1000 rpm with a 0.5 N·m load step; 500 → 700 → 500 rpm under 0.1 N·m;
170 and 70 rpm steady under 0.1 N·m; ±300 rpm reversal at 1500 rpm/s; fast acceleration
200 → 1500 rpm in 0.2 s; 150 rpm with a 0.4 N·m load step; slow reversal ±60 rpm at
300 rpm/s; the 1000 rpm and 70 rpm logs estimated with R +20 %, L −10 %, ψ_f +10 %; a second
motor (3 pole pairs, other R, L, ψ_f, J) sampled at 8 kHz; 2 µs inverter dead time at 300 rpm; a
current-sensor offset (+50 mA on a, −30 mA on b) and gain error (+3 % on b) at 500 rpm; current
glitches on the 1000 rpm log (single-sample ±3 A spikes every 20 ms, 3-sample bursts every
50 ms, 5-sample dropouts to zero every 70 ms); the 70 rpm drive and the slow reversal with the
rotor starting at :data:`BAD_START_RAD` = 2.5 rad, 143° off: in a sensorless start the true
angle is unknown, and the 1 rad of every other case is within 90° of θ0 = 0, where an EKF
settles into the near branch (from 143° the tuned EKF can lock up in the mirror branch).
The EKF is tuned on the nominal cases only: not the wrong-model, dead-time, fault or
bad-start ones.

Seeds: every case is run once per noise seed of :data:`SEEDS` (8; glitches drawn from the same
seed) and its metrics are pooled (:func:`pool_seeds`: rms as the root of the mean square over the
seeds, θ max and the convergence time of the worst seed). One noise draw is not enough: on
seed 1 alone the default MHE had no start-up failure; seeds 5 and 8 showed two (seed 8's, a
ψ_f learned during the start-up, is why ``nonlinear.psi_hold_s`` exists). A seed on which
the sensored drive itself loses control is left out of that case (``seeds`` in the JSON).

Inverter: the drive's average model by default; with ``inverter = "switching"`` (``--inverter
switching``, :func:`with_inverter`) every case runs on the switching-level inverter and its
firmware (:mod:`mhe_qp.drive.switching_drive`: PWM, uncompensated dead time where the case has
one, device drops, a 12-bit phase ADC), the log holds the firmware's commanded voltage, and
every estimator runs a second time on the exact average voltage of the same run (its name
ending in :data:`EXACT`), so the tables show what the inverter costs.

Bound: :func:`theta_bound`, the Cramér–Rao bound on θ along each clean log (what an estimator
that knew the exact plant and noise could expect at best), pooled the same way.

Estimators (:func:`estimator_configs`), each an :class:`~mhe_qp.estimators.config.EstimatorConfig`
built
by :func:`mhe_qp.estimators.factory.build_estimator` with the case's motor model and T_s: the EKF
tuned on
the battery (:func:`tune_ekf`: the grid :data:`Q_I_GRID` × :data:`Q_OMEGA_GRID` ×
:data:`Q_THETA_GRID`, the best geometric mean of θ rms over the nominal cases; R its default,
P₀ the default MHE's, so that both start equally unsure), the same EKF with an innovation gate,
and with the gate and the default MHE's mirror start (the speed-state MHE at N = 0 on the EKF's
model: an EKF step, two starts), the paper's φ-form MHE (condensed N = 2, PLL angle, and the
lag-free ``pll.angle_output = "type3"``), the default MHE (the speed-state MHE with the ψ_f and
load-torque states, the gate, the ψ_f hold and the mirror start, N = 2) with the same model at
N = 1 (its EKF) and N = 10, without the ψ_f state, the speed-state MHE on the EKF's own model
and Q, estimator files given by the caller, and motulator's sensorless flux observer of
Hinkkanen et al. (2018) with motulator's sensorless gains: this project's implementation
(:class:`mhe_qp.estimators.peers.FluxObserver`, always) and motulator's own
(:class:`mhe_qp.estimators.peers.MotulatorObserver`) when motulator is installed.
"
The code: :mod:`~mhe_qp.scenarios.battery_cases` (cases, logs, metrics, the bound),
:mod:`~mhe_qp.scenarios.battery_estimators` (the EKF's tuning and the estimators),
:mod:`~mhe_qp.scenarios.battery_report` (tables, verdict, files); this module runs them and
re-exports their public names.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from mhe_qp.scenarios.battery_cases import (
    BAD_START_RAD,
    CONVERGED_DEG,
    CONVERGENCE_S,
    EVENT_S,
    EXACT,
    GLITCHES,
    LOAD_STEP,
    LOW_SPEED,
    LOW_SPEED_BAD_START,
    REVERSAL,
    SEED,
    SEEDS,
    SLOW_REVERSAL,
    SLOW_REVERSAL_BAD_START,
    SPEED_STEPS,
    WRONG_MODEL,
    ZERO_CROSSING_S,
    Case,
    Log,
    bench_drive,
    cases,
    glitch,
    make_log,
    metrics,
    run_estimator,
    theta_bound,
    with_inverter,
    with_seed,
)
from mhe_qp.scenarios.battery_estimators import (
    DEFAULT_MHE,
    EKF,
    EKF_GATED,
    EKF_MIRROR,
    GATE,
    ekf_config,
    estimator_configs,
    for_case,
    geomean,
    run_config,
    swap_theta_omega,
    tune_ekf,
)
from mhe_qp.scenarios.battery_report import (
    BOUND,
    LOCK_UP_DEG,
    ekf_peer,
    format_table,
    report_lines,
    verdict,
    write_results,
)

from mhe_qp.estimators.config import EstimatorConfig
from mhe_qp.model.angles import wrap_angle_array

__all__ = [
    "BAD_START_RAD",
    "BOUND",
    "CONVERGED_DEG",
    "CONVERGENCE_S",
    "DEFAULT_MHE",
    "EKF",
    "EKF_GATED",
    "EKF_MIRROR",
    "EVENT_S",
    "EXACT",
    "FLUX_OBSERVER",
    "GATE",
    "GLITCHES",
    "LOAD_STEP",
    "LOCK_UP_DEG",
    "LOW_SPEED",
    "LOW_SPEED_BAD_START",
    "MOTULATOR",
    "REVERSAL",
    "SEED",
    "SEEDS",
    "SLOW_REVERSAL",
    "SLOW_REVERSAL_BAD_START",
    "SPEED_STEPS",
    "WRONG_MODEL",
    "ZERO_CROSSING_S",
    "Case",
    "Log",
    "battery",
    "bench_drive",
    "cases",
    "ekf_config",
    "ekf_peer",
    "estimator_configs",
    "for_case",
    "format_table",
    "geomean",
    "glitch",
    "make_log",
    "metrics",
    "pool_seeds",
    "report_lines",
    "run_config",
    "run_estimator",
    "swap_theta_omega",
    "theta_bound",
    "tune_ekf",
    "verdict",
    "with_inverter",
    "with_seed",
    "write_results",
]


@dataclass
class _Job:
    case: Case
    estimators: Mapping[str, EstimatorConfig]
    peers: bool
    results: dict = field(default_factory=dict)


def _run_case(job: _Job) -> dict | None:
    """Every estimator on one case's log (a process-pool task; the case carries its seed).

    None when the sensored drive lost control with this seed (no usable log).
    """
    try:
        log = make_log(job.case)
    except RuntimeError:
        return None
    out: dict[str, dict] = {}
    for name, cfg in job.estimators.items():
        out[name] = run_config(cfg, job.case, log)
    if log.u_true is not None:  # the same estimators on the exact voltage of the same run
        exact = replace(log, u=log.u_true)
        for name, cfg in job.estimators.items():
            out[f"{name}{EXACT}"] = run_config(cfg, job.case, exact)
    from mhe_qp.estimators.peers import FluxObserver, MotulatorObserver, motulator_available

    model = job.case.model or job.case.config.motor
    peers = [(FLUX_OBSERVER, FluxObserver)]
    if job.peers and motulator_available():
        peers.append((MOTULATOR, MotulatorObserver))
    for name, cls in peers:
        th, w, us = run_estimator(cls(model, log.ts), log)
        out[name] = {**metrics(th, w, log, job.case.events), "us_per_step": us, "_trace": th}
    t = np.arange(log.i.shape[0]) * log.ts
    truth = log.theta_e
    return {"results": out, "t": t, "theta_true": truth, "bound": theta_bound(job.case, log)}


def pool_seeds(runs: Sequence[dict]) -> dict:
    """One case's metrics over its seeds (the runs of :func:`metrics`, or bounds).

    rms pooled (the root of the mean square), θ max and convergence time the worst seed's
    (NaN if any seed did not converge), events pooled per event; ``theta_rms_per_seed`` kept.
    """

    def rms(vals) -> float:
        v = np.asarray([math.nan if x is None else x for x in vals], dtype=float)
        return float(np.sqrt(np.mean(v**2)))

    def worst(vals) -> float:
        v = np.asarray([math.nan if x is None else x for x in vals], dtype=float)
        return float(np.max(v))  # NaN if any is NaN

    first = runs[0]  # its other entries (the step time) are kept as they are
    out = {k: v for k, v in first.items() if k not in ("events", "_trace")}
    for k in ("theta_rms", "speed_rms"):
        if k in first:
            out[k] = rms([r[k] for r in runs])
    for k in ("theta_max", "convergence_s"):
        if k in first:
            out[k] = worst([r[k] for r in runs])
    events = []
    for j, ev in enumerate(first.get("events", [])):
        per = [r["events"][j] for r in runs]
        e = {"t": ev["t"], "theta_rms": rms([p["theta_rms"] for p in per])}
        if "theta_max" in ev:
            e["theta_max"] = worst([p["theta_max"] for p in per])
            e["speed_rms"] = rms([p["speed_rms"] for p in per])
        events.append(e)
    out["events"] = events
    for k, src in (("event_theta_rms", "theta_rms"), ("event_theta_max", "theta_max")):
        vals = [e[src] for e in events if src in e]
        out[k] = max(vals) if vals else math.nan
    if "event_speed_rms" in first:
        vals = [e["speed_rms"] for e in events if "speed_rms" in e]
        out["event_speed_rms"] = max(vals) if vals else math.nan
    out["theta_rms_per_seed"] = [r["theta_rms"] for r in runs]
    if "_trace" in first:
        out["_trace"] = first["_trace"]
    return out


#: The project's own implementation of the Hinkkanen et al. (2018) observer (always run).
FLUX_OBSERVER = "flux observer (Hinkkanen 2018)"
#: motulator's implementation of it (run when motulator is installed).
MOTULATOR = "motulator flux observer"


def _case_summary(
    case: Case, seeds: Sequence[int], flat: Sequence[dict | None], traces: dict
) -> dict:
    """One case's entry of the result: its runs (one per seed, None if lost) pooled.

    The first usable seed's θ-error traces are stored in ``traces`` under the case's name.
    """
    runs = [x for x in flat if x is not None]
    used = [s for s, x in zip(seeds, flat, strict=True) if x]
    if not runs:
        raise RuntimeError(f"the sensored drive lost control in case {case.name!r}, every seed")
    r = dict(runs[0])  # the first seed's traces
    r["results"] = {n: pool_seeds([x["results"][n] for x in runs]) for n in runs[0]["results"]}
    bounds = [x["bound"] for x in runs]
    r["bound"] = None if any(b is None for b in bounds) else pool_seeds(bounds)
    per = {n: {k: v for k, v in m.items() if k != "_trace"} for n, m in r["results"].items()}
    best = min(per, key=lambda n: per[n]["theta_rms"])
    e = {
        n: np.degrees(wrap_angle_array(m["_trace"] - r["theta_true"]))
        for n, m in r["results"].items()
    }
    traces[case.name] = {"t": r["t"], "theta_err": e}
    return {
        "name": case.name,
        "events": list(case.events),
        "best": best,
        "estimators": per,
        "bound": r["bound"],
        "seeds": used,
    }


def battery(
    quick: bool = False,
    *,
    extra: Mapping[str, EstimatorConfig] | None = None,
    peers: bool = True,
    workers: int = 2,
    case_filter: Callable[[Case], bool] | None = None,
    progress: Callable[[str], None] | None = None,
    seeds: Sequence[int] = SEEDS,
    inverter: str = "average",
    salient: bool = False,
) -> dict:
    """Run the battery; a JSON-ready result (the θ-error traces kept under ``_traces``).

    Parameters
    ----------
    quick : bool
        Shorter logs and a 2-point EKF grid.
    extra : mapping, optional
        More estimators (name → configuration), e.g. from ``--config`` files.
    peers : bool
        Include motulator's observer when it is installed (the project's own flux observer,
        :class:`mhe_qp.estimators.peers.FluxObserver`, is always included).
    workers : int
        Processes (cases run in parallel; results do not depend on it).
    case_filter : callable, optional
        Keep only the cases it accepts (tests).
    seeds : sequence of int
        Noise seeds of every case (:data:`SEEDS`); the EKF is tuned on the first.
    inverter : {"average", "switching"}
        The drive's inverter model (:func:`with_inverter`); on the switching one every
        estimator also runs on the exact voltage (names ending in :data:`EXACT`).
    progress : callable, optional
        Called with a line of text per finished stage.
    salient : bool
        The salient set's cases and estimators instead
        (:mod:`mhe_qp.scenarios.benchmarks.salient_cases`).
    """
    from mhe_qp.estimators.peers import motulator_available, motulator_version

    say = progress or (lambda _s: None)
    t_start = time.perf_counter()
    all_cases = [
        with_inverter(c, inverter)
        for c in cases(quick, salient)
        if case_filter is None or case_filter(c)
    ]
    seeds = tuple(int(s) for s in seeds) or SEEDS
    nominal = [with_seed(c, seeds[0]) for c in all_cases if c.nominal]
    with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
        logs = list(pool.map(make_log, nominal))
        say(f"{len(logs)} nominal logs made; tuning the EKF")
        q_ekf, grid = tune_ekf(list(zip(nominal, logs, strict=True)), quick, pool.map)
        say(f"EKF tuned: q_diag = {q_ekf}")
        ests = dict(estimator_configs(q_ekf))
        ests.update(extra or {})
        if salient:  # the active-flux EKF with its own Q beside the tuned one
            from mhe_qp.scenarios.benchmarks.salient_cases import salient_estimators

            ests.update(salient_estimators())
        jobs = [_Job(with_seed(c, s), ests, peers) for c in all_cases for s in seeds]
        flat = list(pool.map(_run_case, jobs))
    names = [*ests, FLUX_OBSERVER] + ([MOTULATOR] if peers and motulator_available() else [])
    if inverter != "average":
        names += [f"{n}{EXACT}" for n in ests]
    out_cases = []
    traces = {}
    ns = len(seeds)
    for j, c in enumerate(all_cases):
        out_cases.append(_case_summary(c, seeds, flat[j * ns : (j + 1) * ns], traces))
    result = {
        "quick": quick,
        "inverter": inverter,
        "salient": salient,
        "convergence_s": CONVERGENCE_S,
        "event_s": EVENT_S,
        "seeds": list(seeds),
        "ekf_grid": grid,
        "ekf_q_diag": list(q_ekf),
        "estimators": names,
        "configs": {n: c.to_dict() for n, c in ests.items()},
        "peers": {
            FLUX_OBSERVER: "mhe_qp.estimators.peers.FluxObserver (this project's implementation)",
            MOTULATOR: (
                f"motulator {motulator_version()}" if motulator_available() else "not installed"
            ),
        },
        "cases": out_cases,
        "wall_s": time.perf_counter() - t_start,
        "_traces": traces,
    }
    result["verdict"] = verdict(result)
    return result


def main(argv: Sequence[str] | None = None) -> None:
    """Print the battery's report (``--out DIR`` also writes JSON, markdown and PNG)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="0.3 s logs, 2-point EKF grid")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument(
        "--inverter",
        choices=("average", "switching"),
        default="average",
        help="the drive's inverter model (switching: every estimator also on the exact voltage)",
    )
    a = ap.parse_args(argv)
    res = battery(a.quick, progress=print, inverter=a.inverter)
    print("\n".join(report_lines(res)))
    if a.out is not None:
        write_results(res, a.out)


if __name__ == "__main__":
    main()
