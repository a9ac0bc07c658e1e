"""The battery's picture: one small panel per case, every estimator's θ error on one scale.

Each panel is one case of the battery. Its rows are the estimators, in the same order in every
panel and coloured by family (EKF, φ-form MHE of the paper, speed-state MHE, peer observers; an
estimator file added with ``--config`` takes its configuration's family). A bar is the θ rms
after the first 0.1 s and a tick the θ max, in electrical degrees on a log scale shared by every
panel (0.001° to 180°: the bound, a sub-0.1° estimate and a lost angle on one axis). A star
marks the case's best estimator (the one its table prints in bold); the dashed line is the
case's Cramér–Rao bound on θ rms; the shaded band is θ max ≥
:data:`~mhe_qp.scenarios.battery_report.LOCK_UP_DEG`, a lost angle.
"""

from __future__ import annotations

import math

__all__ = ["FAMILIES", "battery_figure", "family"]

#: Estimator families and their colours (matplotlib's tab10: distinct in print and for the
#: common colour-vision deficiencies).
FAMILIES: dict[str, str] = {
    "EKF": "#1f77b4",
    "φ-form MHE (paper)": "#ff7f0e",
    "speed-state MHE": "#2ca02c",
    "peer observer": "#7f7f7f",
    "other": "#9467bd",
}
_PHI, _SPEED = "φ-form MHE (paper)", "speed-state MHE"

#: The shared θ axis (electrical degrees).
_X_LIM = (0.001, 180.0)
#: Columns of the grid of panels.
_COLS = 4


def family(name: str, result: dict) -> str:
    """The family of estimator ``name`` in a battery ``result`` (a key of :data:`FAMILIES`).

    The peers are the observers of other authors; the estimators the battery defines are named
    after their family; any other (a file added with ``--config``, the salient set's) is of the
    family its configuration in ``result["configs"]`` describes, else ``other``.
    """
    if name in result.get("peers", {}):
        return "peer observer"
    for prefix, fam in (("EKF", "EKF"), ("paper MHE", _PHI), ("speed MHE", _SPEED)):
        if name.startswith(prefix):
            return fam
    cfg = result.get("configs", {}).get(name)
    if not isinstance(cfg, dict):
        return "other"
    if cfg.get("kind") == "ekf":
        return "EKF"
    return _SPEED if (cfg.get("mhe") or {}).get("formulation") == "nonlinear" else _PHI


def _value(m: dict | None, key: str) -> float:
    v = None if m is None else m.get(key)
    return math.nan if v is None else float(v)


def _panel(ax, case: dict, names: list[str], colours: list[str], lock_up: float) -> None:
    """One case: a bar (θ rms) and a tick (θ max) per estimator, the best starred."""
    ys = range(len(names))
    rms = [_value(case["estimators"].get(n), "theta_rms") for n in names]
    top = [_value(case["estimators"].get(n), "theta_max") for n in names]
    left = _X_LIM[0]
    widths = [max(v, left) - left if math.isfinite(v) else 0.0 for v in rms]
    ax.barh(ys, widths, left=left, height=0.7, color=colours, zorder=2)
    ax.scatter(top, ys, marker="|", s=60, color="k", linewidths=1.0, zorder=3)
    ax.axvspan(lock_up, _X_LIM[1], color="#d62728", alpha=0.08, zorder=0)
    bound = (case.get("bound") or {}).get("theta_rms")
    if bound:
        ax.axvline(bound, color="k", lw=0.8, ls="--", zorder=1)
    best = case.get("best")
    if best in names:
        i = names.index(best)
        x = min(max(rms[i], left), _X_LIM[1])
        ax.scatter([x], [i], marker="*", s=140, color="gold", edgecolors="k", zorder=4, gid="best")
    ax.set_xscale("log")
    ax.set_xlim(*_X_LIM)
    ax.set_ylim(len(names) - 0.5, -0.5)
    ax.set_title(case["name"], fontsize=9)
    ax.grid(True, axis="x", which="major", lw=0.4)
    ax.tick_params(labelsize=7)


def battery_figure(result: dict):
    """The battery's figure: one panel per case (module docstring); a matplotlib Figure.

    Parameters
    ----------
    result : dict
        A battery result (:func:`~mhe_qp.scenarios.battery.battery`, or its JSON read back):
        ``estimators``, ``cases`` with per-estimator ``theta_rms`` and ``theta_max``
        (electrical degrees), ``best`` and ``bound``; ``peers``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch
    from mhe_qp.scenarios.battery_cases import CONVERGENCE_S
    from mhe_qp.scenarios.battery_report import LOCK_UP_DEG

    names = list(result["estimators"])
    fams = [family(n, result) for n in names]
    colours = [FAMILIES[f] for f in fams]
    cases = result["cases"]
    rows = max(1, math.ceil(len(cases) / _COLS))
    cols = min(_COLS, max(1, len(cases)))
    height = 1.0 + rows * (0.75 + 0.17 * len(names))
    fig, axes = plt.subplots(
        rows,
        cols,
        figsize=(4.0 + 3.4 * cols, height),
        sharex=True,
        sharey=True,
        squeeze=False,
        layout="constrained",
    )
    for ax, case in zip(axes.ravel(), cases, strict=False):
        _panel(ax, case, names, colours, LOCK_UP_DEG)
    for ax in axes.ravel()[len(cases) :]:
        ax.axis("off")
    for ax in axes[:, 0]:
        ax.set_yticks(range(len(names)), names, fontsize=7)
        for label, colour in zip(ax.get_yticklabels(), colours, strict=True):
            label.set_color(colour)
    for ax in axes.ravel()[: len(cases)]:
        ax.tick_params(axis="x", labelbottom=True)  # every panel readable on its own
    skip = result.get("convergence_s", CONVERGENCE_S)
    for ax in axes[-1, :]:
        ax.set_xlabel(f"θ error after {skip:g} s (electrical °)", fontsize=8)
    used = [f for f in FAMILIES if f in fams]
    handles = [Patch(color=FAMILIES[f], label=f) for f in used]
    handles += [
        plt.Line2D([], [], marker="|", ls="", color="k", markersize=9, label="θ max"),
        plt.Line2D([], [], marker="*", ls="", color="gold", mec="k", markersize=11, label="best"),
        plt.Line2D([], [], ls="--", color="k", lw=0.8, label="Cramér–Rao bound (θ rms)"),
        Patch(color="#d62728", alpha=0.15, label=f"θ max ≥ {LOCK_UP_DEG:g}°: angle lost"),
    ]
    fig.legend(
        handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8, frameon=False
    )
    seeds = result.get("seeds")
    fig.suptitle(
        "Estimator battery: θ rms (bar) and θ max (tick) per case"
        + (f", noise seeds {', '.join(map(str, seeds))}" if seeds else ""),
        fontsize=11,
    )
    return fig
