"""``mhe-qp codegen``: write the streaming estimator as C99 (see :mod:`mhe_qp.codegen`)."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import typer

from mhe_qp.cli._config import CONFIG_OPTION, SET_OPTION, EstimatorFlags, estimator_options
from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.config import DEFAULT_TS, EstimatorConfig

__all__ = ["build_cli_formulation", "codegen", "register"]


def _parse_weights(
    eta: float | None, eta_i: float | None, eta_phi: float | None, weight: list[str]
) -> dict[str, float]:
    out: dict[str, float] = {}
    for name, value in (("eta", eta), ("eta_i", eta_i), ("eta_phi", eta_phi)):
        if value is not None:
            out[name] = value
    for item in weight or []:
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            out[name.strip().replace("-", "_")] = float(value)
        except ValueError:
            raise InvalidParameterError(
                f"--weight must look like NAME=VALUE (e.g. eps=1e-8), got {item!r}"
            ) from None
    return out


def _command_line(ctx: typer.Context) -> str:
    """The codegen command as given, for the header and README.

    ``sys.argv`` when this process is ``mhe-qp codegen ...``; otherwise (the CLI called as
    ``mhe_qp.cli.main([...])`` from another program, whose argv it is) rebuilt from the
    options set on the command line.
    """
    name = ctx.info_name or "codegen"
    if sys.argv[1:2] == [name]:
        return "mhe-qp " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    parts = ["mhe-qp", name]
    for param in ctx.command.params:
        source = ctx.get_parameter_source(param.name)
        if source is None or source.name != "COMMANDLINE":
            continue
        value = ctx.params[param.name]
        flag = max(param.opts, key=len)
        if getattr(param, "is_flag", False):
            names = param.opts if value else (param.secondary_opts or param.opts)
            parts.append(max(names, key=len))
        elif isinstance(value, list | tuple):
            parts += [f"{flag} {shlex.quote(str(v))}" for v in value]
        else:
            parts.append(f"{flag} {shlex.quote(str(value))}")
    return " ".join(parts)


def build_cli_formulation(cfg: EstimatorConfig):
    """The formulation an estimator configuration describes, built for code generation.

    Raises
    ------
    FormulationNotFoundError
        On an unknown formulation.
    InvalidParameterError
        On a weight the formulation does not have (the message lists its weights), or a
        configuration the generated C cannot implement.
    """
    from mhe_qp.estimators.factory import check_c_backend, nonlinear_model_options
    from mhe_qp.estimators.inverter_model import InverterModel
    from mhe_qp.estimators.registry import formulation_info

    check_c_backend(cfg)
    info = formulation_info(cfg.mhe.formulation)
    # no log here: "auto" is off; "fixed" and "estimate" go into the speed-state model's C
    inverter = InverterModel.from_config(cfg.inverter_model)
    if inverter is not None and info.kind != "nonlinear":
        raise InvalidParameterError(
            f"inverter_model.mode = {cfg.inverter_model.mode!r}: the generated C of formulation "
            f"{info.name!r} has no inverter model (formulation 'nonlinear' has); set "
            "inverter_model.mode = 'off'"
        )
    if info.kind == "nonlinear":
        if cfg.mhe.weights:
            raise InvalidParameterError(
                "formulation 'nonlinear' has no weights; its options are the [nonlinear] table "
                "(--set nonlinear.flux_state=true, nonlinear.gate=3, …)"
            )
        nl = cfg.nonlinear
        return info.build(
            cfg.mhe.horizon,
            motor=cfg.motor,
            ts=cfg.resolved_ts(DEFAULT_TS),
            discretisation=cfg.discretisation,
            **nonlinear_model_options(nl),
            inverter=inverter,
        )
    return info.build(
        cfg.mhe.horizon,
        motor=cfg.motor,
        ts=cfg.resolved_ts(DEFAULT_TS),
        discretisation=cfg.discretisation,
        **info.resolve_weights(cfg.mhe.weights),
    )


def _float32(reals: str | None, float32: bool) -> bool | None:
    """``--reals`` (double or float) and its old spelling ``--float`` as ``mhe.float32``."""
    if reals not in (None, "double", "float"):
        raise InvalidParameterError(f"--reals must be double or float, got {reals!r}")
    if float32 and reals == "double":
        raise InvalidParameterError("--float and --reals double contradict: give one of them")
    if float32 or reals == "float":
        return True
    return False if reals == "double" else None


_CG_REALS = typer.Option(
    None,
    "--reals",
    help="The C real type: double or float (default: mhe.float32 in the estimator file, "
    "else double).",
)
_CG_DISCRETISATION = typer.Option(None, help="euler or exact (default: the estimator's, exact).")
_CG_TS = typer.Option(
    None, help="Sample time T_s (s); default the estimator file's, else 1e-4 (printed)."
)
_CG_INVERTER = typer.Option(
    None,
    "--inverter",
    help="Commissioned inverter TOML (its period_* keys): also write <prefix>_inverter.c/.h, "
    "the applied voltage of each period from the duties, to call before each step.",
)
_CG_FORCE = typer.Option(
    False, help="Replace a package an earlier codegen wrote in --out (and nothing else)."
)


@estimator_options(
    "--formulation", "--horizon", "--speed-bandwidth", "--angle-output", "--i-max", "--u-max"
)
def codegen(
    ctx: typer.Context,
    config: Path | None = CONFIG_OPTION,
    sets: list[str] = SET_OPTION,
    prefix: str = typer.Option("mhe", help="C prefix of files and symbols."),
    out: Path = typer.Option(..., "--out", "-o", help="Output directory (created)."),
    reals: str | None = _CG_REALS,
    float32: bool = typer.Option(False, "--float", hidden=True, help="Old name of --reals float."),
    discretisation: str | None = _CG_DISCRETISATION,
    motor: Path | None = typer.Option(None, help="Motor TOML (default: the paper's motor)."),
    ts: float | None = _CG_TS,
    eta: float | None = typer.Option(None, help="Arrival weight η (paper)."),
    eta_i: float | None = typer.Option(None, help="Arrival weight on the currents."),
    eta_phi: float | None = typer.Option(None, help="Arrival weight on φ."),
    weight: list[str] = typer.Option(None, help="Any other builder weight, NAME=VALUE."),
    raw: bool = typer.Option(False, help="Also emit the bare QP Functions (<prefix>_raw.c)."),
    force: bool = _CG_FORCE,
    inverter: Path | None = _CG_INVERTER,
    *,
    flags: EstimatorFlags,
) -> None:
    """Generate the C99 estimator: <prefix>.h/.c, CasADi source, Makefile, CMake, example."""
    from mhe_qp.cli._assumed import warn_default_motor
    from mhe_qp.cli._config import resolve_config_sourced
    from mhe_qp.logio.outputs import check_distinct, sibling_lock

    check_distinct({"--out": out}, {"--config": config, "--motor": motor, "--inverter": inverter})
    lock = sibling_lock(out, command="codegen")  # a second codegen into --out refuses
    lock.__enter__()
    ctx.call_on_close(lambda: lock.__exit__(None, None, None))
    cfg, motor_from = resolve_config_sourced(
        config,
        sets,
        motor=motor,
        ts=ts,
        discretisation=discretisation,
        float32=_float32(reals, float32),
        weights=_parse_weights(eta, eta_i, eta_phi, weight),
        flags=flags,
    )
    if cfg.motor.salient:  # the active-flux EKF's package, or a one-line refusal
        from mhe_qp.codegen.salient_codegen import codegen_salient

        if inverter is not None:
            raise InvalidParameterError("--inverter: not with a salient motor's package (yet)")

        return typer.echo(codegen_salient(cfg, out, prefix, force, raw, _command_line(ctx)))
    form = build_cli_formulation(cfg)
    from mhe_qp.estimators.registry import formulation_info

    speed = formulation_info(cfg.mhe.formulation).kind == "nonlinear"
    lim_i, lim_u = cfg.resolved_limits()
    common = {"prefix": prefix, "float32": cfg.mhe.float32, "overwrite": force}
    common.update(i_max=lim_i, u_max=lim_u, command=_command_line(ctx))
    common["extra_files"] = _inverter_files(inverter, prefix, form.ts, cfg.mhe.float32)
    generate = _generate_speed if speed else _generate_qp
    typer.echo(generate(cfg, form, out, raw, common))
    if common["extra_files"]:
        typer.echo(
            f"with {', '.join(common['extra_files'])}: call {prefix}_inverter_apply before "
            f"each {prefix}_step and compile {prefix}_inverter.c with the package"
        )
    warn_default_motor(motor_from, cfg.motor)


def _inverter_files(path: Path | None, prefix: str, ts: float, float32: bool) -> dict[str, str]:
    """The per-period inverter model's C of ``--inverter`` (file name → text), or none."""
    if path is None:
        return {}
    from mhe_qp.codegen.inverter_period_c import inverter_c
    from mhe_qp.model.inverter import InverterParams

    inv = InverterParams.from_toml(path)
    return inverter_c(inv, prefix, ts=ts, reals="float" if float32 else "double")


def _generate_speed(cfg, form, out: Path, raw: bool, common: dict) -> str:
    """The speed-state MHE's C package in ``out``; the line that says what was written.

    ``common``: the generator's arguments both kinds of package take (prefix, float32,
    overwrite, i_max, u_max, command, extra_files).
    """
    from mhe_qp.codegen.speed_mhe import generate_speed_c
    from mhe_qp.estimators.factory import speed_options

    if raw:
        raise InvalidParameterError(
            "--raw applies to the QP formulations (the speed-state MHE has no single QP "
            "Function to emit)"
        )
    options = speed_options(cfg.nonlinear, form.ts)
    gen = generate_speed_c(form, out, options=options, **common)
    return (
        f"wrote {len(gen.files)} files to {gen.out_dir} (nonlinear, N = {form.horizon}, "
        f"{form.nx} states, T_s = {form.ts:g} s, "
        f"{'float' if cfg.mhe.float32 else 'double'}, {gen.solver}); build with: "
        f"make -C {gen.out_dir}"
    )


def _generate_qp(cfg, form, out: Path, raw: bool, common: dict) -> str:
    """A QP formulation's C package in ``out``; the line that says what was written."""
    from mhe_qp.codegen import generate_c

    gen = generate_c(form, out, pll=cfg.pll, raw=raw, **common)
    ts_note = "" if cfg.ts != "auto" else " (the default: set ts in the estimator file or --ts)"
    return (
        f"wrote {len(gen.files)} files to {gen.out_dir} ({form.name}, N = {form.horizon}, "
        f"T_s = {form.ts:g} s{ts_note}, {'float' if cfg.mhe.float32 else 'double'}, "
        f"{gen.solver}); build with: make -C {gen.out_dir}"
    )


def register(app: typer.Typer) -> None:
    """Add ``codegen`` to the CLI."""
    app.command("codegen")(codegen)
