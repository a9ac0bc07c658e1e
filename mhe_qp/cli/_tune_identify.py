"""The body of ``mhe-qp tune --identify``: R, L, psi_f by least squares, as a motor table."""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["identify_and_report"]


def identify_and_report(
    log, cfg, out: Path, input: Path, window: int | None, motor_from: str
) -> None:
    """Identify R, L and psi_f on a sensored log, write the motor table and print the table.

    Parameters
    ----------
    log : Log
        The sensored log, with truth (theta_e in rad, omega_e in rad/s).
    cfg : EstimatorConfig
        The start configuration; its motor is the one compared against and completed.
    out
        Motor table (TOML) to write.
    input
        The log's path, named in the table and the file.
    window
        Samples per least-squares window (``None``: about a quarter turn).
    motor_from
        Where ``cfg``'s motor came from, written into the file's first line.
    """
    from rich.console import Console
    from rich.table import Table

    from mhe_qp.logio.atomic import write_text
    from mhe_qp.studies.identify import identify_motor, motor_toml

    assert log.theta_e is not None and log.omega_e is not None
    r = identify_motor(log.i, log.u, log.theta_e, log.omega_e, log.ts, window=window)
    text = motor_toml(r, cfg.motor, source=str(input))
    write_text(out, f"# motor: pole_pairs, J, rated_rpm from {motor_from}\n" + text)
    t = Table(title=f"mhe-qp tune --identify: {input.name}", header_style="bold")
    for col in ("parameter", "estimate", "std error", "relative", "start config"):
        t.add_column(col, justify="left" if col == "parameter" else "right")
    for name, unit, v, se, v0 in (
        ("R", "Ω", r.R, r.se_R, cfg.motor.R),
        ("L", "H", r.L, r.se_L, cfg.motor.L),
        ("psi_f", "Wb", r.psi_f, r.se_psi_f, cfg.motor.psi_f),
    ):
        t.add_row(f"{name} ({unit})", f"{v:.6g}", f"{se:.3g}", f"{se / abs(v):.2%}", f"{v0:g}")
    console = Console(width=120) if not Console().is_terminal else Console()
    console.print(t)
    console.print(
        f"{r.rows // 2} windows of {r.window} samples; residual rms {r.residual_rms_v:.4g} V;"
        f" condition {r.condition:.3g}"
    )
    from mhe_qp.studies.motor_changes import change_lines, with_identified

    new = with_identified(cfg.motor, {"R": r.R, "L": r.L, "psi_f": r.psi_f})
    how = dict.fromkeys(("R", "L", "psi_f"), "least squares on the sensored log")
    for line in change_lines(cfg.motor, new, how, source=motor_from):
        console.print(line, highlight=False)
    console.print(f"wrote {out}")
    sys.stdout.flush()
