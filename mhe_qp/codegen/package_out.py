"""The generated package on disk: its templates, metadata, cache key and the atomic swap-in."""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import secrets
import shutil
import tempfile
from dataclasses import fields
from pathlib import Path

import casadi as ca
import jinja2
import numpy as np

from mhe_qp.codegen.arguments import sample_limits
from mhe_qp.codegen.c_names import check_prefix, comment_text
from mhe_qp.codegen.c_text import float_math, silence_unused, strip_null_tests
from mhe_qp.codegen.errors import CodegenError
from mhe_qp.codegen.fastmath import small_angle_trig
from mhe_qp.codegen.floatlit import float_literals
from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.config import PllConfig
from mhe_qp.estimators.formulation import QpFormulation
from mhe_qp.version import VERSION

__all__ = [
    "KKT_KERNELS",
    "TEMPLATE_DIR",
    "OutputExistsError",
    "check_output_dir",
    "generation_meta",
    "options_command",
    "options_key",
    "package_subs",
    "template_environment",
    "write_package",
]


#: Equality-constrained kernels: ``riccati`` (stage-wise recursion, the default where the QP
#: has the OCP structure) and ``banded`` (the banded LDLᵀ of the KKT matrix, the reference).
KKT_KERNELS = ("riccati", "banded")


class OutputExistsError(CodegenError, FileExistsError):
    """The output directory must not be written or replaced (see :func:`check_output_dir`)."""


#: The template files of the generated package (one per generated file).
TEMPLATE_DIR = Path(__file__).with_name("templates")


@functools.cache
def template_environment() -> jinja2.Environment:
    """The Jinja environment of :data:`TEMPLATE_DIR` (strict, no escaping, a ``comment`` filter)."""
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(TEMPLATE_DIR),
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
        autoescape=False,
    )
    env.filters["comment"] = comment_text
    return env


def options_key(meta: dict) -> str:
    """Short hash of generation options plus the generator's own source (cache key).

    The source is every module of this package (the generators, the kernels that write C, the
    ABI) and every template, so an edited template or kernel never gets a stale library from
    the cache.
    """
    h = hashlib.sha256(json.dumps(meta, sort_keys=True).encode())
    for src in sorted(Path(__file__).parent.glob("*.py")):
        h.update(src.name.encode() + b"\0" + src.read_bytes())
    for tpl in sorted(TEMPLATE_DIR.glob("*.j2")):
        h.update(tpl.name.encode() + b"\0" + tpl.read_bytes())
    h.update(ca.__version__.encode())
    return h.hexdigest()[:16]


def _forbidden_dirs() -> list[Path]:
    out = [Path.cwd().resolve(), Path("/").resolve()]
    with contextlib.suppress(RuntimeError):  # no home directory
        out.append(Path.home().resolve())
    return out


def _listed_files(out: Path) -> set[str] | None:
    """Files a previous codegen recorded in ``out/<prefix>_meta.json``, or None."""
    for meta_file in sorted(out.glob("*_meta.json")):
        try:
            meta = json.loads(meta_file.read_text())
            files = meta["files"]
            prefix = meta["prefix"]
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if (
            isinstance(files, list)
            and all(isinstance(f, str) for f in files)
            and meta_file.name == f"{prefix}_meta.json"
            and meta_file.name in files
        ):
            return set(files)
    return None


def check_output_dir(out: Path, *, overwrite: bool = False) -> None:
    """Refuse an output directory :func:`generate_c` must not write or replace.

    ``out`` may be absent or empty. A non-empty ``out`` needs ``overwrite`` and must be a
    package a previous codegen wrote: every entry is a file its ``<prefix>_meta.json``
    lists (no other file, no subfolder). The working directory, an ancestor of it, ``/``,
    the home directory and a folder holding ``.git`` are never accepted.

    Raises
    ------
    OutputExistsError
        With the reason, in one line.
    """
    out = Path(out)
    if not out.exists() and not out.is_symlink():
        return
    if out.is_symlink() or not out.is_dir():
        raise OutputExistsError(f"{out} exists and is not a directory; choose another --out")
    real = out.resolve()
    cwd = Path.cwd().resolve()
    if real in _forbidden_dirs() or real in cwd.parents:
        raise OutputExistsError(
            f"refusing to write into {out} (the working directory, one of its parents, / or "
            "home); choose a new folder for --out"
        )
    entries = list(out.iterdir())
    if not entries:
        return
    if (out / ".git").exists():
        raise OutputExistsError(f"{out} holds a .git folder; refusing to replace it")
    if not overwrite:
        raise OutputExistsError(f"{out} exists and is not empty; choose another --out or --force")
    listed = _listed_files(out)
    if listed is None:
        raise OutputExistsError(
            f"{out} was not written by mhe-qp codegen (no <prefix>_meta.json listing its "
            "files); --force only replaces a generated package"
        )
    extra = sorted(
        p.name + ("/" if p.is_dir() else "")
        for p in entries
        if p.is_dir() or p.is_symlink() or p.name not in listed
    )
    if extra:
        raise OutputExistsError(
            f"{out} holds {extra[0]!r}"
            + (f" and {len(extra) - 1} more" if len(extra) > 1 else "")
            + ", which codegen did not write; remove it (make clean, rm -r build) or choose "
            "another --out"
        )


def _swap_in(new: Path, out: Path) -> None:
    """Put the finished package ``new`` at ``out``, replacing a previous one atomically.

    The old package is renamed aside, the new one renamed in, then the old one deleted; an
    error in between renames the old one back, so ``out`` always holds one whole package.
    """
    if not out.exists():
        os.replace(new, out)
        return
    aside = out.with_name(f".{out.name}.old-{os.getpid()}-{secrets.token_hex(4)}")
    os.replace(out, aside)
    try:
        os.replace(new, out)
    except BaseException:
        os.replace(aside, out)
        raise
    shutil.rmtree(aside, ignore_errors=True)


def _weights_dict(form: QpFormulation) -> dict[str, float]:
    w = form.weights
    values = [float(v) for v in np.asarray(w.to_vector(), dtype=float).ravel()]
    try:
        names = [f.name for f in fields(w)]
    except TypeError:  # not a dataclass: positional names
        names = []
    if len(names) != len(values):  # e.g. one field holding a matrix (condensed-kf's W)
        base = names[0] if len(names) == 1 else "w"
        names = [f"{base}[{i}]" for i in range(len(values))]
    return dict(zip(names, values, strict=True))


def generation_meta(
    form: QpFormulation,
    *,
    prefix: str = "mhe",
    float32: bool = False,
    pll: PllConfig | None = None,
    i_max: float | None = None,
    u_max: float | None = None,
    kkt: str | None = None,
) -> dict:
    """The options that determine the generated code (JSON-serialisable).

    Parameters are those of :func:`generate_c`; ``pll=None`` takes the configuration's
    defaults, ``i_max``/``u_max`` None :func:`mhe_qp.model.bounds.plausible_limits` of the motor.
    """
    pll = PllConfig() if pll is None else pll
    if kkt is not None and kkt not in KKT_KERNELS:
        raise InvalidParameterError(
            f"kkt must be one of {', '.join(KKT_KERNELS)} (or None: riccati where the QP has "
            f"the stage structure), got {kkt!r}"
        )
    if not isinstance(pll, PllConfig):
        raise InvalidParameterError(f"pll must be a PllConfig, got {pll!r}")
    m = form.motor
    limits = sample_limits(m, i_max, u_max)
    return {
        "formulation": form.name,
        "horizon": int(form.horizon),
        "discretisation": form.discretisation,
        "ts": float(form.ts),
        "weights": _weights_dict(form),
        "motor": {f.name: getattr(m, f.name) for f in fields(m)},
        "prefix": check_prefix(prefix),
        "float32": bool(float32),
        "speed_bandwidth_hz": pll.speed_bandwidth_hz,
        "sign_band": pll.sign_band,
        "sign_hold": max(1, round(pll.sign_hold_s / float(form.ts))),
        "angle_output": pll.angle_output,
        # every [pll] field (the templates read them as ``pll.<name>``)
        "pll": pll.model_dump(),
        "i_max": limits["i_max"],
        "u_max": limits["u_max"],
        "kkt": kkt,
        "mhe_qp_version": VERSION,
        # the formulation's mathematics itself, so that an edited formulation or model never
        # gets a stale library from the cache (the options alone do not change)
        "functions_sha256": hashlib.sha256(
            (form.qp_function.serialize() + form.state_function.serialize()).encode()
        ).hexdigest(),
    }


def write_package(
    out: Path,
    prefix: str,
    *,
    real: str,
    float32: bool,
    functions: list[ca.Function],
    templates: dict[str, str],
    subs: dict,
    meta: dict,
    raw_functions: list[ca.Function] | None = None,
    small_trig: bool = False,
    extra_files: dict[str, str] | None = None,
) -> dict:
    """Write one generated package into ``out`` atomically; return its full meta.

    The CasADi part (``<prefix>_casadi.c/.h`` of ``functions``, NULL tests stripped, float
    libm in a float build), the rendered templates (file name → template name), the bare
    ``<prefix>_raw.c/.h`` of ``raw_functions`` if given, ``extra_files`` (file name → text, e.g.
    the per-period inverter model's C), and ``<prefix>_meta.json`` with the
    list of the files written (the only ones a later ``--force`` may replace) are written in a
    hidden sibling folder and swapped in (:func:`_swap_in`).
    """
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        opts = {"with_header": True, "casadi_real": real, "casadi_int": "int"}
        cg = ca.CodeGenerator(f"{prefix}_casadi.c", opts)
        for f in functions:
            cg.add(f)
        cg.generate(str(tmp) + os.sep)
        src = tmp / f"{prefix}_casadi.c"
        text = strip_null_tests(silence_unused(src.read_text()))
        if small_trig:  # sin, cos of ωT_s: polynomials, not libm (fastmath.small_angle_trig)
            text = small_angle_trig(text, float32)
        src.write_text(float_literals(float_math(text)) if float32 else text)
        env = template_environment()
        for name, template in templates.items():
            text = env.get_template(template).render(subs)
            # no double literal in the float estimator (the example's simulator is double)
            if float32 and name in (f"{prefix}.c", f"{prefix}.h"):
                text = float_literals(text)
            (tmp / name).write_text(text)
        if raw_functions:
            rg = ca.CodeGenerator(f"{prefix}_raw.c", opts)
            for f in raw_functions:
                rg.add(f)
            rg.generate(str(tmp) + os.sep)
            raw_src = tmp / f"{prefix}_raw.c"
            text = silence_unused(raw_src.read_text())
            raw_src.write_text(float_literals(float_math(text)) if float32 else text)
        for name, text in (extra_files or {}).items():
            (tmp / name).write_text(text)
        meta_name = f"{prefix}_meta.json"
        full_meta = {**meta, "files": sorted({p.name for p in tmp.iterdir()} | {meta_name})}
        umask = os.umask(0)
        os.umask(umask)
        tmp.chmod(0o777 & ~umask)  # mkdtemp makes it 0700: the package gets the user's umask
        (tmp / meta_name).write_text(json.dumps(full_meta, indent=2) + "\n")
        _swap_in(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return full_meta


def package_subs(prefix: str, key: str, command: str) -> dict[str, str]:
    """The values every package's templates read in their header comment and guards.

    Parameters
    ----------
    prefix : str
        C prefix (checked by the caller).
    key : str
        :func:`options_key` of the package's options.
    command : str
        The command line that generates the package.

    Returns
    -------
    dict
        ``prefix``, ``PREFIX`` (upper case), ``version`` (mhe-qp), ``casadi_version``,
        ``key`` and ``command``.
    """
    return {
        "prefix": prefix,
        "PREFIX": prefix.upper(),
        "version": VERSION,
        "casadi_version": ca.__version__,
        "key": key,
        "command": command,
    }


def options_command(meta: dict) -> str:
    """The ``mhe-qp codegen`` command line that generates a package of these options."""
    parts = [
        "mhe-qp codegen",
        f"--formulation {meta['formulation']}",
        f"--horizon {meta['horizon']}",
        f"--prefix {meta['prefix']}",
        f"--discretisation {meta['discretisation']}",
        f"--ts {meta['ts']!r}",
    ]
    for k, v in meta["weights"].items():
        if k.isidentifier():
            parts.append(f"--{k.replace('_', '-')} {v!r}")
        else:
            parts.append(f"--weight '{k}={v!r}'")
    if meta["float32"]:
        parts.append("--float")
    return " ".join(parts)
