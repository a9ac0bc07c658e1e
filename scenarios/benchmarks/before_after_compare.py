"""The comparisons of :mod:`mhe_qp.scenarios.benchmarks.before_after`: one function per item.

Each function reads the files one item's commands wrote in the ``before`` and the ``after``
folder and returns the lines of the page: what is identical, what changed (before → after).
Accuracy figures and instruction counts are deterministic (seeded runs, callgrind), so they are
compared exactly; wall-clock figures (a time budget) are named as such.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

__all__ = ["battery", "bench_c", "compare", "estimate", "quality"]

#: The battery's per-estimator figures compared (electrical °, rpm, s).
BATTERY_KEYS = (
    "theta_rms",
    "theta_max",
    "speed_rms",
    "event_theta_rms",
    "event_theta_max",
    "event_speed_rms",
    "convergence_s",
)
#: The estimate runs: name → the options after ``mhe-qp estimate``.
ESTIMATES = {
    "default_c": "--backend c",
    "default_python": "--backend python",
    "ekf_python": "--estimator ekf --backend python",
    "condensed_c": "--formulation condensed --backend c",
    "condensed_python": "--formulation condensed --backend python",
}


def _load(path: Path):
    return json.loads(path.read_text(encoding="utf-8"))


def _num(v) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.4g}"


def battery(before: Path, after: Path) -> list[str]:
    """``battery.json`` of both sides: every case × estimator × metric, the best, the verdict."""
    b, a = _load(before / "battery" / "battery.json"), _load(after / "battery" / "battery.json")
    bc, ac = {c["name"]: c for c in b["cases"]}, {c["name"]: c for c in a["cases"]}
    lines = [f"EKF picked: {b['ekf_q_diag']} before, {a['ekf_q_diag']} after"]
    if set(bc) != set(ac):
        lines.append(f"cases only before: {sorted(set(bc) - set(ac))}; only after: "
                     f"{sorted(set(ac) - set(bc))}")  # fmt: skip
    same, changed, best = 0, [], []
    for name in (n for n in bc if n in ac):
        eb, ea = bc[name]["estimators"], ac[name]["estimators"]
        for est in (e for e in eb if e in ea):
            for k in BATTERY_KEYS:
                x, y = eb[est].get(k), ea[est].get(k)
                if x is None and y is None:
                    continue
                if x == y:
                    same += 1
                else:
                    changed.append(f"  {name} | {est} | {k}: {_num(x)} → {_num(y)}")
        if bc[name]["best"] != ac[name]["best"]:
            best.append(f"  {name} | best: {bc[name]['best']} → {ac[name]['best']}")
    lines.append(f"figures (case × estimator × metric): {same} identical, {len(changed)} changed")
    lines += changed + best
    bv, av = {v["target"]: v for v in b["verdict"]}, {v["target"]: v for v in a["verdict"]}
    for t in (t for t in bv if t in av and bv[t] != av[t]):
        lines.append(f"  target {t!r}: {bv[t]['value']} (met {bv[t]['met']}) → "
                     f"{av[t]['value']} (met {av[t]['met']})")  # fmt: skip
    lost = [
        f"{n} | {e}"
        for n in bc
        if n in ac
        for e, m in bc[n]["estimators"].items()
        if (m.get("theta_max") or 0) < 30 <= (ac[n]["estimators"].get(e, {}).get("theta_max") or 0)
    ]
    lines.append("angle lost after (θ max ≥ 30°) where it was not before: " + (
        "; ".join(lost) or "none"))  # fmt: skip
    return lines


def _quality_rows(text: str) -> dict[str, str]:
    rows = {}
    for ln in text.splitlines():
        cells = [c.strip() for c in ln.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0] not in ("case", "---") and not cells[0].startswith("-"):
            rows[cells[0]] = f"{cells[2]} ({cells[1]}, met: {cells[3]})"
    return rows


def quality(before: Path, after: Path) -> list[str]:
    """The quality targets' table (θ rms, worst seed, electrical °) of both sides."""
    b = _quality_rows((before / "quality.txt").read_text(encoding="utf-8"))
    a = _quality_rows((after / "quality.txt").read_text(encoding="utf-8"))
    lines = [f"{len(b)} rows before, {len(a)} after; identical: {sum(b[k] == a.get(k) for k in b)}"]
    lines += [f"  {k}: {b[k]}" + ("" if a.get(k) == b[k] else f" → {a.get(k)}") for k in b]
    return lines


def _csv(path: Path):
    import numpy as np

    return np.genfromtxt(path, delimiter=",", names=True)


def estimate(before: Path, after: Path, runs: tuple[str, ...]) -> list[str]:
    """Per run: θ rms / max and speed rms against the log's truth, and θ̂, ω̂ row by row."""
    import numpy as np

    lines = ["run | θ rms (°) | θ max (°) | speed rms (rpm) | θ̂, ω̂ per row | rows with status 0"]
    for run in runs:
        jb, ja = before / f"est_{run}.json", after / f"est_{run}.json"
        if not (jb.is_file() and ja.is_file()):
            lines.append(
                f"{run} | refused on {'both sides' if jb.is_file() == ja.is_file() else 'one side'}"
            )
            continue
        tb, ta = _load(jb)["truth"], _load(ja)["truth"]
        fig = []
        for path in (("theta_err_deg", "rms"), ("theta_err_deg", "max"), ("speed_err_rpm", "rms")):
            x, y = tb[path[0]][path[1]], ta[path[0]][path[1]]
            fig.append(f"{x:.4f}" + (" =" if x == y else f" → {y:.4f}"))
        cb, ca = _csv(before / f"est_{run}.csv"), _csv(after / f"est_{run}.csv")
        dev = max(float(np.nanmax(np.abs(cb[c] - ca[c]))) for c in ("theta_hat", "omega_hat"))
        rows = "bit-identical" if dev == 0 else f"max |Δ| = {dev:.3g}"
        valid = f"{_load(jb)['valid']} → {_load(ja)['valid']}"
        lines.append(f"{run} | " + " | ".join(fig) + f" | {rows} | {valid}")
    return lines


def _windows(row: dict) -> int:
    """The windows a compare row was evaluated on: its count, or the time budget's ("budget: N")."""
    m = re.search(r"budget: (\d+) windows", row.get("note") or "")
    return int(m.group(1)) if m else int(row["windows"])


def compare(before: Path, after: Path) -> list[str]:
    """``compare.json``: the same rows, their ``correct`` flag, success rate and deviation."""

    def rows(p: Path) -> dict:
        return {(r["formulation"], r["solver"], r["horizon"]): r for r in _load(p)["results"]}

    b, a = rows(before / "compare.json"), rows(after / "compare.json")
    keys = [k for k in b if k in a]
    lines = [f"rows: {len(b)} before, {len(a)} after, {len(keys)} in both"]
    corr = sum(b[k]["correct"] == a[k]["correct"] for k in keys)
    lines.append(f"correct flag the same on {corr} of {len(keys)} "
                 f"({sum(a[k]['correct'] for k in keys)} correct after)")  # fmt: skip
    moved = [k for k in keys if b[k]["max_deviation"] != a[k]["max_deviation"]]
    other = sum(_windows(b[k]) != _windows(a[k]) for k in moved)
    lines.append(f"largest deviation identical on {len(keys) - len(moved)} of {len(keys)}; of "
                 f"the {len(moved)} others, {other} ran on another number of windows (the time "
                 "budget is wall-clock)")  # fmt: skip
    for k in keys:
        x, y = b[k], a[k]
        if x["correct"] != y["correct"] or x["success_rate"] != y["success_rate"]:
            budget = re.search(r"budget", y["note"] + x["note"]) is not None
            lines.append(f"  {'/'.join(map(str, k))}: correct {x['correct']} → {y['correct']}, "
                         f"success rate {x['success_rate']:g} → {y['success_rate']:g}"
                         + (" (under the time budget)" if budget else ""))  # fmt: skip
    return lines


def bench_c(before: Path, after: Path) -> list[str]:
    """Instructions per ``mhe_step`` (callgrind) per formulation and real type."""

    def rows(p: Path) -> dict:
        return {(r["formulation"], r["horizon"], r["real"]): r["instructions"]
                for r in _load(p)["rows"]}  # fmt: skip

    b, a = rows(before / "benchc.json"), rows(after / "benchc.json")
    lines = ["formulation | N | real | instructions per step, before → after"]
    for k in sorted(set(b) | set(a)):
        x, y = b.get(k), a.get(k)
        delta = "" if x is None or y is None or x == y else f" ({y - x:+.1f})"
        lines.append(f"{k[0]} | {k[1]} | {k[2]} | {_num(x)} → {_num(y)}{delta}")
    return lines
