"""Outputs of the solver study: the rich table, the JSON file, the PNG plot."""

from __future__ import annotations

import json
import os
import platform
from dataclasses import asdict
from importlib import metadata
from pathlib import Path

from rich.table import Table

from mhe_qp.atomic import atomic_write, write_text
from solvers_compare.harness import CompareResult

__all__ = ["cpu_name", "make_table", "to_json_dict", "write_json", "write_plot"]

_PACKAGES = (
    "numpy",
    "scipy",
    "casadi",
    "osqp",
    "proxsuite",
    "qpsolvers",
    "daqp",
    "piqp",
    "clarabel",
    "quadprog",
    "highspy",
)


def cpu_name() -> str:
    """Model name of this machine's CPU (from /proc/cpuinfo where it exists)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()} ({os.cpu_count()} cores)"
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _versions() -> dict[str, str]:
    v = {"python": platform.python_version()}
    for p in ("mhe-qp", *_PACKAGES):
        try:
            v[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            v[p] = "not installed"
    return v


def to_json_dict(res: CompareResult) -> dict:
    """The JSON document: ``{"meta": {...}, "results": [...]}`` (schema in the README)."""
    cfg = asdict(res.config)
    cfg["motor"] = asdict(res.config.motor)
    cfg["horizons"] = list(res.config.horizons)
    cfg["solvers"] = list(res.config.solvers)
    cfg["formulations"] = list(res.config.formulations)
    cfg.update({"eps_abs": 1e-9, "eps_rel": 0.0, "timer": "time.perf_counter_ns"})
    return {
        "meta": {
            "versions": _versions(),
            "cpu": cpu_name(),
            "settings": cfg,
            "elapsed_s": res.elapsed_s,
            "skipped": res.skipped,
        },
        "results": [r.to_json() for r in res.results],
    }


def write_json(res: CompareResult, path: str | Path) -> None:
    """Write the JSON document atomically (:mod:`mhe_qp.atomic`)."""
    doc = to_json_dict(res)
    write_text(path, json.dumps(doc, indent=2) + "\n")


def _fmt(v: float, digits: int = 1) -> str:
    if v is None or v != v:
        return "-"
    return f"{v:.{digits}f}"


def make_table(res: CompareResult) -> Table:
    """A rich table, one row per (formulation, solver, horizon); ★ marks the fastest correct."""
    t = Table(
        title=(
            f"mhe-qp compare — {res.config.windows} windows at {res.config.rpm:g} rpm, "
            "times in µs (★ fastest correct per horizon, ☆ per formulation)"
        ),
        header_style="bold",
    )
    for col, just in (
        ("N", "right"),
        ("formulation", "left"),
        ("solver", "left"),
        ("ok %", "right"),
        ("median", "right"),
        ("p95", "right"),
        ("max", "right"),
        ("build", "right"),
        ("max dev", "right"),
        ("tol", "right"),
        ("max res", "right"),
        ("", "left"),
    ):
        t.add_column(col, justify=just)
    rows = sorted(res.results, key=lambda r: (r.horizon, r.formulation, r.time_us["median"]))
    last = None
    for r in rows:
        if last is not None and (r.horizon, r.formulation) != last:
            t.add_section()
        last = (r.horizon, r.formulation)
        mark = "★" if r.fastest else ("☆" if r.fastest_in_formulation else "")
        style = None if r.correct else "dim"
        t.add_row(
            str(r.horizon),
            r.formulation,
            r.solver,
            _fmt(100 * r.success_rate, 0),
            _fmt(r.time_us["median"]),
            _fmt(r.time_us["p95"]),
            _fmt(r.time_us["max"]),
            _fmt(r.build_time_us["median"]),
            f"{r.max_deviation:.1e}",
            f"{r.tolerance:.0e}",
            f"{r.max_primal_residual:.1e}",
            mark + (f" {r.note}" if r.note else ""),
            style=style,
        )
    return t


def write_plot(res: CompareResult, path: str | Path) -> None:
    """Median solve time against N, log scale: one panel per formulation, one line per solver.

    A solver keeps its colour in every panel; the line style tells its family (closed form
    solid, active set dashed, interior point dash-dot, first order dotted); one legend for all.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from mhe_qp.solvers import SOLVERS

    forms = list(dict.fromkeys(r.formulation for r in res.results))
    if not forms:
        raise ValueError("nothing to plot: no (formulation, solver) combination ran")
    solvers = sorted({r.solver for r in res.results})
    cmap = plt.get_cmap("tab20")
    markers = "osD^v<>ph*"
    style = {"closed-form": "-", "active-set": "--", "interior-point": "-.", "first-order": ":"}

    def look(name: str) -> dict:
        i = solvers.index(name)
        fam = SOLVERS[name].family if name in SOLVERS else ""
        return {
            "color": cmap(i % 20),
            "marker": markers[(i // 20 + i) % len(markers)],
            "linestyle": style.get(fam, "-"),
            "linewidth": 2.2 if fam == "closed-form" else 1.2,
        }

    ncol = min(3, len(forms))
    nrow = -(-len(forms) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.0 * ncol + 2.6, 4.0 * nrow), squeeze=False)
    for ax, fname in zip(axes.flat, forms, strict=False):
        by_solver: dict[str, list] = {}
        for r in res.results:
            if r.formulation == fname and r.success_rate > 0:
                by_solver.setdefault(r.solver, []).append((r.horizon, r.time_us["median"]))
        for sname, pts in sorted(by_solver.items()):
            pts.sort()
            ax.plot([p[0] for p in pts], [p[1] for p in pts], ms=3.5, **look(sname))
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(fname)
        ax.set_xlabel("horizon N")
        ax.set_ylabel("median solve time (µs)")
        ax.grid(True, which="both", alpha=0.3)
    for ax in list(axes.flat)[len(forms) :]:
        ax.set_visible(False)
    handles = [Line2D([], [], ms=4, label=s, **look(s)) for s in solvers]
    fig.legend(handles=handles, loc="center right", fontsize=7, frameon=False)
    fig.suptitle(
        f"Solve time vs horizon ({res.config.windows} windows, {res.config.rpm:g} rpm); "
        "solid: closed form, dashed: active set, dash-dot: interior point, dotted: first order",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0, 1 - 2.4 / (5.0 * ncol + 2.6), 0.96))
    try:
        atomic_write(path, lambda f: fig.savefig(f, dpi=110, format="png"))
    finally:
        plt.close(fig)
