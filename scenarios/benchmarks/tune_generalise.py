"""Tuned on one battery log, evaluated on all the others: does the tuning generalise.

    python -m scenarios.benchmarks.tune_generalise [--tune-case "500→700→500 rpm"]
        [--trials 50] [--jobs 2] [--estimators mhe,ekf] [--prior 0.005] [--quick]
        [--stress all] [--model-margin 0] [--percentile 50] [--worse-weight 10]
        [--span 10] [--revert-tol 0.005] [--attribute 0]

For each estimator (the default speed-state MHE on the C backend where a compiler is there,
and the default EKF), the generalising tuning of :mod:`mhe_qp.studies.tune_parts` runs on the
battery's log of ``--tune-case`` (seed 1 of the battery's drive), cut into two segments (the
first tunes, the second validates), each with its stressed copies (``--stress``, as
``mhe-qp tune``'s default: all), with :class:`~mhe_qp.studies.tune_parts.RobustObjective`'s
defaults (the median part, the worse-part term, lost-angle share, prior λ = ``--prior``,
seed 0). If the result is worse than the defaults on the validation segment,
``mhe-qp tune`` refuses to write it and the user keeps the defaults: both are printed. Then
the defaults and the tuned configuration run on every other case of the battery (the case's
own estimator model and T_s, 0.5 s logs from θ0 = 0, ω0 = 0), and the table prints θ rms
after 0.1 s (electrical °) for both and their ratio; last, the largest and the median ratio
over the unseen logs. Target: largest ratio ≤ 1.05, median < 1.

The objective's options default to ``mhe-qp tune``'s; ``--stress none --percentile 100
--worse-weight 0 --span 0 --revert-tol 0.02`` is the earlier default (the worst clean part,
the whole ranges). ``--attribute K``: for the K unseen logs with the largest ratio, each tuned
weight that moved, alone (the others at the defaults) and all but it (it at its default):
which weight makes the loss.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from mhe_qp.scenarios import battery as bat

from mhe_qp.estimators.config import EstimatorConfig, apply_overrides
from mhe_qp.logio.readers import LogData
from mhe_qp.studies.tune import config_of, evaluate, search_space
from mhe_qp.studies.tune_parts import RobustObjective, make_parts, tune_parts
from mhe_qp.studies.tune_stress import mechanical_model, parse_stress


def _logdata(case: bat.Case) -> LogData:
    lg = bat.make_log(case)
    n = lg.i.shape[0]
    t = np.arange(n) * lg.ts
    return LogData(t, lg.u, lg.i, lg.theta_e, lg.omega_e, lg.ts, Path(case.name))


def _start(kind: str) -> EstimatorConfig:
    if kind == "ekf":
        return EstimatorConfig(kind="ekf")
    from mhe_qp.codegen.build import find_compiler

    try:
        find_compiler()
        backend = "c"
    except Exception:  # no compiler: the Python backend (slow)
        backend = "python"
    return apply_overrides(EstimatorConfig(), {"backend": backend})


def run(
    kind: str,
    tune_case: str,
    trials: int,
    jobs: int,
    quick: bool,
    prior: float,
    margin: float = 0.0,
    stress: str = "all",
    objective: RobustObjective | None = None,
) -> dict:
    """Tune ``kind`` on ``tune_case``; θ rms of defaults and tuned on every other case."""
    cases = {c.name: bat.with_seed(c, 1) for c in bat.cases(quick=quick)}
    if tune_case not in cases:
        raise SystemExit(f"unknown case {tune_case!r}; one of: {', '.join(cases)}")
    start = bat.for_case(_start(kind), cases[tune_case])
    log = _logdata(cases[tune_case])
    parts = make_parts(
        [log],
        segments=2,
        model_margin=margin,
        stress=parse_stress(stress),
        mechanical=mechanical_model(start),
    )
    res = tune_parts(
        start,
        parts,
        trials=trials,
        seed=0,
        objective=objective or RobustObjective(prior=prior),
        jobs=jobs,
    )
    rows = []
    for name, case in cases.items():
        if name == tune_case:
            continue
        lg = _logdata(case)
        a = evaluate(bat.for_case(start, case), lg)["theta_rms_deg"]
        b = evaluate(bat.for_case(res.config, case), lg)["theta_rms_deg"]
        rows.append((name, a, b))
    return {"result": res, "rows": rows, "start": start, "cases": cases}


def _attribute(out: dict, k: int) -> None:
    """Per moved weight: the ratio with it alone and with all but it, on the k worst logs."""
    res, start, cases = out["result"], out["start"], out["cases"]
    space = {p.name: p.start for p in search_space(start.resolved())}
    moved = [n for n, v in res.params.items() if v != space.get(n)]
    worst = sorted(out["rows"], key=lambda r: -(r[2] / r[1]))[:k]
    for name, a, b in worst:
        case = cases[name]
        lg = _logdata(case)
        print(f"  {name}: tuned {b / a:.3f}")
        for n in moved:
            alone = config_of(start, {**space, n: res.params[n]})
            but = config_of(start, {**res.params, n: space[n]})
            r1 = evaluate(bat.for_case(alone, case), lg)["theta_rms_deg"] / a
            r2 = evaluate(bat.for_case(but, case), lg)["theta_rms_deg"] / a
            what = f"{n} {space[n]:.3g} -> {res.params[n]:.3g}"
            print(f"    {what}: alone {r1:.3f}, all but it {r2:.3f}")


def _print(kind: str, out: dict) -> None:
    res = out["result"]
    (t0, t1), (v0, v1) = res.scores["tuning"], res.scores["validation"]
    refused = res.worse_on_validation
    print(f"\n== {kind}: tuned on {res.parts[0].name.rsplit(' [', 1)[0]} ==")
    print(f"score tuning {t0:.4f} -> {t1:.4f}; validation {v0:.4f} -> {v1:.4f}", end="")
    print("  (worse on validation: tune refuses to write it)" if refused else "")
    print("best " + ", ".join(f"{k}={v:.3g}" for k, v in sorted(res.params.items())))
    print(f"{'unseen log':<36} {'default θ rms °':>16} {'tuned θ rms °':>14} {'ratio':>7}")
    ratios = []
    for name, a, b in out["rows"]:
        r = b / a if a > 0 and math.isfinite(a) and math.isfinite(b) else math.inf
        ratios.append(r)
        print(f"{name:<36} {a:16.4f} {b:14.4f} {r:7.3f}")
    rr = np.array(ratios)
    print(f"largest ratio {rr.max():.3f} (target <= 1.05), median {np.median(rr):.3f} (target < 1)")
    if refused:
        print("as written by mhe-qp tune: nothing (the defaults stay): ratio 1.000 on every log")


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tune-case", default="500→700→500 rpm")
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--estimators", default="mhe,ekf")
    ap.add_argument("--prior", type=float, default=0.005, help="λ of the prior")
    ap.add_argument("--model-margin", type=float, default=0.0, help="m of make_parts")
    ap.add_argument("--quick", action="store_true", help="the battery's quick (shorter) logs")
    ap.add_argument("--stress", default="all", help="stressed copies (all, none, or a list)")
    d = RobustObjective()
    ap.add_argument("--percentile", type=float, default=d.percentile)
    ap.add_argument("--worse-weight", type=float, default=d.worse_weight)
    ap.add_argument("--span", type=float, default=d.span, help="0: the whole ranges")
    ap.add_argument("--revert-tol", type=float, default=d.revert_tol)
    ap.add_argument("--attribute", type=int, default=0, help="weights' share on K worst logs")
    a = ap.parse_args(argv)
    obj = RobustObjective(
        prior=a.prior,
        percentile=a.percentile,
        worse_weight=a.worse_weight,
        span=a.span or None,
        revert_tol=a.revert_tol,
    )
    for kind in a.estimators.split(","):
        out = run(kind, a.tune_case, a.trials, a.jobs, a.quick, a.prior, a.model_margin, a.stress,
                  obj)  # fmt: skip
        _print(kind, out)
        if a.attribute:
            _attribute(out, a.attribute)


if __name__ == "__main__":
    main()
