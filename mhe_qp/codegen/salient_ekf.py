"""Generate the active-flux EKF of a salient PMSM (L_d ≠ L_q) as C99 (issue 26).

What is generated, from a :class:`~mhe_qp.model.motor.MotorParams` and the EKF's options
(:class:`~mhe_qp.estimators.ekf_salient.EkfSalient` and the four starts of
:class:`~mhe_qp.estimators.multistart.MultiStart`, as
:func:`mhe_qp.estimators.salient_factory.build_salient` builds them):

``<prefix>.h/.c``
    The EKF written out (templates ``salient_ekf.h.j2``, ``salient_ekf.c.j2``) in the order of
    the Python's operations: the RK4 step of the active-flux model, its Jacobian (exact, in
    forward mode, or by forward differences, whose current columns reuse the nominal angles'
    cos and sin: the angle does not depend on the currents), the update, the starts and the
    choice among them. The API is
    :mod:`mhe_qp.codegen.abi`'s plus ``<prefix>_trust`` and ``<prefix>_run_trust``, so
    :class:`mhe_qp.codegen.binding.CEstimator` loads it as it loads the other packages.
``Makefile``, ``README.md``, ``<prefix>_meta.json``

No CasADi, no malloc, libm only. The double build computes the model, its Jacobian and the
update as the Python does (glibc's libm on both sides): the estimates are equal bit for bit.
With forward differences the float build takes a step of √ε_float relative (the double's 1e-6
is below float resolution) and divides by the step the float state actually took.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path

from mhe_qp.codegen import abi
from mhe_qp.codegen.arguments import omega_max, sample_limits
from mhe_qp.codegen.c_names import check_prefix
from mhe_qp.codegen.c_text import c_double_literal
from mhe_qp.codegen.floatlit import float_literals
from mhe_qp.codegen.generator import GeneratedCode
from mhe_qp.codegen.package_out import (
    _swap_in,
    check_output_dir,
    options_key,
    template_environment,
)
from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.ekf_salient import SALIENT_Q_DIAG
from mhe_qp.model.motor import MotorParams
from mhe_qp.version import VERSION

__all__ = [
    "FLOAT_FD_REL",
    "SalientEkfOptions",
    "generate_salient_c",
    "salient_generation_meta",
    "write_salient_package",
]

#: Forward-difference step of the float build, relative: √ε of IEEE single.
FLOAT_FD_REL = math.sqrt(2.0**-23)
#: The Python's (EkfSalient._jacobian): relative step and the floor of each state's scale.
_FD_REL = 1e-6
_FD_SCALE = (1.0, 1.0, 100.0, 1.0)


class SalientEkfOptions:
    """The active-flux EKF's options as the generated C takes them.

    Parameters
    ----------
    q_diag, r_var, p0_diag, substeps
        As :class:`~mhe_qp.estimators.ekf_salient.EkfSalient` (A², (rad/s)², rad²).
    n_starts : int
        Copies started 2π/n apart (>= 2), as :class:`~mhe_qp.estimators.multistart.MultiStart`.
    samples, skip : int
        The choice after ``samples`` samples, the first ``skip`` left out of the sums; None:
        the factory's, 50 ms and 10 ms of samples.
    jacobian : {"difference", "forward"}
        As :class:`~mhe_qp.estimators.ekf_salient.EkfSalient`.

    Raises
    ------
    InvalidParameterError
        On covariances that are not positive, substeps < 1, n_starts < 2, skip >= samples or
        an unknown ``jacobian``.
    """

    def __init__(
        self,
        *,
        q_diag: Sequence[float] = SALIENT_Q_DIAG,
        r_var: float = 0.01,
        p0_diag: Sequence[float] = (0.1, 0.1, 200.0, 10.0),
        substeps: int = 1,
        n_starts: int = 4,
        samples: int | None = None,
        skip: int | None = None,
        jacobian: str = "forward",
    ) -> None:
        for name, v in (("q_diag", q_diag), ("p0_diag", p0_diag)):
            if len(v) != 4 or not all(math.isfinite(x) and x > 0 for x in v):
                raise InvalidParameterError(f"{name} must be 4 positive numbers, got {v!r}")
        if not (math.isfinite(r_var) and r_var > 0 and int(substeps) >= 1 and n_starts >= 2):
            raise InvalidParameterError(
                f"need r_var > 0 (A²), substeps >= 1 and n_starts >= 2, got {r_var}, "
                f"{substeps}, {n_starts}"
            )
        self.q_diag = tuple(float(x) for x in q_diag)
        self.p0_diag = tuple(float(x) for x in p0_diag)
        self.r_var, self.substeps, self.n_starts = float(r_var), int(substeps), int(n_starts)
        self.samples, self.skip = samples, skip
        if jacobian not in ("difference", "forward"):
            raise InvalidParameterError(
                f"jacobian must be 'difference' or 'forward', got {jacobian!r}"
            )
        self.jacobian = jacobian

    def choice(self, ts: float) -> tuple[int, int]:
        """(samples, skip) at the sample time ``ts`` (s), as the factory sets them."""
        samples = max(2, round(0.05 / ts)) if self.samples is None else int(self.samples)
        skip = max(1, round(0.01 / ts)) if self.skip is None else int(self.skip)
        if not (samples >= 1 and 0 <= skip < samples):
            raise InvalidParameterError(
                f"need 0 <= skip < samples, got samples={samples}, skip={skip}"
            )
        return samples, skip

    def as_dict(self, ts: float) -> dict:
        """The options with the choice resolved at ``ts`` (JSON-serialisable)."""
        samples, skip = self.choice(ts)
        return {
            "q_diag": list(self.q_diag),
            "r_var": self.r_var,
            "p0_diag": list(self.p0_diag),
            "substeps": self.substeps,
            "n_starts": self.n_starts,
            "samples": samples,
            "skip": skip,
            "jacobian": self.jacobian,
        }


def salient_generation_meta(
    motor: MotorParams,
    ts: float,
    *,
    options: SalientEkfOptions | None = None,
    prefix: str = "mhe",
    float32: bool = False,
    i_max: float | None = None,
    u_max: float | None = None,
) -> dict:
    """The options that determine the generated code (JSON-serialisable, the cache key's).

    Raises
    ------
    InvalidParameterError
        On a bad prefix, sample time or limit.
    """
    if not (math.isfinite(ts) and ts > 0):
        raise InvalidParameterError(f"ts must be a positive number of seconds, got {ts!r}")
    opts = options or SalientEkfOptions()
    limits = sample_limits(motor, i_max, u_max)
    return {
        "formulation": "ekf-salient",
        "horizon": 0,
        "ts": float(ts),
        "motor": {f.name: getattr(motor, f.name) for f in fields(motor)},
        "prefix": check_prefix(prefix),
        "float32": bool(float32),
        **opts.as_dict(ts),
        "fd_rel": FLOAT_FD_REL if float32 else _FD_REL,
        **limits,
        "trust": True,
        "mhe_qp_version": VERSION,
    }


def _lits(values: Sequence[float]) -> list[str]:
    return [c_double_literal(v) for v in values]


def _subs(meta: dict, motor: MotorParams, command: str | None) -> dict:
    """The template values of one package."""
    ts, sub = meta["ts"], meta["substeps"]
    h = ts / sub
    n = meta["n_starts"]
    prefix = meta["prefix"]
    return {
        "prefix": prefix,
        "PREFIX": prefix.upper(),
        "version": VERSION,
        "key": options_key(meta),
        "command": command or f"mhe-qp codegen --motor <motor.toml> --ts {ts!r} --kind ekf",
        "real": "float" if meta["float32"] else "double",
        "f": "f" if meta["float32"] else "",
        "float32": meta["float32"],
        "substeps": sub,
        "jacobian": meta["jacobian"],
        "jacobian_text": (
            "the exact derivative of that step (forward mode)"
            if meta["jacobian"] == "forward"
            else f"the Jacobian by forward differences (relative step {meta['fd_rel']:.3g})"
        ),
        "n_starts": n,
        "samples": meta["samples"],
        "skip": meta["skip"],
        "fd_rel": f"{meta['fd_rel']:.3g}",
        "q_text": ", ".join(repr(q) for q in meta["q_diag"]),
        "p0_text": ", ".join(repr(p) for p in meta["p0_diag"]),
        "r_var": repr(meta["r_var"]),
        "R": repr(motor.R),
        "Ld": repr(motor.Ld),
        "Lq": repr(motor.Lq),
        "psi_f": repr(motor.psi_f),
        "pole_pairs": str(motor.pole_pairs),
        "ts": repr(ts),
        "ts_lit": c_double_literal(ts),
        "R_lit": c_double_literal(motor.R),
        "Ld_lit": c_double_literal(motor.Ld),
        "Lq_lit": c_double_literal(motor.Lq),
        "dL_lit": c_double_literal(motor.Ld - motor.Lq),
        "psi_lit": c_double_literal(motor.psi_f),
        "h_lit": c_double_literal(h),
        "hh_lit": c_double_literal(0.5 * h),
        "h6_lit": c_double_literal(h / 6.0),
        "r_lit": c_double_literal(meta["r_var"]),
        "fd_lit": c_double_literal(meta["fd_rel"]),
        "two_pi_lit": c_double_literal(2.0 * math.pi),
        "pi_lit": c_double_literal(math.pi),
        "q_lit": _lits(meta["q_diag"]),
        "p0_lit": _lits(meta["p0_diag"]),
        "fd_scale_lit": _lits(_FD_SCALE),
        # MultiStart.reset: theta0 + 2.0 * math.pi * j / n
        "offset_lit": _lits([2.0 * math.pi * j / n for j in range(n)]),
        "i_max_lit": c_double_literal(meta["i_max"]),
        "u_max_lit": c_double_literal(meta["u_max"]),
        "omega_max_lit": c_double_literal(omega_max(motor)),
        "functions": [abi.prototype(fn, prefix) for fn in abi.FUNCTIONS],
    }


def generate_salient_c(
    motor: MotorParams,
    ts: float,
    out_dir: str | Path,
    *,
    options: SalientEkfOptions | None = None,
    prefix: str = "mhe",
    float32: bool = False,
    overwrite: bool = False,
    command: str | None = None,
    i_max: float | None = None,
    u_max: float | None = None,
) -> GeneratedCode:
    """Write the C active-flux EKF of ``motor`` into ``out_dir``.

    Parameters
    ----------
    motor : MotorParams
        The estimator's motor (salient or not: with L_d = L_q it is the surface model).
    ts : float
        Sample time T_s (s).
    out_dir : str or Path
        Destination directory (created; must be empty or absent unless ``overwrite``).
    options : SalientEkfOptions, optional
        Covariances, sub-steps and starts (default: the factory's).
    prefix : str
        C symbol and file prefix.
    float32 : bool
        Single precision (``float``) instead of ``double``.
    overwrite : bool
        Replace a package an earlier codegen wrote in ``out_dir``.
    command : str, optional
        Command line written into the header comment.
    i_max, u_max : float, optional
        Largest plausible |i_α|, |i_β| (A) and |u_α|, |u_β| (V) (status −1 beyond them);
        default :func:`mhe_qp.model.bounds.plausible_limits` of the motor.

    Returns
    -------
    GeneratedCode

    Raises
    ------
    OutputExistsError
        If ``out_dir`` must not be written.
    InvalidParameterError
        On a bad prefix, option or limit.
    """
    meta = salient_generation_meta(
        motor, ts, options=options, prefix=prefix, float32=float32, i_max=i_max, u_max=u_max
    )
    out = Path(out_dir)
    check_output_dir(out, overwrite=overwrite)
    subs = _subs(meta, motor, command)
    files = {
        f"{prefix}.h": "salient_ekf.h.j2",
        f"{prefix}.c": "salient_ekf.c.j2",
        "Makefile": "salient_Makefile.j2",
        "README.md": "salient_README.md.j2",
    }
    full = write_salient_package(out, prefix, files, subs, {**meta, "solver": "ekf"}, float32)
    return GeneratedCode(out, prefix, tuple(full["files"]), (f"{prefix}.c",), "ekf", full)


def write_salient_package(
    out: Path, prefix: str, templates: dict[str, str], subs: dict, meta: dict, float32: bool
) -> dict:
    """Render ``templates`` (file name → template) into ``out`` atomically; return the meta.

    The files and ``<prefix>_meta.json`` (``meta`` with the options hash ``subs["key"]`` and
    the list of files, the only ones a later ``--force`` may replace) are written in a hidden
    sibling folder and swapped in whole; in a float build the C files get float literals.
    """
    env = template_environment()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        for name, template in templates.items():
            text = env.get_template(template).render(subs)
            if float32 and name.endswith((".c", ".h")):
                text = float_literals(text)
            (tmp / name).write_text(text)
        meta_name = f"{prefix}_meta.json"
        full = {**meta, "key": subs["key"], "files": sorted([*templates, meta_name])}
        (tmp / meta_name).write_text(json.dumps(full, indent=2) + "\n")
        umask = os.umask(0)
        os.umask(umask)
        tmp.chmod(0o777 & ~umask)
        _swap_in(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return full
