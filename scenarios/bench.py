"""Real-time factor of the closed-loop drive per estimator backend.

``python -m mhe_qp.scenarios.bench [--seconds 1.0]`` simulates the fig7 operating point (1000 rpm,
0.3 N·m, PI current control, V/f start-up) for each configuration below and prints the wall
time per simulated second (the real-time factor) and the median estimator step time.
"""

from __future__ import annotations

import argparse
import time

from mhe_qp.scenarios.runner import EstimatorSpec, build_estimator

from mhe_qp.drive.sim import DriveConfig, simulate_drive
from mhe_qp.errors import MheQpError

__all__ = ["CASES", "main"]

#: the paper's φ-form MHE (its PLL and weights), as the timings were taken
_MHE = {
    "mhe.formulation": "condensed",
    "mhe.horizon": 2,
    "pll.speed_bandwidth_hz": 80.0,
    "mhe.weights": {"eta_phi": 1e-3},
}
_MHE_C = {**_MHE, "backend": "c"}
_EKF = EstimatorSpec.of("ekf", {"kind": "ekf"})

#: (label, closing spec, shadow specs)
CASES = [
    ("true angle, no estimator", None, []),
    ("EKF closing", _EKF, []),
    ("MHE N=2 python closing", EstimatorSpec.of("mhe", _MHE), []),
    ("MHE N=2 C closing", EstimatorSpec.of("mhe", _MHE_C), []),
    ("MHE N=2 C closing + EKF shadow", EstimatorSpec.of("mhe", _MHE_C), [_EKF]),
    (
        "MHE N=10 C closing + EKF shadow",
        EstimatorSpec.of("mhe", {**_MHE_C, "mhe.horizon": 10, "mhe.weights": {"eta_phi": 1e-2}}),
        [_EKF],
    ),
    ("MHE N=2 python closing + EKF shadow", EstimatorSpec.of("mhe", _MHE), [_EKF]),
]


def main(argv: list[str] | None = None) -> None:
    """Print the real-time factor of each case."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=1.0, help="simulated time per case (s)")
    args = ap.parse_args(argv)
    cfg = DriveConfig(
        duration=args.seconds, speed_profile=((0.0, 1000.0),), load_profile=((0.0, 0.3),)
    )
    print(f"{'case':40s} {'RTF':>7s} {'wall (s)':>9s}  median step (µs)")
    for label, closing, shadows in CASES:
        specs = ([closing] if closing else []) + shadows
        try:
            ests = {s.name: build_estimator(s, cfg.controller_model, cfg.ts) for s in specs}
        except MheQpError as exc:
            print(f"{label:40s} unavailable: {exc}")
            continue
        t0 = time.perf_counter()
        r = simulate_drive(cfg, ests, closing.name if closing else "true")
        wall = time.perf_counter() - t0
        steps = ", ".join(
            f"{n} {sorted(e.step_ns)[len(e.step_ns) // 2] / 1e3:.1f}"
            for n, e in r.estimates.items()
        )
        print(f"{label:40s} {wall / args.seconds:7.3f} {wall:9.3f}  {steps}")


if __name__ == "__main__":
    main()
