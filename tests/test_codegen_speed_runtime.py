"""The speed-state MHE's C with its weights set at run time (``runtime_weights``, for tune)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.config import EstimatorConfig, apply_overrides
from mhe_qp.estimators.factory import build_estimator
from mhe_qp.logio.logsim import simulate_drive_log

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")

#: Weights far from the defaults (every tuned one moved), for the second library call.
MOVED = {
    "nonlinear.q_diag": [1e-3, 2e-3, 1e-7, 0.5],
    "nonlinear.r_var": 0.05,
    "nonlinear.q_load": 1e-5,
    "nonlinear.q_psi": 1e-10,
}


@pytest.fixture(scope="module")
def drive():
    """0.3 s: 500 rpm, a step to 1000 rpm at 0.15 s (the default motor, seed 1)."""
    d = simulate_drive_log(
        EstimatorConfig().motor, [(0.0, 500.0), (0.15, 500.0), (0.2, 1000.0)], 0.3, seed=1
    )
    u_prev = np.vstack([np.zeros((1, 2)), d.u[:-1]])
    return d, u_prev


@pytest.mark.parametrize("f32", [False, True], ids=["double", "float"])
def test_runtime_weights_give_the_constants_results_bit_for_bit(f32, drive, tmp_path, monkeypatch):
    """Default config (ψ_f, T_L, gate, ψ_f hold, mirror start, start-up model): θ̂, ω̂, the
    status and the trust signal of the run-time build equal the compiled-in build's, for the
    defaults and for moved weights, and both weight sets load one library."""
    monkeypatch.setenv("MHE_QP_CACHE", str(tmp_path / "cache"))
    d, u_prev = drive
    libs = set()
    for over in ({}, MOVED):
        cfg = apply_overrides(EstimatorConfig(), {"backend": "c", "mhe.float32": f32, **over})
        const = build_estimator(cfg, ts=d.ts)
        rt = build_estimator(cfg, ts=d.ts, runtime_weights=True)
        libs.add(rt.library)
        assert rt.library != const.library
        for got, want in zip(rt.run_trust(d.i, u_prev), const.run_trust(d.i, u_prev), strict=True):
            np.testing.assert_array_equal(got, want)
        assert rt.meta["q_diag"] == const.meta["q_diag"]
        assert rt.meta["trust"]["omega_low"] == const.meta["trust"]["omega_low"]
    assert len(libs) == 1  # one build for both weight sets


def test_set_weights_refuses_bad_values_and_a_constants_build(drive, tmp_path, monkeypatch):
    monkeypatch.setenv("MHE_QP_CACHE", str(tmp_path / "cache"))
    d, _ = drive
    cfg = apply_overrides(EstimatorConfig(), {"backend": "c"})
    rt = build_estimator(cfg, ts=d.ts, runtime_weights=True)
    q = list(rt.meta["q_diag"])
    for bad_q, r, w in ((q[:-1], 0.01, 1.0), ([*q[:-1], 0.0], 0.01, 1.0), (q, float("nan"), 1.0),
                        (q, 0.01, -1.0)):  # fmt: skip
        with pytest.raises(InvalidParameterError):
            rt.set_weights(bad_q, r, w)
    assert rt.meta["q_diag"] == q  # nothing set
    with pytest.raises(InvalidParameterError, match="compiled into"):
        build_estimator(cfg, ts=d.ts).set_weights(q, 0.01, 1.0)
