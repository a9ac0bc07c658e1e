"""``mhe-qp bench-c``: time the generated C estimator against OSQP's generated C."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from mhe_qp.errors import InvalidParameterError

__all__ = ["bench_c", "make_table", "register", "write_json_atomic"]


def _ints(spec: str, what: str) -> list[int]:
    try:
        out = [int(s) for s in spec.split(",") if s.strip()]
    except ValueError:
        raise InvalidParameterError(
            f"{what} must be comma-separated integers, got {spec!r}"
        ) from None
    if not out:
        raise InvalidParameterError(f"{what} is empty")
    return out


def _fmt(v: float | None, spec: str = ",.0f") -> str:
    return "not available" if v is None else format(v, spec)


def make_table(result: dict) -> Table:
    """The rich table of a :func:`mhe_qp.codegen.bench.run_bench` result."""
    mhz = result.get("cpu_mhz")
    t = Table(
        title=f"mhe_step in C (-O3), {result['config']['calls']:,} calls; CPU {mhz or '?'} MHz"
    )
    for col in (
        "formulation",
        "N",
        "real",
        "median ns",
        "p99 ns",
        "instr/step",
        "cycles/step",
        "paper cycles",
        "OSQP C ns",
        "OSQP instr",
        "× vs OSQP",
        "float−double °",
    ):
        t.add_column(col, justify="left" if col in ("formulation", "real") else "right")
    paper = result.get("paper_table1", {})
    for r in result["rows"]:
        o = r.get("osqp") or {}
        ratio = o["median_ns"] / r["median_ns"] if o and r["median_ns"] > 0 else None
        pc = paper.get(str(r["horizon"]))
        t.add_row(
            r["formulation"],
            str(r["horizon"]),
            r["real"],
            f"{r['median_ns']:.0f}",
            f"{r['p99_ns']:.0f}",
            _fmt(r["instructions"]) if result.get("valgrind") else "not available",
            _fmt(r["cycles"]),
            f"{pc['cycles']:,} ({pc['us']} µs)" if pc else "",
            _fmt(o.get("median_ns")) if o else "",
            _fmt(o.get("instructions")) if o else "",
            _fmt(ratio, ".0f") if ratio else "",
            _fmt(r.get("float_dev_deg"), ".2e") if r["real"] == "float" else "",
        )
    return t


def make_target_table(result: dict) -> Table:
    """The rich table of a :func:`mhe_qp.codegen.bench.run_target_bench` result."""
    t = Table(title=f"mhe_step on an emulated {result['target']} (float, {result['method']})")
    cols = ("formulation", "N", "solver", "instr/step", "max instr", "% of 100 µs @168 MHz",
            ".text B", "linked .text B", "state B", "|float − host double| °",
            "… 2nd half °")  # fmt: skip
    for col in cols:
        t.add_column(col, justify="left" if col in ("formulation", "solver") else "right")
    for r in result["rows"]:
        t.add_row(
            r["formulation"],
            str(r["horizon"]),
            r["solver"],
            f"{r['instructions_per_step']:,.0f}",
            f"{r['instructions_max']:,}",
            f"{100 * r['instructions_per_step'] / 16800:.1f} (1 cycle/instr)",
            f"{r['text_bytes']:,}",
            f"{r['linked_text_bytes']:,}",
            f"{r['state_bytes']:,}",
            _fmt(r["max_abs_diff_deg"], ".1e"),
            _fmt(r.get("second_half_max_abs_diff_deg"), ".1e"),
        )
    return t


def _builder(sets: list[str]):
    """(formulation, N) → built model; ``sets`` (``nonlinear.KEY=VALUE``) shape the speed MHE.

    The speed-state model carries the C options of ``[nonlinear]`` (gate, hold, mirror start,
    iterations)
    as ``c_options`` (:func:`mhe_qp.codegen.bench.speed_options_of`): bench-c times the
    estimator ``mhe-qp codegen`` writes; ``--set nonlinear.gate=0`` for the bare RTI.
    """
    from mhe_qp.cli._config import resolve_config
    from mhe_qp.estimators.factory import nonlinear_model_options, speed_options
    from mhe_qp.formulations import get_builder

    bad = [s for s in sets if not s.strip().startswith("nonlinear.")]
    if bad:
        raise InvalidParameterError(
            f"--set {bad[0]!r}: bench-c takes only nonlinear.KEY=VALUE (the speed-state MHE's "
            "model); the QP formulations are timed with their default weights"
        )
    nl = resolve_config(None, list(sets)).nonlinear
    options = nonlinear_model_options(nl)

    def build(f: str, N: int):
        if f != "nonlinear":
            return get_builder(f)(N)
        model = get_builder(f)(N, **options)
        model.c_options = speed_options(nl, model.ts)
        return model

    return build


def _codegen_formulations() -> list[str]:
    """Every registered formulation the C generator accepts (QPs and the speed-state MHE)."""
    from mhe_qp.codegen import UnsupportedFormulationError
    from mhe_qp.codegen.generator import _build_model
    from mhe_qp.formulations import available_formulations, get_builder

    out = []
    for name in available_formulations():
        if name == "nonlinear":  # the speed-state MHE, generated by codegen.speed_mhe
            out.append(name)
            continue
        try:
            _build_model(get_builder(name)(1), "mhe", None, False)
        except (UnsupportedFormulationError, InvalidParameterError):
            continue
        out.append(name)
    return out


def _bench_target(builder, names, horizons, target, steps, rpm, keep, log):
    """``--target cortex-m4f``: the builds cross-compiled and run on the emulator."""
    from mhe_qp.codegen.bench import run_target_bench
    from mhe_qp.formulations import get_builder

    for f in names:
        get_builder(f)
    return run_target_bench(
        builder,
        names,
        _ints(horizons, "--horizons"),
        target=target,
        steps=steps,
        rpm=rpm,
        work_dir=keep,
        progress=lambda msg: log(msg),
    )


def _growth_lines(result: dict) -> list[str]:
    """Per formulation, the instructions (and ns) each added stage costs (least squares over N)."""
    lines = []
    for name, g in result["growth_per_stage"]["instructions"].items():
        ns = result["growth_per_stage"]["median_ns"][name]["per_stage"]
        if g["per_stage"] is not None:
            lines.append(
                f"{name}: {g['per_stage']:,.0f} instructions"
                + (f" and {ns:.1f} ns" if ns is not None else "")
                + " per added stage (least squares over N)"
            )
    return lines


_BC_HORIZONS = typer.Option("1,2,5,10,20", help="Comma-separated horizons N.")
_BC_FORMULATIONS = typer.Option(
    "all", help="Formulations to time ('all': every one codegen accepts)."
)
_BC_REALS = typer.Option("double,float", help="double, float or both.")
_BC_CALLS = typer.Option(1_000_000, help="Timed mhe_step calls per build.")
_BC_CALLGRIND_STEPS = typer.Option(20_000, help="Steps under callgrind (0: skip).")
_BC_OSQP_CALLS = typer.Option(20_000, help="Timed OSQP solves per horizon (0: skip).")
_BC_OSQP_EPS = typer.Option(1e-6, help="OSQP eps_abs = eps_rel.")
_BC_FLOAT_STEPS = typer.Option(1_000_000, help="Float-vs-double stream length (0: skip).")
_BC_RPM = typer.Option(1000.0, help="Stream speed (mechanical rpm).")
_BC_JSON_PATH = typer.Option(None, "--json", help="Write the results as JSON.")
_BC_KEEP = typer.Option(None, help="Build here and keep it (default: temp dir).")
_BC_PLOT = typer.Option(None, help="PNG of ns and instructions against N.")
_BC_TARGET = typer.Option(
    "host", help="host (time + callgrind) or cortex-m4f (cross-compiled, emulated)."
)
_BC_STEPS = typer.Option(2000, help="cortex-m4f: samples of the emulated stream.")
_BC_SETS = typer.Option(
    [],
    "--set",
    help="nonlinear.KEY=VALUE for the speed-state MHE's model (repeatable), e.g. "
    "nonlinear.load_state=false.",
)


def bench_c(
    horizons: str = _BC_HORIZONS,
    formulations: str = _BC_FORMULATIONS,
    reals: str = _BC_REALS,
    calls: int = _BC_CALLS,
    callgrind_steps: int = _BC_CALLGRIND_STEPS,
    osqp_calls: int = _BC_OSQP_CALLS,
    osqp_eps: float = _BC_OSQP_EPS,
    float_steps: int = _BC_FLOAT_STEPS,
    rpm: float = _BC_RPM,
    json_path: Path | None = _BC_JSON_PATH,
    keep: Path | None = _BC_KEEP,
    plot: Path | None = _BC_PLOT,
    target: str = _BC_TARGET,
    steps: int = _BC_STEPS,
    sets: list[str] = _BC_SETS,
) -> None:
    """Time mhe_step (median, p99 ns), count instructions, compare with OSQP's generated C."""
    from mhe_qp.codegen.bench import (
        BenchConfig,
        growth_per_stage,
        plot_bench,
        run_bench,
    )
    from mhe_qp.formulations import get_builder

    builder = _builder(sets)
    names = [s.strip() for s in formulations.split(",") if s.strip()]
    if names == ["all"]:
        names = _codegen_formulations()
    if json_path is not None and json_path.is_dir():  # refuse before the long run, not after
        raise InvalidParameterError(f"--json {json_path} is a directory; give a file name")
    if target not in ("host", "cortex-m4f"):
        raise InvalidParameterError(f"--target must be host or cortex-m4f, got {target!r}")
    console = Console(stderr=True)
    out = Console() if Console().is_terminal else Console(width=200)
    if target != "host":
        res = _bench_target(builder, names, horizons, target, steps, rpm, keep, console.log)
        out.print(make_target_table(res))
        if json_path is not None:
            write_json_atomic(json_path, res)
            out.print(f"wrote {json_path}")
        return

    cfg = BenchConfig(
        horizons=tuple(_ints(horizons, "--horizons")),
        formulations=tuple(names),
        reals=tuple(s.strip() for s in reals.split(",") if s.strip()),
        calls=calls,
        callgrind_steps=callgrind_steps,
        osqp_calls=osqp_calls,
        osqp_eps=osqp_eps,
        float_check_steps=float_steps,
        rpm=rpm,
    )
    for f in cfg.formulations:
        get_builder(f)  # unknown names fail before any build
    result = run_bench(
        builder,
        cfg,
        work_dir=keep,
        progress=lambda msg: console.log(msg),
    )
    result["growth_per_stage"] = {
        "instructions": growth_per_stage(result["rows"], "instructions"),
        "median_ns": growth_per_stage(result["rows"], "median_ns"),
    }
    out.print(make_table(result))
    for line in _growth_lines(result):
        out.print(line)
    if plot is not None:
        out.print(f"wrote {plot_bench(result, plot)}")
    if json_path is not None:
        write_json_atomic(json_path, result)
        out.print(f"wrote {json_path}")


def write_json_atomic(path: Path, data: object) -> None:
    """Write ``data`` as JSON to ``path`` through a temporary file renamed into place.

    The temporary file is removed on any failure or interrupt, so neither a partial
    ``path`` nor a stray temporary file is ever left.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    tmp = Path(name)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(data, indent=2) + "\n")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def register(app: typer.Typer) -> None:
    """Add ``bench-c`` to the CLI."""
    app.command("bench-c")(bench_c)
