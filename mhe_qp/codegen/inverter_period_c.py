"""Generated C of the per-period inverter model (:mod:`mhe_qp.model.inverter_period`).

:func:`inverter_c` writes ``<prefix>_inverter.h`` and ``<prefix>_inverter.c`` from a
commissioned inverter file (its ``period_*`` keys, the sensors' zero ``i_offset`` and the PWM
period): one call per sample, ``<prefix>_inverter_apply``, turns the duties of the period just
ended, V_dc and the sampled αβ currents into the voltage the motor received and the currents
without the sensors' offsets — what the drive-log reader does to a log
(:class:`mhe_qp.logio.period_voltage.PeriodVoltage` on duties); ``<prefix>_inverter_apply3``
takes three sensors' phase currents and removes each one's zero and relative gain
(``i_offset``, ``i_gain``) as the reader does with a log of i_a, i_b, i_c. The firmware calls
one of them before the estimator's step. C99, no allocation, libm's ``fabs`` alone; ``float``
or ``double``; equal to the Python model to rounding (``tests/test_inverter_period_c.py``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mhe_qp.codegen.floatlit import float_literals
from mhe_qp.codegen.package_out import template_environment
from mhe_qp.errors import InvalidParameterError
from mhe_qp.logio.atomic import write_text
from mhe_qp.logio.phases import clarke
from mhe_qp.model.inverter import InverterParams
from mhe_qp.version import VERSION

__all__ = ["inverter_c", "write_inverter_c"]


def _lit(x: float) -> str:
    """A C double literal that round-trips ``x``."""
    return repr(float(x)) if np.isfinite(x) else "0.0"


def inverter_c(
    inverter: InverterParams, prefix: str, *, ts: float, reals: str = "double"
) -> dict[str, str]:
    """File name → text of the generated per-period model.

    Parameters
    ----------
    inverter : InverterParams
        With the per-period model (``period_*``; written by ``mhe-qp identify inverter fit
        --motor``).
    prefix : str
        C identifier prefix (the estimator package's).
    ts : float
        Sample time = PWM period (s), used when the file's ``t_pwm`` is ``"auto"``.
    reals : {"double", "float"}
        Arithmetic.

    Raises
    ------
    InvalidParameterError
        When the file has no per-period model, or on an unknown ``reals``.
    """
    model = inverter.period_model
    if model is None:
        raise InvalidParameterError(
            "the inverter file has no per-period model (period_* keys): commission it with "
            "mhe-qp identify inverter fit --motor"
        )
    if reals not in ("double", "float"):
        raise InvalidParameterError(f"reals must be double or float, got {reals!r}")
    t_pwm = inverter.resolved_t_pwm(ts)
    off = inverter.i_offset or (0.0, 0.0, 0.0)
    off_a, off_b = (float(v[0]) for v in clarke(*(np.full(1, float(x)) for x in off)))
    subs = {
        "prefix": prefix,
        "version": VERSION,
        "real": reals,
        "guard": f"{prefix.upper()}_INVERTER_H",
        "td": _lit(model.dead_time),
        "c_node": _lit(model.c_node),
        "v0": _lit(model.v0_fwd),
        "r": _lit(model.r_fwd),
        "inv_l": _lit(1.0 / float(inverter.period_inductance)),
        "ts": _lit(t_pwm),
        "inv_ts": _lit(1.0 / t_pwm),
        "d_min": _lit(model.t_min / t_pwm),
        "off_a": _lit(off_a),
        "off_b": _lit(off_b),
        "zero": [_lit(x) for x in off],
        "inv_gain": [_lit(1.0 / g) for g in (inverter.i_gain or (1.0, 1.0, 1.0))],
    }
    env = template_environment()
    out = {}
    for name in ("h", "c"):
        text = env.get_template(f"inverter_period.{name}.j2").render(**subs)
        out[f"{prefix}_inverter.{name}"] = float_literals(text) if reals == "float" else text
    return out


def write_inverter_c(
    out: str | Path, inverter: InverterParams, prefix: str, *, ts: float, reals: str = "double"
) -> list[Path]:
    """Write :func:`inverter_c`'s files into the folder ``out``; the paths written."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, text in inverter_c(inverter, prefix, ts=ts, reals=reals).items():
        path = folder / name
        write_text(path, text)
        paths.append(path)
    return paths
