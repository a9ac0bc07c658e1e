"""``mhe-qp motor``: a motor TOML from datasheet values (or the shipped sample).

The estimator's model is a star-connected surface PMSM (L_d = L_q) in the peak
amplitude-invariant αβ frame, so it needs per-phase values and the peak flux linkage:

* R = R_ll / 2 and L = L_ll / 2 from phase-to-phase (terminal) values;
* a salient (interior PM) motor: L_d and L_q per phase, or L_d = L_d,ll / 2 and
  L_q = L_q,ll / 2 from phase-to-phase values measured with the rotor aligned on d or q;
  then L is their mean (the estimators for salient motors use L_d and L_q);
* ψ_f from the back-EMF constant Ke in V/krpm, line-to-line rms:
  ψ_f = Ke · √2/√3 · 60 / (2π · 1000 · p);
* ψ_f from Ke in V·s/rad, line-to-line peak per mechanical rad/s: ψ_f = Ke / (√3 · p);
* ψ_f from the torque constant: T = 1.5 p ψ_f i_q with i_q a peak phase current, so
  ψ_f = Kt / (1.5 p) for Kt in N·m per A peak and ψ_f = Kt / (1.5 √2 p) for N·m per A rms.

The formulas are :func:`motor_from_datasheet`; mhe_qp/docs/worked_example.md derives them.
"""

from __future__ import annotations

import math
import sys
from importlib import resources
from pathlib import Path

import typer

from mhe_qp.errors import InvalidParameterError
from mhe_qp.model.motor import MotorParams

__all__ = ["motor_from_datasheet", "motor_toml", "register", "sample_motor_text"]

_SQRT2, _SQRT3 = math.sqrt(2.0), math.sqrt(3.0)


def psi_from_ke_vkrpm(ke: float, pole_pairs: int) -> float:
    """ψ_f (Wb, peak) from Ke in V/krpm, line-to-line rms."""
    return ke * _SQRT2 / _SQRT3 * 60.0 / (2.0 * math.pi * 1000.0 * pole_pairs)


def psi_from_ke_vsrad(ke: float, pole_pairs: int) -> float:
    """ψ_f (Wb) from Ke in V·s/rad, line-to-line peak per mechanical rad/s."""
    return ke / (_SQRT3 * pole_pairs)


def psi_from_kt(kt: float, pole_pairs: int, *, rms: bool = False) -> float:
    """ψ_f (Wb) from Kt in N·m/A (per A peak, or per A rms with ``rms``)."""
    return kt / (1.5 * pole_pairs * (_SQRT2 if rms else 1.0))


def _given(name: str, value: float | None) -> float | None:
    if value is None:
        return None
    if not (math.isfinite(value) and value > 0):
        raise InvalidParameterError(f"--{name} must be a positive number, got {value!r}")
    return float(value)


def _one(label: str, options: dict[str, float | None]) -> tuple[str, float]:
    """The one option of ``options`` that is given (name, value); refuse none or two."""
    got = {k: _given(k, v) for k, v in options.items() if v is not None}
    if len(got) != 1:
        names = " or ".join(f"--{k}" for k in options)
        raise InvalidParameterError(f"give exactly one of {names} ({label})")
    return next(iter(got.items()))


def _inductances(
    L_ll: float | None, L_phase: float | None, salient: tuple, how: list[str]
) -> tuple[float, dict[str, float]]:
    """Per-phase L (H) and, for a salient motor, L_d and L_q; the derivation appended to ``how``.

    ``salient`` is (Ld_ll, Ld_phase, Lq_ll, Lq_phase), each None when not given.
    """
    Ld_ll, Ld_phase, Lq_ll, Lq_phase = salient
    axes: dict[str, float] = {}
    if any(x is not None for x in salient):
        if L_ll is not None or L_phase is not None:
            raise InvalidParameterError(
                "give --L-ll/--L-phase (a surface motor) or --Ld-*/--Lq-* (a salient motor), "
                "not both"
            )
        for ax, ll, ph in (("d", Ld_ll, Ld_phase), ("q", Lq_ll, Lq_phase)):
            k, v = _one(f"{ax}-axis inductance", {f"L{ax}-ll": ll, f"L{ax}-phase": ph})
            axes[f"L_{ax}"] = v / 2.0 if k.endswith("ll") else v
            how.append(
                f"L_{ax} = L_{ax},ll / 2 = {v:g} / 2 = {axes[f'L_{ax}']:g} H"
                if k.endswith("ll")
                else f"L_{ax} = {v:g} H per phase"
            )
        L = 0.5 * (axes["L_d"] + axes["L_q"])
        how.append(f"L = (L_d + L_q) / 2 = {L:g} H (the mean; a salient motor)")
    else:
        k, v = _one("inductance", {"L-ll": L_ll, "L-phase": L_phase})
        L = v / 2.0 if k == "L-ll" else v
        how.append(
            f"L = L_ll / 2 = {v:g} / 2 = {L:g} H" if k == "L-ll" else f"L = {L:g} H per phase"
        )
    return L, axes


def _flux(k: str, v: float, p: int, how: list[str]) -> float:
    """ψ_f (Wb) from the flux option ``k`` given as ``v``; the formula appended to ``how``."""
    if k == "ke-vkrpm":
        psi = psi_from_ke_vkrpm(v, p)
        how.append(
            f"psi_f = Ke·√2/√3·60/(2π·1000·p) = {v:g}·0.8165·60/(2π·1000·{p}) = {psi:.6g} Wb"
        )
    elif k == "ke-vsrad":
        psi = psi_from_ke_vsrad(v, p)
        how.append(f"psi_f = Ke/(√3·p) = {v:g}/(√3·{p}) = {psi:.6g} Wb")
    elif k == "kt":
        psi = psi_from_kt(v, p)
        how.append(f"psi_f = Kt/(1.5·p) = {v:g}/(1.5·{p}) = {psi:.6g} Wb")
    elif k == "kt-rms":
        psi = psi_from_kt(v, p, rms=True)
        how.append(f"psi_f = Kt_rms/(1.5·√2·p) = {v:g}/(1.5·√2·{p}) = {psi:.6g} Wb")
    else:
        psi = v
        how.append(f"psi_f = {psi:g} Wb")
    return psi


def motor_from_datasheet(
    *,
    pole_pairs: int,
    R_ll: float | None = None,
    R_phase: float | None = None,
    L_ll: float | None = None,
    L_phase: float | None = None,
    Ld_ll: float | None = None,
    Ld_phase: float | None = None,
    Lq_ll: float | None = None,
    Lq_phase: float | None = None,
    ke_vkrpm: float | None = None,
    ke_vsrad: float | None = None,
    kt: float | None = None,
    kt_rms: float | None = None,
    psi_f: float | None = None,
    J: float | None = None,
    rated_rpm: float | None = None,
) -> tuple[MotorParams, list[str]]:
    """Per-phase motor parameters from datasheet values.

    Parameters
    ----------
    pole_pairs : int
        Pole pairs p (poles / 2).
    R_ll, R_phase : float
        Resistance phase-to-phase or per phase (Ω); exactly one.
    L_ll, L_phase : float
        Inductance phase-to-phase or per phase (H); exactly one for a surface motor.
    Ld_ll, Ld_phase, Lq_ll, Lq_phase : float
        A salient motor instead of ``L``: one of each pair (H, phase-to-phase or per phase).
    ke_vkrpm, ke_vsrad, kt, kt_rms, psi_f : float
        Exactly one: Ke (V/krpm, line-to-line rms), Ke (V·s/rad, line-to-line peak per
        mechanical rad/s), Kt (N·m/A peak), Kt (N·m/A rms), or ψ_f (Wb).
    J : float, optional
        Rotor inertia (kg·m²).
    rated_rpm : float, optional
        Rated mechanical speed (rpm).

    Returns
    -------
    motor : MotorParams
    how : list of str
        One line per derived value, the formula with the numbers.

    Raises
    ------
    InvalidParameterError
        On a missing or doubly given quantity, or a non-positive value.
    MotorFileError
        On a result out of the ranges of :mod:`mhe_qp.model.bounds`.
    """
    if isinstance(pole_pairs, bool) or not isinstance(pole_pairs, int) or pole_pairs < 1:
        raise InvalidParameterError(f"--pole-pairs must be a positive integer, got {pole_pairs!r}")
    p = pole_pairs
    how: list[str] = []

    k, v = _one("resistance", {"R-ll": R_ll, "R-phase": R_phase})
    R = v / 2.0 if k == "R-ll" else v
    how.append(f"R = R_ll / 2 = {v:g} / 2 = {R:g} Ω" if k == "R-ll" else f"R = {R:g} Ω per phase")
    L, axes = _inductances(L_ll, L_phase, (Ld_ll, Ld_phase, Lq_ll, Lq_phase), how)
    k, v = _one(
        "flux",
        {"ke-vkrpm": ke_vkrpm, "ke-vsrad": ke_vsrad, "kt": kt, "kt-rms": kt_rms, "psi-f": psi_f},
    )
    psi = _flux(k, v, p, how)
    data: dict[str, float | int] = {"R": R, "L": L, "psi_f": psi, "pole_pairs": p, **axes}
    for name, value in (("J", J), ("rated_rpm", rated_rpm)):
        if value is not None:
            data[name] = _given(name.replace("_", "-"), value)
    return MotorParams.from_dict(data, source="motor"), how


def motor_toml(motor: MotorParams, how: list[str]) -> str:
    """The motor file: the keys ``MotorParams`` reads, with the derivation as comments."""
    kind = "salient (interior) PMSM" if motor.salient else "surface PMSM"
    lines = [f"# Motor file for mhe-qp (star-connected {kind}, per-phase values, SI)"]
    lines += [f"# {h}" for h in how]
    rows = [
        (f"R = {motor.R!r}", "stator resistance per phase (Ω)"),
        (
            f"L = {motor.L!r}",
            "mean inductance (L_d + L_q)/2 per phase (H)"
            if motor.salient
            else "synchronous inductance L_d = L_q per phase (H)",
        ),
        (f"psi_f = {motor.psi_f!r}", "PM flux linkage, peak (Wb)"),
        (f"pole_pairs = {motor.pole_pairs}", "pole pairs"),
        (f"J = {motor.J!r}", "rotor inertia (kg·m²; the paper's motor unless --J)"),
        (f"rated_rpm = {motor.rated_rpm!r}", "rated speed (mechanical rpm; --rated-rpm)"),
    ]
    if motor.L_d is not None:
        rows[2:2] = [
            (f"L_d = {motor.L_d!r}", "direct-axis inductance per phase (H)"),
            (f"L_q = {motor.L_q!r}", "quadrature-axis inductance per phase (H)"),
        ]
    width = max(len(a) for a, _ in rows) + 2
    lines += [f"{a:<{width}}# {b}" for a, b in rows]
    return "\n".join(lines) + "\n"


def sample_motor_text() -> str:
    """The sample motor file shipped with mhe-qp (``mhe_qp/data/motor.toml``)."""
    return resources.files("mhe_qp").joinpath("data", "motor.toml").read_text(encoding="utf-8")


def motor(
    pole_pairs: int | None = typer.Option(None, "--pole-pairs", help="Pole pairs (poles/2)."),
    r_ll: float | None = typer.Option(None, "--R-ll", help="Resistance phase-to-phase (Ω)."),
    r_phase: float | None = typer.Option(None, "--R-phase", help="Resistance per phase (Ω)."),
    l_ll: float | None = typer.Option(None, "--L-ll", help="Inductance phase-to-phase (H)."),
    l_phase: float | None = typer.Option(None, "--L-phase", help="Inductance per phase (H)."),
    ld_ll: float | None = typer.Option(
        None, "--Ld-ll", help="Salient motor: d-axis inductance phase-to-phase (H)."
    ),
    ld_phase: float | None = typer.Option(
        None, "--Ld-phase", help="Salient motor: d-axis inductance per phase (H)."
    ),
    lq_ll: float | None = typer.Option(
        None, "--Lq-ll", help="Salient motor: q-axis inductance phase-to-phase (H)."
    ),
    lq_phase: float | None = typer.Option(
        None, "--Lq-phase", help="Salient motor: q-axis inductance per phase (H)."
    ),
    ke_vkrpm: float | None = typer.Option(
        None, "--ke-vkrpm", help="Back-EMF constant, V/krpm line-to-line rms."
    ),
    ke_vsrad: float | None = typer.Option(
        None, "--ke-vsrad", help="Back-EMF constant, V·s/rad line-to-line peak (mech. rad/s)."
    ),
    kt: float | None = typer.Option(None, "--kt", help="Torque constant, N·m per A peak."),
    kt_rms: float | None = typer.Option(None, "--kt-rms", help="Torque constant, N·m per A rms."),
    psi_f: float | None = typer.Option(None, "--psi-f", help="PM flux linkage, peak (Wb)."),
    j: float | None = typer.Option(None, "--J", help="Rotor inertia (kg·m²)."),
    rated_rpm: float | None = typer.Option(
        None, "--rated-rpm", help="Rated mechanical speed (rpm)."
    ),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="Motor TOML to write (default: stdout)."
    ),
    sample: bool = typer.Option(
        False, "--sample", help="Write the shipped sample motor file instead."
    ),
) -> None:
    """Write a motor TOML from datasheet values (per-phase R, L and ψ_f are derived)."""
    from mhe_qp.logio.atomic import check_output, write_text

    if out is not None:
        check_output(out, allow_stdout=True, option="--out")
    if sample:
        given = [pole_pairs, r_ll, r_phase, l_ll, l_phase, ke_vkrpm, ke_vsrad, kt, kt_rms]
        given += [ld_ll, ld_phase, lq_ll, lq_phase]
        if any(v is not None for v in [*given, psi_f, j, rated_rpm]):
            raise InvalidParameterError("--sample takes no datasheet values")
        text = sample_motor_text()
    else:
        if pole_pairs is None:
            raise InvalidParameterError(
                "--pole-pairs is required (or --sample for the shipped motor file)"
            )
        m, how = motor_from_datasheet(
            pole_pairs=pole_pairs,
            R_ll=r_ll,
            R_phase=r_phase,
            L_ll=l_ll,
            L_phase=l_phase,
            Ld_ll=ld_ll,
            Ld_phase=ld_phase,
            Lq_ll=lq_ll,
            Lq_phase=lq_phase,
            ke_vkrpm=ke_vkrpm,
            ke_vsrad=ke_vsrad,
            kt=kt,
            kt_rms=kt_rms,
            psi_f=psi_f,
            J=j,
            rated_rpm=rated_rpm,
        )
        text = motor_toml(m, how)
    if out is None or str(out) == "-":
        sys.stdout.write(text)
    else:
        write_text(out, text)
        typer.echo(f"wrote {out}", err=True)


def register(app: typer.Typer) -> None:
    """Add the ``motor`` command to ``app``."""
    app.command("motor")(motor)
