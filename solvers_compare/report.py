"""Outputs of the solver study: the rich table, the JSON file, the PNG plot."""

from __future__ import annotations

import json
import os
import platform
from dataclasses import asdict
from importlib import metadata
from pathlib import Path

from mhe_qp.solvers_compare.harness import CompareResult
from rich.table import Table

from mhe_qp.logio.atomic import atomic_write, write_text

__all__ = [
    "cpu_name",
    "fastest_correct",
    "make_summary_tables",
    "make_table",
    "never_correct",
    "to_json_dict",
    "write_json",
    "write_plot",
]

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
    """The JSON document: ``{"meta": {...}, "results": [...]}`` (schema: docs/commands.md)."""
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


def write_json(res: CompareResult, path: str | Path, *, extra: dict | None = None) -> None:
    """Write the JSON document atomically (:mod:`mhe_qp.logio.atomic`), ``extra`` entries added."""
    doc = {**to_json_dict(res), **(extra or {})}
    write_text(path, json.dumps(doc, indent=2) + "\n")


def _fmt(v: float, digits: int = 1) -> str:
    if v is None or v != v:
        return "-"
    return f"{v:.{digits}f}"


def _table(title: str, columns: tuple[tuple[str, str], ...]) -> Table:
    """An empty rich table with a bold header: ``columns`` are (heading, justification)."""
    t = Table(title=title, header_style="bold")
    for col, just in columns:
        t.add_column(col, justify=just)
    return t


def make_table(res: CompareResult) -> Table:
    """A rich table, one row per (formulation, solver, horizon); ★ marks the fastest correct."""
    t = _table(
        (
            f"mhe-qp compare — {res.config.windows} windows at {res.config.rpm:g} rpm, "
            "times in µs (★ fastest correct per horizon, ☆ per formulation)"
        ),
        (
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
        ),
    )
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


def _rec(r) -> dict:
    """A result as its JSON record (a :class:`ComboResult` or an already loaded dict)."""
    return r if isinstance(r, dict) else r.to_json()


def fastest_correct(results) -> list[dict]:
    """Per (formulation, horizon): the fastest correct solver, its time and its margin.

    Parameters
    ----------
    results : iterable of ComboResult or JSON records (``compare --json``'s ``results``)

    Returns
    -------
    list of dict
        ``formulation, horizon, solver, median_us`` (None when no solver is correct there),
        ``next_solver, next_median_us, margin`` (next / fastest median; None when alone),
        ``correct`` (how many solvers are correct), ``ran`` (how many ran); ordered by
        formulation, then horizon.
    """
    recs = [_rec(r) for r in results]
    groups: dict[tuple[str, int], list[dict]] = {}
    for r in recs:
        groups.setdefault((r["formulation"], r["horizon"]), []).append(r)
    out = []
    for (form, n), rs in sorted(groups.items()):
        ok = sorted(
            (r for r in rs if r["correct"] and r["time_us"]["median"] is not None),
            key=lambda r: r["time_us"]["median"],
        )
        row = {"formulation": form, "horizon": n, "ran": len(rs), "correct": len(ok)}
        row.update(solver=None, median_us=None, next_solver=None, next_median_us=None)
        row["margin"] = None
        if ok:
            row.update(solver=ok[0]["solver"], median_us=ok[0]["time_us"]["median"])
        if len(ok) > 1:
            row.update(next_solver=ok[1]["solver"], next_median_us=ok[1]["time_us"]["median"])
            row["margin"] = ok[1]["time_us"]["median"] / ok[0]["time_us"]["median"]
        out.append(row)
    return out


def _why(r: dict) -> str:
    if r.get("note", "").startswith("raised"):
        return r["note"]
    if r["success_rate"] < 1.0:
        why = f"solved {100 * r['success_rate']:.0f} % of windows"
    else:
        dev = r.get("max_deviation")
        why = (
            f"deviation {dev:.1e} > tolerance {r['tolerance']:.0e}"
            if dev is not None
            else "non-finite solution"
        )
    return why + (f" ({r['note']})" if r.get("note") else "")


def never_correct(results) -> list[dict]:
    """Solvers correct in no (formulation, horizon) they ran, with why (the worst case).

    Returns
    -------
    list of dict
        ``solver, ran`` (combinations), ``why`` (the reasons, most frequent first).
    """
    recs = [_rec(r) for r in results]
    by: dict[str, list[dict]] = {}
    for r in recs:
        by.setdefault(r["solver"], []).append(r)
    out = []
    for solver, rs in sorted(by.items()):
        if any(r["correct"] for r in rs):
            continue
        reasons: dict[str, int] = {}
        for r in rs:
            w = _why(r)
            key = w.split(" (")[0] if not w.startswith("raised") else w
            if key.startswith("solved"):
                key = "fails on some windows"
            elif key.startswith("deviation"):
                key = "deviates beyond the tolerance"
            reasons[key] = reasons.get(key, 0) + 1
        worst = min(rs, key=lambda r: (r["success_rate"], -(r.get("max_deviation") or 1e300)))
        why = "; ".join(
            f"{k} ({v}/{len(rs)})" for k, v in sorted(reasons.items(), key=lambda kv: -kv[1])
        )
        out.append(
            {
                "solver": solver,
                "ran": len(rs),
                "why": f"{why}; worst: N={worst['horizon']} {worst['formulation']}: {_why(worst)}",
            }
        )
    return out


def make_summary_tables(res: CompareResult) -> list[Table]:
    """The study's summary: fastest correct solver per (formulation, N), never-correct solvers."""
    t = _table(
        (
            f"mhe-qp compare — fastest correct solver per formulation and horizon "
            f"({res.config.windows} windows at {res.config.rpm:g} rpm; times in µs; "
            "★ fastest correct at N over all formulations; --all for every combination)"
        ),
        (
            ("formulation", "left"),
            ("N", "right"),
            ("fastest correct", "left"),
            ("median µs", "right"),
            ("next", "left"),
            ("next µs", "right"),
            ("margin", "right"),
            ("correct/ran", "right"),
        ),
    )
    last = None
    star = {(r.formulation, r.horizon, r.solver) for r in res.results if r.fastest}
    for row in fastest_correct(res.results):
        if last is not None and row["formulation"] != last:
            t.add_section()
        last = row["formulation"]
        mark = " ★" if (row["formulation"], row["horizon"], row["solver"]) in star else ""
        t.add_row(
            row["formulation"],
            str(row["horizon"]),
            (row["solver"] + mark) if row["solver"] else "[red]none correct[/red]",
            _fmt(row["median_us"]) if row["median_us"] is not None else "-",
            row["next_solver"] or "-",
            _fmt(row["next_median_us"]) if row["next_median_us"] is not None else "-",
            f"{row['margin']:.2f}×" if row["margin"] is not None else "only one",
            f"{row['correct']}/{row['ran']}",
        )
    tables = [t]
    bad = never_correct(res.results)
    if bad:
        nt = _table(
            "solvers never correct anywhere they ran",
            (("solver", "left"), ("ran", "right"), ("why", "left")),
        )
        for b in bad:
            nt.add_row(b["solver"], str(b["ran"]), b["why"])
        tables.append(nt)
    return tables


#: One colour per solver family (the plot's legend).
FAMILY_COLOURS = {
    "closed-form": "#1b7837",
    "active-set": "#2166ac",
    "interior-point": "#b2182b",
    "first-order": "#e08214",
}


def write_plot(res: CompareResult, path: str | Path) -> None:
    """Median solve time against N: one panel per formulation, one colour per solver family.

    Only combinations that are correct on every window are drawn. In each panel the fastest
    solver of each family is a thick line named at its end, the others of that family thin
    lines of the same colour; a star marks the fastest correct solver at each N. Axes: horizon
    N (the values run) and µs on log scales.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from mhe_qp.solvers import SOLVERS

    forms = list(dict.fromkeys(r.formulation for r in res.results))
    if not forms:
        raise ValueError("nothing to plot: no (formulation, solver) combination ran")
    horizons = sorted({r.horizon for r in res.results})
    ncol = min(4, len(forms))
    nrow = -(-len(forms) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 3.1 * nrow), squeeze=False)
    for ax, fname in zip(axes.flat, forms, strict=False):
        _plot_formulation(ax, [r for r in res.results if r.formulation == fname], SOLVERS)
        ax.set_title(fname, fontsize=10)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(horizons, [str(n) for n in horizons])
        ax.set_xlim(horizons[0] / 1.25, horizons[-1] * 3.0)  # room for the names at the right
        ax.minorticks_off()
        ax.set_xlabel("horizon N", fontsize=8)
        ax.set_ylabel("median solve time (µs)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, which="major", alpha=0.3)
    for ax in list(axes.flat)[len(forms) :]:
        ax.set_visible(False)
    handles = [Line2D([], [], color=c, lw=2, label=f) for f, c in FAMILY_COLOURS.items()]
    handles.append(Line2D([], [], color="k", marker="*", ls="", ms=9, label="fastest at N"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.suptitle(
        f"Solve time against the horizon, correct solvers only ({res.config.windows} windows, "
        f"{res.config.rpm:g} rpm)",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.05, 1, 0.95))
    try:
        atomic_write(path, lambda f: fig.savefig(f, dpi=110, format="png"))
    finally:
        plt.close(fig)


def _plot_formulation(ax, results: list, solvers: dict) -> None:
    """One panel of :func:`write_plot`: the correct solvers of one formulation."""
    lines: dict[str, list[tuple[int, float]]] = {}
    for r in results:
        if r.correct and r.time_us.get("median") is not None:
            lines.setdefault(r.solver, []).append((r.horizon, r.time_us["median"]))
    by_family: dict[str, list[str]] = {}
    for name in lines:
        fam = solvers[name].family if name in solvers else "first-order"
        by_family.setdefault(fam if fam in FAMILY_COLOURS else "first-order", []).append(name)
    for fam, names in by_family.items():
        colour = FAMILY_COLOURS[fam]
        best = min(names, key=lambda n: sum(t for _, t in lines[n]) / len(lines[n]))
        for name in names:
            pts = sorted(lines[name])
            xs, ys = [p[0] for p in pts], [p[1] for p in pts]
            if name == best:
                ax.plot(xs, ys, color=colour, lw=2.2, marker="o", ms=3)
                ax.annotate(name, (xs[-1], ys[-1]), xytext=(3, 0), textcoords="offset points",
                            fontsize=6.5, color=colour, va="center")  # fmt: skip
            else:
                ax.plot(xs, ys, color=colour, lw=0.7, alpha=0.35)
    fastest: dict[int, tuple[float, str]] = {}
    for name, pts in lines.items():
        for n, t in pts:
            if n not in fastest or t < fastest[n][0]:
                fastest[n] = (t, name)
    if fastest:
        ax.plot(list(fastest), [v[0] for v in fastest.values()], "k*", ms=8, zorder=5)
    ran = len({r.solver for r in results})
    ax.text(0.02, 0.97, f"{len(lines)}/{ran} solvers correct", transform=ax.transAxes,
            fontsize=6.5, va="top", color="0.35")  # fmt: skip
