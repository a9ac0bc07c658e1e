"""Wall time of ``mhe-qp tune`` (the default objective) on a 1 s log, C backend.

    python -m scenarios.benchmarks.tune_speed [--trials 50] [--jobs 2] [--repeats 1]

The log: :func:`mhe_qp.logio.logsim.simulate_drive_log`, the default motor, 500 → 1000 rpm at
0.5 s, 1 s at 10 kHz (seed 1), cut into 4 segments (2 tune, 2 validate), each with its
stressed copies (``mhe-qp tune``'s default, :mod:`mhe_qp.studies.tune_stress`: 8 parts per
segment for the speed-state MHE). The estimator: the
default speed-state MHE on the C backend, its run-time weights build (``runtime_weights``:
Q and r set at run time, so the study compiles one library, not one per trial). The C cache
is cleared before each repeat (a fresh ``MHE_QP_CACHE`` folder), so each repeat pays that
compile. Printed: the wall time of each repeat and their median (s), with the trial count
and the target (≤ 120 s on 2 cores), and the machine's load average at the start and end.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from mhe_qp.estimators.config import EstimatorConfig, apply_overrides
from mhe_qp.logio.logsim import simulate_drive_log
from mhe_qp.logio.readers import LogData
from mhe_qp.studies.tune_parts import make_parts, tune_parts
from mhe_qp.studies.tune_stress import DEFAULT_STRESS, mechanical_model


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(description="Wall time of tune on a 1 s log (C backend).")
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=1)
    a = ap.parse_args(argv)
    d = simulate_drive_log(
        EstimatorConfig().motor, [(0.0, 500.0), (0.5, 500.0), (0.55, 1000.0)], 1.0, seed=1
    )
    log = LogData(d.t, d.u, d.i, d.theta_e, d.omega_e, d.ts, Path("speed_step_1s.csv"))
    start = apply_overrides(EstimatorConfig(), {"backend": "c"})
    parts = make_parts([log], segments=4, stress=DEFAULT_STRESS, mechanical=mechanical_model(start))
    times = []
    print(f"load average at the start: {os.getloadavg()[0]:.2f} ({os.cpu_count()} CPUs)")
    for r in range(a.repeats):
        with tempfile.TemporaryDirectory() as cache:
            os.environ["MHE_QP_CACHE"] = cache
            t0 = time.perf_counter()
            res = tune_parts(start, parts, trials=a.trials, seed=0, jobs=a.jobs)
            times.append(time.perf_counter() - t0)
        pruned = sum(t["state"] == "pruned" for t in res.trials)
        print(
            f"repeat {r + 1}: {times[-1]:.1f} s for {len(res.trials)} trials ({pruned} pruned), "
            f"--jobs {a.jobs}; validation score {res.scores['validation'][1]:.4f}"
        )
    print(f"median {statistics.median(times):.1f} s (target <= 120 s on 2 cores)")
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
