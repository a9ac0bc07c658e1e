"""The Optuna study of :func:`mhe_qp.studies.tune_parts.tune_parts`, and its study file.

A stored study (``--storage sqlite:///tune.db``) records a hash of its inputs (the start
configuration, every part's samples and role, the objective, the seed); a study of other
inputs under the same name is refused, as for the single-log tuning. The study file (JSON,
``--study-out``) holds the parts with the start's and the best's figures, every trial, and
both roles' scores; ``mhe-qp report`` plots it (kind ``mhe-qp tune``).
"""

from __future__ import annotations

import hashlib
import math
from typing import Any

import numpy as np

from mhe_qp.errors import InvalidParameterError
from mhe_qp.studies.tune import create_study

__all__ = ["STUDY_KIND", "inputs_hash", "open_study", "study_document"]

#: The ``kind`` of a study file.
STUDY_KIND = "mhe-qp tune"


def inputs_hash(start, parts, objective, seed: int) -> str:
    """A hash of everything the trials depend on."""
    h = hashlib.sha256()
    h.update(start.model_dump_json().encode())
    for p in parts:
        h.update(f"{p.role}{p.model_scale}".encode())
        if p.inertia_scale != 1.0:  # (a study without the inertia stress keeps its hash)
            h.update(f"J×{p.inertia_scale!r}".encode())
        lg = p.log
        for x in (lg.u, lg.i, lg.theta_e, lg.omega_e):
            h.update(np.ascontiguousarray(x, dtype=float).tobytes())
        h.update(repr(float(lg.ts)).encode())
    h.update(repr((objective, seed)).encode())
    return h.hexdigest()[:16]


def open_study(start, parts, objective, seed: int, storage: str | None, name: str | None):
    """(study, name): a seeded TPE study with the threshold pruner, new or resumed.

    Raises
    ------
    InvalidParameterError
        On a storage that cannot be opened, or a stored study of other inputs.
    """
    import optuna

    inputs = inputs_hash(start, parts, objective, seed)
    name = name or f"mhe-qp-tune-parts-{start.kind}-{inputs[:12]}"
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=seed)
    pruner = optuna.pruners.ThresholdPruner(upper=math.log(objective.prune_ratio))
    study = create_study(name, storage, sampler, pruner)
    made_for = study.user_attrs.get("mhe_qp_inputs")
    if made_for is not None and made_for != inputs:
        raise InvalidParameterError(
            f"--storage {storage}: study {name!r} was made for another log, parts, start "
            "configuration or objective; give another --study-name (or leave it out)"
        )
    if made_for is None:
        study.set_user_attr("mhe_qp_inputs", inputs)
    return study, name


def _clean(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return _clean(v.item())
    return v


def study_document(result, objective, *, seed: int, estimator: str, written: bool) -> dict:
    """The study file's content (JSON-ready; NaN and ∞ as null)."""
    rows = []
    for p, m0, m1 in zip(result.parts, result.start_metrics, result.best_metrics, strict=True):
        rows.append(
            {
                "name": p.name,
                "role": p.role,
                "start": {**m0, "objective": objective.base.value(m0)},
                "tuned": {**m1, "objective": objective.base.value(m1)},
            }
        )
    doc = {
        "kind": STUDY_KIND,
        "estimator": estimator,
        "objective": objective.describe(),
        "seed": seed,
        "study_name": result.study_name,
        "params": result.params,
        "scores": {k: {"start": a, "tuned": b} for k, (a, b) in result.scores.items()},
        "worse_on_validation": result.worse_on_validation,
        "written": written,
        "parts": rows,
        "trials": result.trials,
    }
    return _clean(doc)
