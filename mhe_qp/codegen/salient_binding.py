"""The generated active-flux EKF, compiled at run time (cached) and loaded by ctypes.

:func:`make_salient_c_estimator` generates the package of
:func:`~mhe_qp.codegen.salient_ekf.generate_salient_c`, compiles it into the cache of
:mod:`mhe_qp.codegen.build` (keyed by the options, the generator's source and templates, the
compiler and its flags) and returns a :class:`~mhe_qp.codegen.binding.CEstimator`: ``reset``,
``step``, ``run``, ``trust`` and ``run_trust`` as for the other generated packages.
"""

from __future__ import annotations

import json
from pathlib import Path

from mhe_qp.codegen.binding import DEFAULT_CFLAGS, CEstimator
from mhe_qp.codegen.build import cached_build
from mhe_qp.codegen.package_out import options_key
from mhe_qp.codegen.salient_ekf import (
    SalientEkfOptions,
    generate_salient_c,
    salient_generation_meta,
)
from mhe_qp.model.motor import MotorParams

__all__ = ["build_salient_library", "make_salient_c_estimator"]


def build_salient_library(
    motor: MotorParams,
    ts: float,
    *,
    options: SalientEkfOptions | None = None,
    prefix: str = "mhe",
    float32: bool = False,
    cflags: tuple[str, ...] = DEFAULT_CFLAGS,
    cache: Path | None = None,
    i_max: float | None = None,
    u_max: float | None = None,
) -> tuple[Path, dict]:
    """Generate and compile (or find in the cache) the shared library of the active-flux EKF.

    Returns
    -------
    library : Path
    meta : dict
        Generation metadata (``<prefix>_meta.json``).

    Raises
    ------
    CompileError
        If there is no compiler or it fails.
    """
    opts = {
        "options": options,
        "prefix": prefix,
        "float32": float32,
        "i_max": i_max,
        "u_max": u_max,
    }
    meta = salient_generation_meta(motor, ts, **opts)

    def populate(src: Path) -> tuple[str, ...]:
        return generate_salient_c(motor, ts, src, overwrite=True, **opts).sources

    entry = cached_build(
        f"{prefix}-salient",
        options_key(meta),
        populate,
        cflags=tuple(cflags),
        library=f"lib{prefix}.so",
        keep=(f"{prefix}_meta.json",),
        cache=Path(cache) if cache is not None else None,
    )
    return entry.library, json.loads((entry.path / f"{prefix}_meta.json").read_text())


def make_salient_c_estimator(
    motor: MotorParams,
    ts: float,
    *,
    options: SalientEkfOptions | None = None,
    float32: bool = False,
    prefix: str = "mhe",
    cflags: tuple[str, ...] = DEFAULT_CFLAGS,
    cache: str | Path | None = None,
    i_max: float | None = None,
    u_max: float | None = None,
) -> CEstimator:
    """The C active-flux EKF of ``motor`` at ``ts`` (s), compiled or loaded from the cache.

    Parameters are those of :func:`~mhe_qp.codegen.salient_ekf.generate_salient_c`, plus
    ``cflags`` (must include ``-fPIC``) and ``cache`` (the cache root).

    Raises
    ------
    CompileError
        If there is no compiler or it fails.
    InvalidParameterError
        On a bad option.
    """
    lib, meta = build_salient_library(
        motor,
        ts,
        options=options,
        prefix=prefix,
        float32=float32,
        cflags=cflags,
        cache=Path(cache) if cache is not None else None,
        i_max=i_max,
        u_max=u_max,
    )
    return CEstimator(lib, prefix, float32, meta)
