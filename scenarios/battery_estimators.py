"""The battery's estimators: the EKF tuned on the nominal cases and the MHE variants against it.

See :mod:`mhe_qp.scenarios.battery`; that module re-exports every public name here.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence

import numpy as np
from mhe_qp.scenarios.battery_cases import Case, Log, metrics, run_estimator

from mhe_qp.estimators.config import EstimatorConfig, apply_overrides
from mhe_qp.estimators.factory import build_estimator
from mhe_qp.estimators.salient_factory import motor_for

__all__ = [
    "DEFAULT_MHE",
    "EKF",
    "EKF_GATED",
    "EKF_MIRROR",
    "GATE",
    "Q_I_GRID",
    "Q_OMEGA_GRID",
    "Q_THETA_GRID",
    "build_estimator_for",
    "ekf_config",
    "ekf_grid",
    "estimator_configs",
    "for_case",
    "geomean",
    "run_config",
    "swap_theta_omega",
    "tune_ekf",
]

#: Innovation gate of the gated estimators (Mahalanobis distance; 3·10⁻⁴ false rejections).
GATE = 4.0
#: EKF tuning grid, diag over [i_α, i_β, ω, θ] (A², A², (rad/s)², rad²).
Q_I_GRID = (3e-4, 0.003, 0.03, 0.3)
Q_OMEGA_GRID = (5.0, 50.0, 500.0, 5000.0)
Q_THETA_GRID = (1e-8, 1e-6, 1e-4)


def swap_theta_omega(v: Sequence[float]) -> list[float]:
    """[i_α, i_β, a, b] → [i_α, i_β, b, a]: the EKF's [.., ω, θ] order ↔ the MHE's [.., θ, ω]."""
    return [v[0], v[1], v[3], v[2]]


def ekf_config(q_diag: Sequence[float], **over) -> EstimatorConfig:
    """The EKF with ``q_diag`` and the default MHE's P₀ (so both start equally unsure)."""
    p0 = swap_theta_omega(EstimatorConfig().nonlinear.p0_diag)
    return apply_overrides(
        EstimatorConfig(),
        {"kind": "ekf", "ekf.q_diag": list(q_diag), "ekf.p0_diag": p0, **over},
        source="battery",
    )


def build_estimator_for(cfg: EstimatorConfig, ts: float):
    """The estimator of ``cfg``: an MHE in its generated C when a C compiler is there.

    The C is checked against the Python reference by the tests and is 100× faster; without a
    compiler (or for options only Python has) the Python estimator; the EKF in Python.
    """
    from mhe_qp.errors import EstimatorBackendError, InvalidParameterError

    if cfg.kind == "mhe":
        try:
            return build_estimator(cfg, "c", ts=ts)
        except (EstimatorBackendError, InvalidParameterError):
            pass
    return build_estimator(cfg, ts=ts)


def run_config(cfg: EstimatorConfig, case: Case, log: Log) -> dict:
    """:func:`metrics` of ``cfg`` on the case's log, the mean step time (µs) and the θ̂ trace."""
    cfg = for_case(cfg, case)
    th, w, us = run_estimator(build_estimator_for(cfg, log.ts), log)
    return {**metrics(th, w, log, case.events), "us_per_step": us, "_trace": th}


def for_case(cfg: EstimatorConfig, case: Case) -> EstimatorConfig:
    """The configuration with the case's estimator model (the true motor or the wrong one)."""
    model = case.model or case.config.motor
    # a salient case: the mean-inductance surface motor for an estimator with no salient form
    return cfg.model_copy(update={"motor": motor_for(cfg, model)})


def ekf_grid(quick: bool) -> list[tuple[float, float, float, float]]:
    """The EKF grid as q_diag tuples ([i_α, i_β, ω, θ]); ``quick``: 2 points."""
    grid = list(itertools.product(Q_I_GRID, Q_OMEGA_GRID, Q_THETA_GRID))
    if quick:
        grid = [g for g in grid if g[2] == 1e-8 and g[0] in (3e-4, 0.003) and g[1] == 5.0]
    return [(g[0], g[0], g[1], g[2]) for g in grid]


def tune_ekf(
    logs: Sequence[tuple[Case, Log]], quick: bool = False, map_fn: Callable = map
) -> tuple[tuple[float, float, float, float], list[dict]]:
    """Best EKF q_diag of the grid (geometric mean of θ rms over the nominal cases of ``logs``).

    Returns the chosen q_diag and every grid point's score (sorted, best first); ``map_fn``
    (e.g. a process pool's ``map``) evaluates the grid points.
    """
    pairs = [(c, lg) for c, lg in logs if c.nominal]
    qs = ekf_grid(quick)
    scores = list(map_fn(_score, [(q, pairs) for q in qs]))
    table = sorted(
        ({"q_diag": list(q), "geomean_theta_rms": s} for q, s in zip(qs, scores, strict=True)),
        key=lambda s: s["geomean_theta_rms"],
    )
    return tuple(table[0]["q_diag"]), table


def _score(args) -> float:
    q, pairs = args
    return geomean([run_config(ekf_config(q), c, lg)["theta_rms"] for c, lg in pairs])


def geomean(values: Sequence[float]) -> float:
    """The geometric mean of positive ``values`` (the battery's score over cases)."""
    from scipy.stats import gmean

    return float(gmean(np.asarray(values, dtype=float)))


#: The default MHE's name in the battery (the estimator the targets are about).
DEFAULT_MHE = "speed MHE N=2 (default)"
#: The tuned EKF's name, and the gated one's.
EKF = "EKF (tuned)"
EKF_GATED = f"EKF (tuned, gate {GATE:g})"
#: The gated EKF with the default MHE's mirror start (the speed-state MHE at N = 0 on the EKF's
#: model and Q, whose step is exactly an EKF's): what the two starts alone buy.
EKF_MIRROR = f"EKF (tuned, gate {GATE:g}, mirror start)"


def estimator_configs(ekf_q: Sequence[float]) -> dict[str, EstimatorConfig]:
    """The battery's estimators by name (``ekf_q``: the tuned EKF's q_diag).

    The default MHE (:class:`~mhe_qp.estimators.config.EstimatorConfig` as shipped) at N = 2 and
    10; the
    same model at N = 1, where the real-time iteration with the filtering prior is exactly an
    EKF on the default MHE's model (the window's share of the gain against the model's); the
    speed-state MHE on the EKF's own model and Q (the window alone); without the ψ_f state;
    with a ψ_f prior of 10 % (``nonlinear.p0_psi = 1e-4``, for a flux known only roughly); the
    paper's φ-form MHE with its two angle outputs; and the gated EKF with the mirror start
    (:data:`EKF_MIRROR`, the speed-state MHE at N = 0 on the EKF's model, gate and start).
    """
    base = EstimatorConfig()
    q = list(ekf_q)
    ekf_model = {
        "nonlinear.q_diag": swap_theta_omega(q),
        "nonlinear.r_var": base.ekf.r_var,
        "nonlinear.flux_state": False,
        "nonlinear.load_state": False,
        "nonlinear.gate": 0.0,
    }

    def mhe(**over) -> EstimatorConfig:
        return apply_overrides(base, over, source="battery")

    phi = {"mhe.formulation": "condensed", "mhe.horizon": 2}
    return {
        EKF: ekf_config(q),
        EKF_GATED: ekf_config(q, **{"ekf.gate": GATE}),
        EKF_MIRROR: mhe(**{**ekf_model, "nonlinear.gate": GATE, "mhe.horizon": 0}),
        "paper MHE N=2, PLL angle": mhe(**phi, **{"pll.angle_output": "pll"}),
        "paper MHE N=2, type-3 angle": mhe(
            **phi, **{"pll.angle_output": "type3", "pll.sign_band": 5.0}
        ),
        "speed MHE N=2, EKF model": mhe(**ekf_model),
        "speed MHE N=2, no ψ_f": mhe(**{"nonlinear.flux_state": False}),
        "speed MHE N=2, ψ_f prior 10 %": mhe(**{"nonlinear.p0_psi": 1e-4}),
        DEFAULT_MHE: mhe(),
        "speed MHE N=1, default model (= its EKF)": mhe(**{"mhe.horizon": 1}),
        "speed MHE N=10, default model": mhe(**{"mhe.horizon": 10}),
    }
