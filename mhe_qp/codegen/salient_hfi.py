"""Generate the high-frequency injection of a salient PMSM as C99: generator and tracker.

:func:`generate_hfi_c` writes ``<prefix>.h/.c`` (templates ``salient_hfi.{h,c}.j2``), a
``Makefile`` and ``<prefix>_meta.json``: the square-wave injection generator and the current
loop's feedback of :class:`mhe_qp.estimators.hfi.SquareWaveInjection`
(``<prefix>_injection``, ``<prefix>_feedback``) and the tracking loop of
:class:`mhe_qp.estimators.hfi.HfiTracker` behind the API of :mod:`mhe_qp.codegen.abi`
(``_init``, ``_restart``, ``_step``, ``_run``, ``_state_size``), in the Python's order of
operations. C99, no malloc, libm only. The one difference from the Python: |Δu| is C's
``hypot`` where the Python calls ``math.hypot`` (CPython's own), which may round the last bit
differently; it only decides a sample whose |Δu| equals ``min_step`` to the last bit.
"""

from __future__ import annotations

import math
from pathlib import Path

from mhe_qp.codegen import abi
from mhe_qp.codegen.arguments import omega_max
from mhe_qp.codegen.c_names import check_prefix
from mhe_qp.codegen.c_text import c_double_literal
from mhe_qp.codegen.generator import GeneratedCode
from mhe_qp.codegen.package_out import check_output_dir, options_key
from mhe_qp.codegen.salient_ekf import write_salient_package
from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.hfi import HfiTracker
from mhe_qp.model.motor import MotorParams
from mhe_qp.version import VERSION

__all__ = ["generate_hfi_c", "hfi_generation_meta"]


def hfi_generation_meta(
    motor: MotorParams,
    ts: float,
    *,
    v_h: float = 20.0,
    bandwidth_hz: float = 40.0,
    min_step: float = 2.0,
    prefix: str = "hfi",
    float32: bool = False,
) -> dict:
    """The options that determine the generated code (JSON-serialisable).

    Raises
    ------
    InvalidParameterError
        For a surface motor, a non-positive bandwidth, V_h or sample time, or a bad prefix.
    """
    if not (math.isfinite(ts) and ts > 0 and math.isfinite(v_h) and v_h > 0):
        raise InvalidParameterError(f"ts (s) and v_h (V) must be positive, got {ts!r}, {v_h!r}")
    tracker = HfiTracker(motor, ts, bandwidth_hz=bandwidth_hz, min_step=min_step)
    return {
        "formulation": "hfi",
        "horizon": 0,
        "ts": float(ts),
        "prefix": check_prefix(prefix),
        "float32": bool(float32),
        "Ld": motor.Ld,
        "Lq": motor.Lq,
        "v_h": float(v_h),
        "bandwidth_hz": float(bandwidth_hz),
        "min_step": float(min_step),
        "sigma": tracker.sigma,
        "kp": tracker.kp,
        "ki": tracker.ki,
        "omega_max": omega_max(motor),
        "trust": False,
        "mhe_qp_version": VERSION,
    }


def generate_hfi_c(
    motor: MotorParams,
    ts: float,
    out_dir: str | Path,
    *,
    v_h: float = 20.0,
    bandwidth_hz: float = 40.0,
    min_step: float = 2.0,
    prefix: str = "hfi",
    float32: bool = False,
    overwrite: bool = False,
    command: str | None = None,
) -> GeneratedCode:
    """Write the C injection generator and tracking loop for ``motor`` into ``out_dir``.

    Parameters
    ----------
    motor : MotorParams
        A salient motor (L_d ≠ L_q).
    ts : float
        Sample time T_s (s).
    out_dir : str or Path
        Destination (created; empty or absent unless ``overwrite``).
    v_h : float
        Injection amplitude V_h (V).
    bandwidth_hz, min_step : float
        As :class:`~mhe_qp.estimators.hfi.HfiTracker` (Hz, V).
    prefix : str
        C prefix.
    float32 : bool
        Single precision.
    overwrite : bool
        Replace a package an earlier codegen wrote in ``out_dir``.
    command : str, optional
        The command line for the header.

    Returns
    -------
    GeneratedCode

    Raises
    ------
    InvalidParameterError
        As :func:`hfi_generation_meta`.
    OutputExistsError
        If ``out_dir`` must not be written.
    """
    meta = hfi_generation_meta(
        motor, ts, v_h=v_h, bandwidth_hz=bandwidth_hz, min_step=min_step, prefix=prefix,
        float32=float32,
    )  # fmt: skip
    out = Path(out_dir)
    check_output_dir(out, overwrite=overwrite)
    lit = c_double_literal
    subs = {
        "prefix": prefix,
        "PREFIX": prefix.upper(),
        "version": VERSION,
        "key": options_key(meta),
        "command": command or "mhe_qp.codegen.salient_hfi.generate_hfi_c(...)",
        "real": "float" if float32 else "double",
        "f": "f" if float32 else "",
        "v_h": repr(meta["v_h"]),
        "bandwidth_hz": repr(meta["bandwidth_hz"]),
        "min_step": repr(meta["min_step"]),
        "Ld": repr(motor.Ld),
        "Lq": repr(motor.Lq),
        "ts": repr(meta["ts"]),
        "ts_lit": lit(meta["ts"]),
        "v_h_lit": lit(meta["v_h"]),
        "sigma_lit": lit(meta["sigma"]),
        "kp_lit": lit(meta["kp"]),
        "ki_lit": lit(meta["ki"]),
        "min_step_lit": lit(meta["min_step"]),
        "two_pi_lit": lit(2.0 * math.pi),
        "pi_lit": lit(math.pi),
        "omega_max_lit": lit(meta["omega_max"]),
        "functions": [abi.prototype(fn, prefix) for fn in abi.FUNCTIONS],
    }
    files = {
        f"{prefix}.h": "salient_hfi.h.j2",
        f"{prefix}.c": "salient_hfi.c.j2",
        "Makefile": "salient_Makefile.j2",
    }
    full = write_salient_package(out, prefix, files, subs, {**meta, "solver": "hfi"}, float32)
    return GeneratedCode(out, prefix, tuple(full["files"]), (f"{prefix}.c",), "hfi", full)
