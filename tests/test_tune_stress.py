"""The stressed copies and the default robust score: why a tuned file generalises."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.config import EstimatorConfig, apply_overrides
from mhe_qp.logio.logsim import simulate_drive_log
from mhe_qp.logio.readers import LogData
from mhe_qp.studies.tune import Param
from mhe_qp.studies.tune_parts import (
    RobustObjective,
    evaluate_part,
    make_parts,
    narrowed,
    score_parts,
)
from mhe_qp.studies.tune_stress import STRESSES, mechanical_model, parse_stress

#: 500 → 700 → 500 rpm under a constant load, as the battery's speed-step case (no load step)
PROFILE = [(0, 500), (0.12, 500), (0.12, 700), (0.25, 700), (0.25, 500)]


@pytest.fixture(scope="module")
def log() -> LogData:
    d = simulate_drive_log(EstimatorConfig().motor, PROFILE, 0.4, seed=1, theta0=1.0)
    return LogData(d.t, d.u, d.i, d.theta_e, d.omega_e, d.ts, Path("step.csv"))


def _m(rms: float) -> dict:
    return {"theta_rms_deg": rms, "theta_max_deg": 1.0, "lost_angle": False}


def test_each_part_is_followed_by_its_stressed_copies_in_its_role(log):
    parts = make_parts([log], segments=2, stress=STRESSES)
    assert [p.role for p in parts] == ["tuning"] * 8 + ["validation"] * 8
    clean, copies = parts[0], parts[1:8]
    names = [p.name.split("[stress: ")[1] for p in copies]
    assert names[2:] == ["J×2]", "J×0.5]", "glitches]", "error voltage]", "sensor offset]"]
    assert [p.inertia_scale for p in copies[2:4]] == [2.0, 0.5]
    assert copies[0].model_scale == pytest.approx((1.1, 0.95, 1.05))
    for p in copies:  # the truth is never stressed
        np.testing.assert_array_equal(p.log.theta_e, clean.log.theta_e)
    gl, volt, off = (p.log for p in copies[4:])
    changed = np.flatnonzero(np.any(gl.i != clean.log.i, axis=1))
    # 0.2 s: a spike every 20 ms (10), a 3-sample dropout every 50 ms (4): nothing else
    assert changed.size == 10 + 4 * 3
    np.testing.assert_array_equal(volt.i, clean.log.i)
    du = np.hypot(*(volt.u - clean.log.u).T)
    ref = 0.03 * np.median(np.hypot(*clean.log.u.T))
    # V per phase against its current's sign: |Δu_αβ| up to 4/3 V (the six-step vector)
    assert 0.3 * ref < np.median(du) <= 4 / 3 * ref * (1 + 1e-9)
    np.testing.assert_allclose(off.i - clean.log.i, np.broadcast_to(off.i[0] - clean.log.i[0],
                                                                     off.i.shape))  # fmt: skip
    again = make_parts([log], segments=2, stress=STRESSES)
    np.testing.assert_array_equal(again[5].log.i, gl.i)  # seeded
    no_j = make_parts([log], segments=2, stress=STRESSES, mechanical=False)
    assert len(no_j) == 12 and all(p.inertia_scale == 1.0 for p in no_j)


def test_parse_stress_names_and_refusal():
    assert parse_stress("all") == STRESSES and parse_stress("none") == ()
    assert parse_stress("offset, model") == ("model", "offset")  # in STRESSES' order
    with pytest.raises(InvalidParameterError, match="'noise' is not a stress"):
        parse_stress("model,noise")
    assert mechanical_model(EstimatorConfig()) and not mechanical_model(EstimatorConfig(kind="ekf"))


def test_default_score_pays_the_median_but_not_a_part_made_worse():
    """The median part's ln(J/J0), plus 10× the worst's excess over ln 1.03: a result better
    on most parts and 10 % worse on one (a stressed copy) scores above the start (0)."""
    obj = RobustObjective()
    starts = [1.0] * 5
    better = [_m(0.9), _m(0.9), _m(0.95), _m(1.02), _m(0.97)]
    assert score_parts(better, starts, obj) == pytest.approx(math.log(0.95))
    one_worse = [_m(0.8), _m(0.8), _m(0.8), _m(0.8), _m(1.1)]
    expected = math.log(0.8) + 10 * (math.log(1.1) - math.log(1.03))
    assert score_parts(one_worse, starts, obj) == pytest.approx(expected) and expected > 0
    assert score_parts([_m(1.0)] * 5, starts, obj) == 0.0  # the start


def test_ranges_are_narrowed_to_the_span_around_the_start():
    space = [Param("q", 1e-6, 1.0, start=1e-3), Param("c", choices=("a", "b"), start="a")]
    q, c = narrowed(space, 10.0)
    assert (q.low, q.high) == pytest.approx((1e-4, 1e-2)) and c == space[1]
    assert narrowed(space, None) == space


def test_the_inertia_copy_runs_the_estimator_with_j_scaled(log, monkeypatch):
    seen = []

    def fake_build(config, **kw):
        seen.append(config.motor.J)
        raise InvalidParameterError("stop here")

    monkeypatch.setattr("mhe_qp.estimators.factory.build_estimator", fake_build)
    part = make_parts([log], segments=2, stress=("inertia",))[1]
    m = evaluate_part(EstimatorConfig(), part, 0.1)
    assert seen == [pytest.approx(2.0 * EstimatorConfig().motor.J)] and m["lost_angle"]


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_the_weights_that_failed_on_load_steps_score_worse_than_the_start(log, tmp_path,
                                                                          monkeypatch):  # fmt: skip
    """The speed MHE tuned on a speed-step log drew r up 51× and the load-torque noise down
    14×: better on the clean part, 5–11× worse on unseen logs with a load step. The clean
    part alone scores it better than the start; with the stressed copies (J off: a torque the
    model does not explain, as after a load step; glitches) it scores far worse."""
    monkeypatch.setenv("MHE_QP_CACHE", str(tmp_path / "cache"))
    start = apply_overrides(EstimatorConfig(), {"backend": "c"}).resolved()
    failed = apply_overrides(start, {"nonlinear.r_var": 0.514, "nonlinear.q_load": 7.16e-5})
    obj = RobustObjective()
    for stress, better in (((), True), (STRESSES, False)):
        parts = [p for p in make_parts([log], segments=2, stress=stress) if p.role == "tuning"]
        j0 = [obj.base.value(evaluate_part(start, p, 0.1)) for p in parts]
        s = score_parts([evaluate_part(failed, p, 0.1) for p in parts], j0, obj)
        assert (s < 0) == better, (stress, s)
    worst = max(
        obj.base.value(evaluate_part(failed, p, 0.1)) / j
        for p, j in zip(parts, j0, strict=True)
        if "J×" in p.name
    )
    assert worst > 5.0  # the inertia copies show the load-step failure


@pytest.mark.parametrize(
    ("flag", "message"),
    [(["--stress", "noise"], "--stress: 'noise' is not a stress"), (["--span", "1"], "--span")],
)
def test_cli_refuses_a_bad_stress_or_span_in_one_line(flag, message, tmp_path, capsys):
    from mhe_qp.cli import main
    from mhe_qp.logio.logsim import write_log_csv

    d = simulate_drive_log(EstimatorConfig().motor, 500, 0.4, seed=2, theta0=1.0)
    src, out = write_log_csv(tmp_path / "log.csv", d), tmp_path / "t.toml"
    with pytest.raises(SystemExit) as exc:
        main(["tune", "-i", str(src), "-o", str(out), "--estimator", "ekf", "--trials", "1", *flag])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and message in err and err.count("\n") == 1 and not out.exists()
