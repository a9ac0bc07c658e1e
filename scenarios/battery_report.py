"""The battery's report: markdown tables, the targets' verdict, the JSON, markdown and PNG files.

See :mod:`mhe_qp.scenarios.battery`; that module re-exports every public name here.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from mhe_qp.scenarios.battery_cases import (
    GLITCHES,
    LOAD_STEP,
    LOW_SPEED,
    REVERSAL,
    SLOW_REVERSAL,
    SPEED_STEPS,
    WRONG_MODEL,
    ZERO_CROSSING_S,
)
from mhe_qp.scenarios.battery_estimators import DEFAULT_MHE, EKF, EKF_GATED

__all__ = [
    "BOUND",
    "LOCK_UP_DEG",
    "ekf_peer",
    "format_table",
    "report_lines",
    "verdict",
    "write_results",
]


def _f(v: float, fmt: str) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


#: The bound's column (θ rms tables; :func:`theta_bound`).
BOUND = "Cramér–Rao bound"


def format_table(result: dict, metric: str = "theta_rms", fmt: str = ".3f") -> list[str]:
    """One markdown table: cases × estimators, the best per case in bold.

    The θ rms tables start with the :data:`BOUND` column (never bold: not an estimator).
    """
    names = result["estimators"]
    with_bound = metric in ("theta_rms", "event_theta_rms") and any(
        c.get("bound") for c in result["cases"]
    )
    head = ([BOUND] if with_bound else []) + list(names)
    lines = ["| case | " + " | ".join(head) + " |", "|---|" + "---|" * len(head)]
    for c in result["cases"]:
        vals = {n: c["estimators"][n][metric] for n in names if n in c["estimators"]}
        finite = {n: v for n, v in vals.items() if not math.isnan(v)}
        best = min(finite.values()) if finite else math.nan
        cells = []
        for n in names:
            v = vals.get(n, math.nan)
            s = _f(v, fmt)
            cells.append(f"**{s}**" if finite and v == best else s)
        if with_bound:
            b = c.get("bound") or {}
            cells.insert(0, _f(b.get(metric, math.nan), fmt))
        lines.append(f"| {c['name']} | " + " | ".join(cells) + " |")
    return lines


def report_lines(result: dict) -> list[str]:
    """The whole text report: EKF grid, the θ rms table (best bold), the other metrics."""
    lines = [f"EKF grid ({len(result['ekf_grid'])} points, geometric-mean θ rms, nominal cases):"]
    lines += [
        f"  q_diag={g['q_diag']}: {g['geomean_theta_rms']:.4f}°" for g in result["ekf_grid"][:5]
    ]
    lines.append(f"chosen EKF q_diag = {result['ekf_q_diag']}")
    lines.append(f"peers: {result['peers']}")
    v = verdict(result)
    if v:
        lines += ["", f"### Targets, for {DEFAULT_MHE!r}", "", "| target | this run | met |"]
        lines.append("|---|---|---|")
        lines += [f"| {r['target']} | {r['value']} | {'yes' if r['met'] else 'no'} |" for r in v]
    for title, metric, fmt in (
        ("θ rms after 0.1 s (electrical °)", "theta_rms", ".3f"),
        ("θ max after 0.1 s (electrical °)", "theta_max", ".2f"),
        ("worst event θ rms, 0.1 s after each event (°)", "event_theta_rms", ".3f"),
        ("worst event θ max (°)", "event_theta_max", ".2f"),
        ("speed rms after 0.1 s (mechanical rpm)", "speed_rms", ".2f"),
        ("convergence time from θ0 = 0 (s, |θ err| < 2° for good)", "convergence_s", ".4f"),
        ("step time (µs, informative: wall clock)", "us_per_step", ".0f"),
    ):
        lines += ["", f"### {title}", ""]
        lines += format_table(result, metric, fmt)
    return lines


#: θ max (electrical degrees, after the convergence time) from which the verdict calls a case a
#: lock-up: far beyond a wrong model's bias (the EKF's 7° here), so only the mirror branch
#: (θ + π, −ω) or an escape from it reaches it. At 90° an escape peaking at 89° (18° rms on its
#: seed) passed for converged.
LOCK_UP_DEG = 30.0


def ekf_peer(case: str) -> str:
    """The EKF a case's ratios are taken against: the gated one with glitches, else the plain."""
    return EKF_GATED if case == GLITCHES else EKF


def verdict(result: dict, mhe: str = DEFAULT_MHE) -> list[dict]:
    """The estimator-quality targets, measured on this run for ``mhe``.

    Each row: ``target`` (text), ``value`` (text), ``met`` (bool). Ratios are against the
    tuned EKF of the same run (the gated one on the glitch case).
    """
    by = {c["name"]: c["estimators"] for c in result["cases"]}
    bounds = {c["name"]: c.get("bound") for c in result["cases"]}
    rows: list[dict] = []

    def add(target: str, value: str, met: bool) -> None:
        rows.append({"target": target, "value": value, "met": bool(met)})

    if mhe not in next(iter(by.values()), {}):
        return rows
    ratios = {}
    for name, ests in by.items():
        peer = ekf_peer(name)
        if peer in ests:
            ratios[name] = ests[mhe]["theta_rms"] / ests[peer]["theta_rms"]
    if ratios:
        worst = max(ratios, key=ratios.get)
        over = [f"{n} {r:.3f}×" for n, r in ratios.items() if not r <= 1.05]
        add(
            "θ rms ≤ 1.05× the EKF on every case (the gated EKF with glitches)",
            f"worst {ratios[worst]:.2f}× ({worst})"
            + (f"; over: {', '.join(over)}" if over else ""),
            not over,
        )
    if SLOW_REVERSAL in ratios:
        r = ratios[SLOW_REVERSAL]
        bound = bounds.get(SLOW_REVERSAL) or {}
        ekf = by[SLOW_REVERSAL][EKF]["theta_rms"]
        note = ""
        if bound.get("theta_rms") is not None:
            note = (
                f" (0.7× the EKF is {0.7 * ekf:.3f}°; the Cramér–Rao bound on these logs "
                f"{bound['theta_rms']:.3f}°)"
            )
        add("θ rms ≤ 0.7× the EKF through the slow zero crossing", f"{r:.2f}×{note}", r <= 0.7)
        ests = by[SLOW_REVERSAL]

        def at_zero(name: str) -> float:
            evs = ests[name].get("events", [])
            ev = [e for e in evs if abs(e["t"] - ZERO_CROSSING_S) < 1e-9]
            return ev[0]["theta_rms"] if ev else math.nan

        r = at_zero(mhe) / at_zero(EKF) if EKF in ests else math.nan
        bz = [e for e in bound.get("events", []) if abs(e["t"] - ZERO_CROSSING_S) < 1e-9]
        note = f"; the bound {bz[0]['theta_rms']:.3f}°" if bz else ""
        add(
            "… and in the 0.1 s after the zero crossing alone",
            f"{r:.2f}× ({at_zero(mhe):.3f}° against {at_zero(EKF):.3f}°{note})",
            r <= 0.7,
        )
    lost = [
        f"{n} ({e[mhe]['theta_max']:.0f}°)"
        for n, e in by.items()
        if not e[mhe]["theta_max"] < LOCK_UP_DEG
    ]
    add(
        f"no lock-up: θ max < {LOCK_UP_DEG:g}° after 0.1 s on every case",
        ", ".join(lost) or "none",
        not lost,
    )
    for case, lim in ((LOAD_STEP, 1.0), (SPEED_STEPS, 1.0), (REVERSAL, 3.0), (SLOW_REVERSAL, 3.0)):
        if case in by:
            v = by[case][mhe]["theta_max"]
            add(f"θ max ≤ {lim:g}° ({case})", f"{v:.2f}°", v <= lim)
    for case, lim in ((WRONG_MODEL, 0.5), (LOW_SPEED, 0.1)):
        if case in by:
            v = by[case][mhe]["theta_rms"]
            add(f"θ rms ≤ {lim:g}° ({case})", f"{v:.3f}°", v <= lim)
    late = []
    for name, ests in by.items():
        a, b = ests[mhe]["convergence_s"], ests.get(EKF, {}).get("convergence_s", math.nan)
        a, b = (math.nan if v is None else v for v in (a, b))  # None: NaN read from JSON
        if math.isnan(b):
            continue
        if math.isnan(a) or a > b + 1e-12:
            late.append(f"{name} ({_f(a, '.4f')} s against {b:.4f} s)")
    add("converged (|θ err| < 2°) no later than the EKF", "; ".join(late) or "every case", not late)
    return rows


def write_results(result: dict, out: Path) -> list[Path]:
    """``battery.json`` (atomic), ``battery.md`` and ``battery.png`` in ``out``."""
    from mhe_qp.logio.atomic import atomic_write, write_text

    out.mkdir(parents=True, exist_ok=True)
    data = {k: v for k, v in result.items() if not k.startswith("_")}
    paths = [out / "battery.json", out / "battery.md", out / "battery.png"]
    write_text(paths[0], json.dumps(_jsonable(data), indent=1, allow_nan=True) + "\n")
    write_text(paths[1], "\n".join(report_lines(result)) + "\n")
    from mhe_qp.scenarios.battery_plot import battery_figure

    fig = battery_figure(result)
    import matplotlib.pyplot as plt

    try:
        atomic_write(paths[2], lambda f: fig.savefig(f, dpi=90, format="png"))
    finally:
        plt.close(fig)
    return paths


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and math.isnan(v):
        return None
    if isinstance(v, np.generic):
        return v.item()
    return v
