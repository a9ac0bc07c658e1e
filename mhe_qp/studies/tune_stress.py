"""Stressed copies of the tuning and validation parts: what the drive meets and a log lacks.

A log recorded (or simulated) on one operating point holds no load step, no model error, no
inverter error voltage, no sensor fault. Weights tuned on it alone learn to trust what it has:
the speed-state MHE tuned on a speed-step log raised r 51× and lowered the load-torque noise
14× (trusting the mechanical model), and was 5–11× worse than the defaults on every log with
a load step or current glitches. The stressed copies put the missing conditions into the
score: each part is scored as it is and as each copy below, all in the same role, so the worst
part (the default percentile 100) is the worst over them and a weight that helps the clean
part while it hurts a stressed copy scores worse than the start.

=============  =============================================================================
stress         the copy of the part
=============  =============================================================================
``model``      the estimator's R, L, ψ_f × (1 + 2m, 1 − m, 1 + m) and × (1 − 2m, 1 + m, 1 − m),
               m = :data:`MODEL_MARGIN` (two copies)
``inertia``    the estimator's J × 2 and × 1/2 (two copies): every acceleration then leaves a
               torque the model does not explain, which the load-torque state must follow,
               as after a load step (only for an estimator with a mechanical model)
``glitches``   current spikes of the log's largest |i| on one phase every 20 ms (signs and
               phases seeded) and 3-sample dropouts to 0 A every 50 ms
``voltage``    the logged voltage off by an error voltage of :data:`VOLTAGE_SHARE` of the
               median |u_αβ| against the sign of each phase current (dead time's shape)
``offset``     current-sensor offsets of +2 % (α) and −1.2 % (β) of the largest |i|
=============  =============================================================================

The copies are deterministic (seeded by ``seed`` and the part's position); the stress of the
perturbed data is on the data only (the truth θ, ω is kept).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from mhe_qp.errors import InvalidParameterError

__all__ = [
    "DEFAULT_STRESS",
    "MODEL_MARGIN",
    "STRESSES",
    "VOLTAGE_SHARE",
    "mechanical_model",
    "parse_stress",
    "stress_parts",
]

#: Every stress, in the order the copies are made.
STRESSES = ("model", "inertia", "glitches", "voltage", "offset")
#: The stresses of ``tune``'s default objective.
DEFAULT_STRESS = STRESSES
#: m of the ``model`` stress.
MODEL_MARGIN = 0.05
#: The ``voltage`` stress's error voltage, a share of the median |u_αβ|.
VOLTAGE_SHARE = 0.03
#: Glitches: a spike every ..., a dropout every ... (s), the dropout's length (samples).
_SPIKE_EVERY_S, _DROPOUT_EVERY_S, _DROPOUT_LEN = 0.020, 0.050, 3


def mechanical_model(config) -> bool:
    """Whether ``config``'s estimator models the mechanics (J, a load torque).

    The speed-state MHE with ``nonlinear.load_state``; the EKF and the φ-form MHE have a
    random-walk speed.
    """
    from mhe_qp.estimators.registry import formulation_info

    if config.kind != "mhe":
        return False
    cfg = config.resolved()
    kind = formulation_info(cfg.mhe.formulation).kind
    return kind == "nonlinear" and bool(cfg.nonlinear.load_state)


def parse_stress(text: str | Sequence[str]) -> tuple[str, ...]:
    """``--stress``: comma-separated names of :data:`STRESSES`, ``all`` or ``none``.

    Raises
    ------
    InvalidParameterError
        On a name that is not a stress.
    """
    items = [s.strip() for s in text.split(",")] if isinstance(text, str) else list(text)
    items = [s for s in items if s]
    if items == ["none"]:
        return ()
    if items == ["all"]:
        return STRESSES
    bad = [s for s in items if s not in STRESSES]
    if bad:
        raise InvalidParameterError(
            f"--stress: {bad[0]!r} is not a stress; give a comma-separated list of "
            f"{', '.join(STRESSES)}, or all, or none"
        )
    return tuple(s for s in STRESSES if s in items)


def _glitched(i: np.ndarray, ts: float, rng: np.random.Generator) -> np.ndarray:
    out = i.copy()
    n = out.shape[0]
    amp = float(np.max(np.abs(i))) if n else 0.0
    every = max(1, round(_SPIKE_EVERY_S / ts))
    for k in range(every // 2, n, every):
        out[k, rng.integers(2)] += amp * rng.choice((-1.0, 1.0))
    every = max(1, round(_DROPOUT_EVERY_S / ts))
    for k in range(every // 3, n - _DROPOUT_LEN, every):
        out[k : k + _DROPOUT_LEN] = 0.0
    return out


def _smooth_sign_ab(i: np.ndarray, i0: float) -> np.ndarray:
    """Clarke transform of the smoothed signs i_x/√(i_x² + i0²) of the three phase currents."""
    h = 0.5 * math.sqrt(3.0)
    ph = [i[:, 0], -0.5 * i[:, 0] + h * i[:, 1], -0.5 * i[:, 0] - h * i[:, 1]]
    s = [c / np.sqrt(c * c + i0 * i0) for c in ph]
    return np.column_stack([(2.0 * s[0] - s[1] - s[2]) / 3.0, (s[1] - s[2]) / math.sqrt(3.0)])


def _voltage_error(log) -> np.ndarray:
    u, i = np.asarray(log.u, float), np.asarray(log.i, float)
    v = VOLTAGE_SHARE * float(np.median(np.hypot(u[:, 0], u[:, 1]))) if u.size else 0.0
    i0 = 0.02 * float(np.max(np.abs(i))) if i.size else 1.0
    return u - v * _smooth_sign_ab(i, max(i0, 1e-6))


def _copies(part, kinds: tuple[str, ...], seed: int, mechanical: bool) -> list:
    lg, out = part.log, []
    name = part.name
    if "model" in kinds:
        m = MODEL_MARGIN
        for sc in ((1 + 2 * m, 1 - m, 1 + m), (1 - 2 * m, 1 + m, 1 - m)):
            tag = f"{name} [stress: model R×{sc[0]:g}, L×{sc[1]:g}, ψ_f×{sc[2]:g}]"
            out.append(replace(part, name=tag, model_scale=sc))
    if "inertia" in kinds and mechanical:
        for j in (2.0, 0.5):
            out.append(replace(part, name=f"{name} [stress: J×{j:g}]", inertia_scale=j))
    if "glitches" in kinds:
        i = _glitched(np.asarray(lg.i, float), float(lg.ts), np.random.default_rng(seed))
        out.append(replace(part, name=f"{name} [stress: glitches]", log=replace(lg, i=i)))
    if "voltage" in kinds:
        u = _voltage_error(lg)
        out.append(replace(part, name=f"{name} [stress: error voltage]", log=replace(lg, u=u)))
    if "offset" in kinds:
        i = np.asarray(lg.i, float)
        peak = float(np.max(np.abs(i))) if i.size else 0.0
        i = i + np.array([0.02 * peak, -0.012 * peak])
        out.append(replace(part, name=f"{name} [stress: sensor offset]", log=replace(lg, i=i)))
    return out


def stress_parts(
    parts: Sequence, kinds: Sequence[str], *, seed: int = 0, mechanical: bool = True
) -> list:
    """The parts, each followed by its stressed copies (module docstring), in the same role.

    Parameters
    ----------
    parts : sequence of Part
        From :func:`mhe_qp.studies.tune_parts.make_parts` (a copy of a copy is not made).
    kinds : sequence of str
        Names of :data:`STRESSES` (:func:`parse_stress`).
    seed : int
        Seed of the glitches (part j uses ``seed + j``).
    mechanical : bool
        Whether the estimator has a mechanical model (J): else no ``inertia`` copies.

    Raises
    ------
    InvalidParameterError
        On an unknown stress.
    """
    kinds = parse_stress(list(kinds))
    out = []
    for j, p in enumerate(parts):
        out.append(p)
        out.extend(replace(c, stressed=True) for c in _copies(p, kinds, seed + j, mechanical))
    return out
