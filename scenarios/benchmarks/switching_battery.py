"""The switching-level battery: ``python -m mhe_qp.scenarios.benchmarks.switching_battery``.

Cases (:func:`switching_case`, one seed each, :data:`N_CASES` by default): a randomised motor
(2–7 pole pairs; rated speed 1500–4000 rpm; ψ_f for 70 % of V_dc/√3 at the rated speed;
rated current 2–20 A; L from a ripple of about a quarter of it and 0.15–0.4 ψ_f / I_r;
R from a 2–6 % drop; J for 0.05–0.3 s to the rated speed at the rated torque) on a DC link of
24–560 V (log-uniform) at T_s = 50–125 µs; MOSFETs below 150 V, IGBTs above 300 V, either
in between, with drops, dead time (0.2–1 µs MOSFET, 1–3 µs IGBT), node capacitance
0.3–3 nF and a minimum pulse up to 1 µs (:class:`~mhe_qp.drive.inverter_params.SwitchingParams`);
the firmware compensates a nominal dead time 0.7–1.3 × the true one, its 12-bit ADC
(±2.5 i_max) has offsets of 1–4 counts and gains within ±2 % per phase, noise of 0.5–2
counts (:class:`~mhe_qp.drive.inverter_params.FirmwareParams`). The speed profile is one of:
steady (30 rpm … 0.8 × rated, log-uniform) with a load step, a start from standstill (ramp to
0.2–0.6 × rated in 0.2 s), a slow reversal (±50–300 rpm at 200–1000 rpm/s), a load step at
0.2–0.7 × rated. The drive is closed on its encoder from a random rotor angle
(:mod:`mhe_qp.drive.switching_drive`); the log holds the firmware's commanded voltage and
the exact average voltage of the same periods, the duties, the phase currents and the truth.

Estimators: the default configuration (:class:`~mhe_qp.estimators.config.EstimatorConfig`,
the speed-state MHE), the EKF (``kind = "ekf"``) and the EKF from four starts
(``ekf.starts = 4``), all with the true motor, each built by
:func:`mhe_qp.estimators.factory.build_estimator` (the MHE in its generated C when a
compiler is there, else Python), each run from θ0 = 0, ω0 = 0 on the commanded and on the
exact voltage, and on the voltage the reader reconstructs with the case's commissioned
inverter file (:mod:`~mhe_qp.scenarios.benchmarks.switching_commissioning`). Metrics after
:data:`CONVERGENCE_S`: θ rms and max (electrical °), and
whether the case *lost the angle*: more than :data:`LOST_SHARE` of the samples with
|e| > :data:`LOST_DEG`. Printed per estimator and voltage: the median θ rms, the largest θ
max, the share of lost cases, and the same over the cases whose |speed reference| stays at
or above :data:`FAST_RPM` after the convergence time.

``--quick``: :data:`QUICK_CASES` cases of 0.25 s (CI). ``--cases N``, ``--out FILE`` (JSON).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import NamedTuple

import numpy as np
from mhe_qp.scenarios.benchmarks.switching_commissioning import commission

from mhe_qp.drive.inverter_params import FirmwareParams, SwitchingParams
from mhe_qp.drive.sim import DriveConfig, profile_samples, simulate_drive
from mhe_qp.errors import EstimatorBackendError, InvalidParameterError
from mhe_qp.estimators.config import EstimatorConfig, apply_overrides
from mhe_qp.estimators.factory import build_estimator
from mhe_qp.logio.atomic import write_text
from mhe_qp.logio.period_voltage import PeriodVoltage
from mhe_qp.model.angles import wrap_angle_array
from mhe_qp.model.inverter import InverterParams
from mhe_qp.model.motor import MotorParams

__all__ = [
    "CONVERGENCE_S",
    "N_CASES",
    "SwitchingCase",
    "estimators",
    "evaluate",
    "main",
    "run_battery",
    "summarise",
    "switching_case",
]

#: Cases of the full battery, and of ``--quick``.
N_CASES, QUICK_CASES = 40, 4
#: Log lengths (s).
DURATION_S, QUICK_DURATION_S = 0.6, 0.25
#: Metrics start here (s).
CONVERGENCE_S = 0.1
#: A case loses the angle when more than LOST_SHARE of its samples are off by > LOST_DEG.
LOST_DEG, LOST_SHARE = 5.0, 0.01
#: A wrong-angle lock: more than LOCK_MS in a row off by more than LOCK_DEG (ms, °).
LOCK_DEG, LOCK_MS = 90.0, 50.0
#: Cases whose |speed reference| stays at or above this after the convergence time (rpm).
FAST_RPM = 150.0
#: Redraws of a case whose sensored drive loses control (a derived seed each time).
_REDRAWS = 5
_SQRT3 = math.sqrt(3.0)
_RPM = 60.0 / (2.0 * math.pi)


class SwitchingCase(NamedTuple):
    """One case: the log, the truth, the true motor and the inverter (unpacks as a tuple).

    Attributes
    ----------
    log : dict of str → ndarray
        Columns ``t`` (s); ``u_alpha, u_beta`` (the firmware's commanded voltage, V);
        ``u_alpha_true, u_beta_true`` (the exact average voltage of the same period, V);
        ``i_alpha, i_beta`` and ``i_a, i_b, i_c`` (measured, A); ``d_a, d_b, d_c`` (duties
        as loaded, applied over [t_k, t_{k+1})); ``v_dc`` (V); row k per DESIGN §5.
    truth : dict of str → ndarray
        ``theta_e`` (rad, wrapped), ``omega_e`` (rad/s, electrical), ``i_alpha, i_beta`` (the
        plant's currents, A), ``rpm_ref`` (mechanical rpm).
    motor : MotorParams
        The simulated motor.
    inverter : dict
        ``switching`` (:class:`SwitchingParams`), ``firmware`` (:class:`FirmwareParams`),
        ``dead_time`` (s, true), ``v_dc`` (V), ``ts`` (s), and ``nominal``: what the firmware
        knows, in the inverter file's names (``dead_time`` = the nominal one, ``t_pwm``,
        ``v_dc``, ``compensated``, ``delay`` = 0, ``device``, ``voltage`` = "commanded").
    meta : dict
        ``seed``, ``profile``, ``fast`` (speed ≥ :data:`FAST_RPM` after the convergence
        time), ``redraw`` (0 unless the first draw's drive lost control).
    """

    log: dict
    truth: dict
    motor: MotorParams
    inverter: dict
    meta: dict


def _motor(rng: np.random.Generator, v_dc: float, ts: float) -> tuple[MotorParams, float]:
    """A motor for this DC link and period, and its rated current (A)."""
    p = int(rng.integers(2, 8))
    rated_rpm = float(rng.uniform(1500.0, 4000.0))
    w_r = p * rated_rpm / _RPM
    psi = 0.7 * v_dc / _SQRT3 / w_r
    i_r = float(np.exp(rng.uniform(np.log(2.0), np.log(20.0))))
    ell = max(v_dc * ts / (4.0 * i_r), float(rng.uniform(0.15, 0.4)) * psi / i_r)
    r = float(rng.uniform(0.02, 0.06)) * v_dc / _SQRT3 / i_r
    t_rated = 1.5 * p * psi * i_r
    j = t_rated * float(rng.uniform(0.05, 0.3)) / (rated_rpm / _RPM)
    return MotorParams(R=r, L=ell, psi_f=psi, pole_pairs=p, J=j, rated_rpm=rated_rpm), i_r


def _profile(rng: np.random.Generator, rated_rpm: float, t_rated: float, d: float) -> tuple:
    """(kind, speed profile, load profile) of a case of length d (s)."""
    kind = str(rng.choice(["steady", "standstill", "reversal", "load step"]))
    t1 = 0.5 * d
    if kind == "steady":
        rpm = float(np.exp(rng.uniform(np.log(30.0), np.log(0.8 * rated_rpm))))
        lo, hi = 0.05 * t_rated, 0.3 * t_rated
        return kind, ((0.0, rpm),), ((0.0, lo), (t1, lo), (t1, hi))
    if kind == "standstill":
        rpm = float(rng.uniform(0.2, 0.6)) * rated_rpm
        return kind, ((0.0, 0.0), (0.02, 0.0), (0.22, rpm)), ((0.0, 0.1 * t_rated),)
    if kind == "reversal":
        rpm = float(rng.uniform(50.0, 300.0))
        ramp = 2.0 * rpm / float(rng.uniform(200.0, 1000.0))
        t0 = 0.05
        return kind, ((0.0, rpm), (t0, rpm), (t0 + ramp, -rpm)), ((0.0, 0.05 * t_rated),)
    rpm = float(rng.uniform(0.2, 0.7)) * rated_rpm
    lo, hi = 0.1 * t_rated, 0.8 * t_rated
    return kind, ((0.0, rpm),), ((0.0, lo), (t1, lo), (t1, hi))


def _draw(seed: int, duration: float) -> tuple[DriveConfig, str, float]:
    """The drive configuration of one case, its profile kind and its rated current."""
    rng = np.random.default_rng(seed)
    v_dc = float(np.exp(rng.uniform(np.log(24.0), np.log(560.0))))
    ts = round(float(rng.uniform(50e-6, 125e-6)), 7)
    motor, i_r = _motor(rng, v_dc, ts)
    if v_dc < 150.0:
        device = "mosfet"
    elif v_dc > 300.0:
        device = "igbt"
    else:
        device = str(rng.choice(["mosfet", "igbt"]))
    scale = 10.0 / i_r  # device resistances scaled to the current rating
    if device == "mosfet":
        dead = float(rng.uniform(0.2e-6, 1.0e-6))
    else:
        dead = float(rng.uniform(1.0e-6, 3.0e-6))
    sw = SwitchingParams(
        device=device,
        r_on=float(rng.uniform(0.01, 0.08)) * scale,
        v_ce0=float(rng.uniform(0.8, 1.5)),
        r_ce=float(rng.uniform(0.02, 0.1)) * scale,
        v_f=float(rng.uniform(0.7, 1.5)),
        r_f=float(rng.uniform(0.01, 0.05)) * scale,
        c_node=float(rng.uniform(0.3e-9, 3e-9)),
        t_min=float(rng.uniform(0.0, 1e-6)),
    )
    i_max = 1.5 * i_r
    adc_range = 2.5 * i_max
    lsb = 2.0 * adc_range / 4096
    offsets = rng.integers(1, 5, size=3) * rng.choice([-1.0, 1.0], size=3) * lsb
    fw = FirmwareParams(
        adc_bits=12,
        adc_range_a=adc_range,
        adc_offset_a=tuple(float(x) for x in offsets),
        adc_gain=tuple(float(x) for x in 1.0 + rng.uniform(-0.02, 0.02, size=3)),
        dead_time_nominal=dead * float(rng.uniform(0.7, 1.3)),
        comp_threshold_a=0.02 * i_r * float(rng.uniform(0.5, 2.0)),
    )
    t_rated = 1.5 * motor.pole_pairs * motor.psi_f * i_r
    kind, speed, load = _profile(rng, motor.rated_rpm, t_rated, duration)
    cfg = DriveConfig(
        motor=motor,
        ts=ts,
        duration=duration,
        speed_profile=speed,
        load_profile=load,
        startup="none",
        i_max=i_max,
        v_dc=v_dc,
        dead_time=dead,
        noise_std=lsb * float(rng.uniform(0.5, 2.0)),
        seed=seed,
        theta0=float(rng.uniform(-math.pi, math.pi)),
        inverter="switching",
        switching=sw,
        firmware=fw,
    )
    return cfg, kind, i_r


def switching_case(seed: int, quick: bool = False) -> SwitchingCase:
    """Build one seeded case's log (see the module docstring and :class:`SwitchingCase`).

    Parameters
    ----------
    seed : int
        The case's seed (motor, inverter, firmware, profile and noise all derive from it).
    quick : bool
        A 0.25 s log instead of 0.6 s.

    Raises
    ------
    RuntimeError
        If the sensored drive loses control on every redraw.
    """
    duration = QUICK_DURATION_S if quick else DURATION_S
    for redraw in range(_REDRAWS):
        cfg, kind, _ = _draw(int(seed) + 100_003 * redraw, duration)
        r = simulate_drive(cfg)
        if not r.lost_control:
            break
    else:
        raise RuntimeError(f"switching case {seed}: the sensored drive lost control every draw")
    sw = r.switching
    log = {
        "t": r.t,
        "u_alpha": r.u_ab[:, 0],
        "u_beta": r.u_ab[:, 1],
        "u_alpha_true": sw.u_true[:, 0],
        "u_beta_true": sw.u_true[:, 1],
        "i_alpha": r.i_meas[:, 0],
        "i_beta": r.i_meas[:, 1],
        "i_a": sw.i_abc[:, 0],
        "i_b": sw.i_abc[:, 1],
        "i_c": sw.i_abc[:, 2],
        "d_a": sw.d_abc[:, 0],
        "d_b": sw.d_abc[:, 1],
        "d_c": sw.d_abc[:, 2],
        "v_dc": np.full(r.t.size, sw.v_dc),
    }
    truth = {
        "theta_e": r.theta,
        "omega_e": r.omega,
        "i_alpha": r.i_ab[:, 0],
        "i_beta": r.i_ab[:, 1],
        "rpm_ref": r.rpm_ref,
    }
    k0 = round(CONVERGENCE_S / cfg.ts)
    fast = bool(np.min(np.abs(profile_samples(cfg.speed_profile, r.t[k0:]))) >= FAST_RPM)
    inverter = {
        "switching": cfg.switching,
        "firmware": cfg.firmware,
        "dead_time": cfg.dead_time,
        "v_dc": cfg.v_dc,
        "ts": cfg.ts,
        "noise_std": cfg.noise_std,
        "i_max": cfg.i_max,
        "nominal": {
            "dead_time": cfg.firmware.dead_time_nominal,
            "t_pwm": cfg.ts,
            "v_dc": cfg.v_dc,
            "compensated": cfg.firmware.dead_time_nominal > 0.0,
            "delay": 0,
            "device": cfg.switching.device,
            "voltage": "commanded",
        },
    }
    meta = {"seed": int(seed), "profile": kind, "fast": fast, "redraw": redraw}
    return SwitchingCase(log, truth, cfg.motor, inverter, meta)


# ---------------------------------------------------------------------------- estimators
def estimators() -> dict[str, EstimatorConfig]:
    """The battery's estimators: the default configuration, the EKF, the EKF from 4 starts."""
    base = EstimatorConfig()
    ekf = apply_overrides(base, {"kind": "ekf"}, source="battery")
    ekf4 = apply_overrides(base, {"kind": "ekf", "ekf": {"starts": 4}}, source="battery")
    return {"default": base, "EKF": ekf, "EKF, 4 starts": ekf4}


def _build(cfg: EstimatorConfig, motor: MotorParams, ts: float, backend: str = "auto"):
    """The estimator with the case's motor.

    ``backend``: ``"auto"`` builds an MHE's generated C and falls back to Python when there
    is no compiler (or an option only Python has); ``"c"`` or ``"python"`` force one. The EKF
    runs in Python.
    """
    cfg = cfg.model_copy(update={"motor": motor})
    if cfg.kind == "mhe" and backend != "python":
        try:
            return build_estimator(cfg, "c", ts=ts)
        except (EstimatorBackendError, InvalidParameterError):
            if backend == "c":
                raise
    return build_estimator(cfg, "python", ts=ts)


def _theta(est, i: np.ndarray, u: np.ndarray) -> np.ndarray:
    """θ̂ over a log from θ0 = 0, ω0 = 0 (step k gets i_k and u_{k−1})."""
    est.reset(0.0, 0.0)
    n = i.shape[0]
    th = np.empty(n)
    step, il, ul = est.step, i.tolist(), u.tolist()
    for k in range(n):
        th[k] = step(il[k], ul[k - 1] if k else ul[0])[0]
    return th


def _voltages(case: SwitchingCase, commissioned: InverterParams | None) -> dict:
    """The estimators' inputs per voltage: name → (i (n, 2) A, u (n, 2) V).

    ``commanded`` and ``exact`` with the measured currents; with a commissioned inverter
    file, ``commanded, commissioned`` and ``duties, commissioned``: the applied voltage the
    drive-log reader reconstructs from the commanded voltage (with the phase currents the
    firmware's compensation took) or from the duties, and the three sensors' currents without
    their zero and relative gains (:class:`~mhe_qp.logio.period_voltage.PeriodVoltage`, as
    ``mhe-qp estimate --inverter`` does with a log of i_a, i_b, i_c).
    """
    log = case.log
    i = np.column_stack([log["i_alpha"], log["i_beta"]])
    out = {
        "commanded": (i, np.column_stack([log["u_alpha"], log["u_beta"]])),
        "exact": (i, np.column_stack([log["u_alpha_true"], log["u_beta_true"]])),
    }
    if commissioned is None:
        return out
    ts = case.inverter["ts"]
    phase = np.column_stack([log["i_a"], log["i_b"], log["i_c"]])
    cmd = PeriodVoltage(commissioned, ts, commanded=True)
    u_cmd = np.column_stack([log["u_alpha"], log["u_beta"]])
    out["commanded, commissioned"] = cmd.convert(u_cmd, log["v_dc"], i, phase, True)[::-1]
    duty = PeriodVoltage(commissioned, ts, commanded=False)
    d = np.column_stack([log["d_a"], log["d_b"], log["d_c"]])
    out["duties, commissioned"] = duty.convert(d, log["v_dc"], i, phase, True)[::-1]
    return out


def _metrics(e: np.ndarray, ts: float) -> dict:
    """θ rms, max (°), the share off by > LOST_DEG and the longest run > 90° off (ms)."""
    far = np.abs(e) > LOCK_DEG
    edges = np.flatnonzero(np.diff(np.concatenate([[0], far.astype(np.int8), [0]])))
    runs = edges[1::2] - edges[::2]
    return {
        "theta_rms": float(np.sqrt(np.mean(e**2))),
        "theta_max": float(np.max(np.abs(e))),
        "share_off": float(np.mean(np.abs(e) > LOST_DEG)),
        "lock_ms": float(runs.max() * ts * 1e3) if runs.size else 0.0,
    }


def evaluate(
    case: SwitchingCase,
    configs: dict[str, EstimatorConfig],
    backend: str = "auto",
    commissioned: InverterParams | None = None,
) -> dict:
    """Every estimator on each voltage of :func:`_voltages`: θ rms, max, lost, lock."""
    ts = case.inverter["ts"]
    k0 = round(CONVERGENCE_S / ts)
    out = {}
    volts = _voltages(case, commissioned)
    for name, cfg in configs.items():
        for kind, (i, u) in volts.items():
            th = _theta(_build(cfg, case.motor, ts, backend), i, u)
            e = np.degrees(wrap_angle_array(th - case.truth["theta_e"]))[k0:]
            e = np.where(np.isfinite(e), e, 180.0)
            out[f"{name}, {kind}"] = _metrics(e, ts)
    return out


def summarise(rows: Sequence[dict]) -> dict[str, dict]:
    """Per estimator and voltage: median θ rms, max θ max, lost share; all and ≥ 150 rpm."""
    names = list(rows[0]["results"])
    out = {}
    for nm in names:
        res = {}
        for label, sel in (("all", rows), ("fast", [r for r in rows if r["meta"]["fast"]])):
            vals = [r["results"][nm] for r in sel]
            if not vals:
                res[label] = None
                continue
            res[label] = {
                "cases": len(vals),
                "median_theta_rms": float(np.median([v["theta_rms"] for v in vals])),
                "max_theta_max": float(np.max([v["theta_max"] for v in vals])),
                "lost": int(sum(v["share_off"] > LOST_SHARE for v in vals)),
                "locks": int(sum(v["lock_ms"] > LOCK_MS for v in vals)),
            }
        out[nm] = res
    return out


def run_battery(
    n_cases: int = N_CASES,
    quick: bool = False,
    first_seed: int = 1,
    progress: Callable[[str], None] | None = None,
    backend: str = "auto",
    workers: int = 1,
) -> dict:
    """Build and evaluate the cases; the per-case rows and the summary (JSON-ready).

    ``workers`` processes run the cases in parallel (the results do not depend on it).
    """
    say = progress or (lambda _s: None)
    seeds = list(range(first_seed, first_seed + n_cases))
    jobs = [(seed, quick, backend) for seed in seeds]
    rows = []
    with contextlib.ExitStack() as stack:
        if workers > 1:  # results arrive in case order as they finish
            pool = stack.enter_context(ProcessPoolExecutor(max_workers=workers))
            done = pool.map(_case_row, jobs)
        else:
            done = (_case_row(job) for job in jobs)
        for seed, row in zip(seeds, done, strict=True):
            _add(rows, seed, row, say)
    return {"cases": rows, "summary": summarise(rows), "quick": quick, "backend": backend}


def _add(rows: list, seed: int, row: dict, say: Callable[[str], None]) -> None:
    """Keep one case's row and say how it went."""
    rows.append(row)
    res = row["results"]
    say(
        f"case {seed}: {row['meta']['profile']}, p = {row['pole_pairs']}, "
        f"{row['v_dc']:.0f} V, {row['ts'] * 1e6:.0f} µs, {row['device']}: default θ rms "
        f"{res['default, commanded']['theta_rms']:.2f}° (commanded), "
        f"{res['default, exact']['theta_rms']:.2f}° (exact)"
    )


def _case_row(job: tuple[int, bool, str]) -> dict:
    """One case's description and results (a process-pool task)."""
    seed, quick, backend = job
    case = switching_case(seed, quick)
    res = evaluate(case, estimators(), backend, commission(case, quick))
    cfg = case.inverter
    return {
        "meta": case.meta,
        "pole_pairs": case.motor.pole_pairs,
        "v_dc": cfg["v_dc"],
        "ts": cfg["ts"],
        "device": cfg["switching"].device,
        "dead_time": cfg["dead_time"],
        "dead_time_nominal": cfg["firmware"].dead_time_nominal,
        "results": res,
    }


def report_lines(result: dict) -> list[str]:
    """The summary table as text lines."""
    lines = [
        f"θ error after {CONVERGENCE_S:g} s (electrical °); lost: > {LOST_SHARE:.0%} of the "
        f"samples off by > {LOST_DEG:g}°; locks: > {LOCK_MS:g} ms in a row off by > "
        f"{LOCK_DEG:g}°; fast: |speed reference| ≥ {FAST_RPM:g} rpm",
        f"{'estimator, voltage':<34} {'median rms':>10} {'max':>8} {'lost':>9} {'locks':>5}  "
        f"{'fast: median rms':>16} {'lost':>9}",
    ]
    for nm, s in result["summary"].items():
        a, f = s["all"], s["fast"]
        fast = (
            f"{f['median_theta_rms']:>16.3f} {f['lost']:>4d} / {f['cases']:<3d}" if f else " " * 26
        )
        lines.append(
            f"{nm:<34} {a['median_theta_rms']:>10.3f} {a['max_theta_max']:>8.1f} "
            f"{a['lost']:>4d} / {a['cases']:<3d} {a['locks']:>5d}  {fast}"
        )
    return lines


def main(argv: Sequence[str] | None = None) -> None:
    """Run the battery and print its table (``--out`` also writes the JSON)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=f"{QUICK_CASES} short cases (CI)")
    ap.add_argument("--cases", type=int, default=None, help=f"cases (default {N_CASES})")
    ap.add_argument("--first-seed", type=int, default=1, help="seed of the first case")
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    ap.add_argument("--backend", choices=("auto", "c", "python"), default="auto")
    ap.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    a = ap.parse_args(argv)
    n = a.cases if a.cases is not None else (QUICK_CASES if a.quick else N_CASES)
    if n < 1:
        raise SystemExit("--cases must be at least 1")
    res = run_battery(n, a.quick, a.first_seed, print, a.backend, max(1, a.workers))
    print("\n".join(report_lines(res)))
    if a.out is not None:
        write_text(a.out, json.dumps(res, indent=1, default=str))


if __name__ == "__main__":
    main()
