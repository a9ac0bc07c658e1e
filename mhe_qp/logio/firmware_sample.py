"""A firmware-style drive log: duties, DC link and phase currents, from a simulated drive.

:func:`firmware_log` takes a log of :func:`mhe_qp.logio.logsim.simulate_drive_log` (the
voltage the motor received, the sampled currents, the truth) and writes what a drive's
firmware with an uncompensated dead time and a plain device drop would have logged for that
run: per period the pole voltages the motor received (common mode free) plus the inverter's
error Δv_x = (t_d V_dc / T_s + v_drop)·sgn(i_x) + r_dev·i_x, taken at the mean of the two
sampled currents of the period (DESIGN §8; plain signs, no ripple), shifted by min-max
injection and divided by V_dc into duties d_x ∈ [0, 1]. Only the firmware's voltage is
reconstructed: the currents and the truth are the simulation's. The phase currents are
``i_a, i_b`` (two sensors) or ``i_a, i_b, i_c``.

The shipped sample ``mhe_qp/data/sample_firmware_log.csv`` is made by::

    python -m mhe_qp.logio.firmware_sample -o mhe_qp/data/sample_firmware_log.csv

(the paper's motor, the sample log's speed profile 500 → 1000 rpm at 0.1 s, 1 N·m, 0.25 s,
T_s = 100 µs, V_dc = 311 V, dead time 2 µs, seed 0; the inverter file
``mhe_qp/data/sample_inverter.toml`` describes it).
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import numpy as np

from mhe_qp.logio.phases import inverse_clarke

__all__ = ["SAMPLE_SETTINGS", "firmware_log", "firmware_log_csv", "main"]

#: How the shipped sample is made (simulate_drive_log arguments and the inverter's).
SAMPLE_SETTINGS = {
    "speed_rpm": [(0.0, 500.0), (0.1, 500.0), (0.1001, 1000.0)],
    "duration": 0.25,
    "load_nm": 1.0,
    "noise_std": 0.01,
    "vdc": 311.0,
    "dead_time": 2e-6,
    "seed": 0,
}


def firmware_log(
    log,
    *,
    v_dc: float,
    dead_time: float,
    v_drop: float = 0.0,
    r_dev: float = 0.0,
    three_phases: bool = False,
) -> dict[str, np.ndarray]:
    """The firmware's columns for a simulated drive log.

    Parameters
    ----------
    log : DriveLog
        From :func:`mhe_qp.logio.logsim.simulate_drive_log` (u: the applied average voltage).
    v_dc : float
        DC-link voltage (V).
    dead_time : float
        The inverter's dead time (s), not compensated by the firmware.
    v_drop : float
        Constant device drop (V).
    r_dev : float
        Device resistance (Ω).
    three_phases : bool
        Log ``i_c`` too.

    Returns
    -------
    dict of ndarray
        ``t, i_a, i_b[, i_c], d_a, d_b, d_c, v_dc, theta_e, omega_e``; the last row's duties
        use the last current only.
    """
    i = np.asarray(log.i, dtype=float)
    u = np.asarray(log.u, dtype=float)
    i_mid = i.copy()
    i_mid[:-1] = 0.5 * (i[:-1] + i[1:])
    ph_i = inverse_clarke(i_mid[:, 0], i_mid[:, 1])
    ph_u = inverse_clarke(u[:, 0], u[:, 1])
    v_err = dead_time * v_dc / log.ts + v_drop
    cmd = [v + v_err * np.sign(x) + r_dev * x for v, x in zip(ph_u, ph_i, strict=True)]
    v0 = -0.5 * (np.maximum.reduce(cmd) + np.minimum.reduce(cmd))
    duties = [np.clip(0.5 + (c + v0) / v_dc, 0.0, 1.0) for c in cmd]
    a, b, c = inverse_clarke(i[:, 0], i[:, 1])
    out = {"t": np.asarray(log.t), "i_a": a, "i_b": b}
    if three_phases:
        out["i_c"] = c
    out.update(d_a=duties[0], d_b=duties[1], d_c=duties[2], v_dc=np.full(i.shape[0], v_dc))
    out.update(theta_e=np.asarray(log.theta_e), omega_e=np.asarray(log.omega_e))
    return out


def firmware_log_csv(cols: dict[str, np.ndarray]) -> bytes:
    """CSV bytes of a log's columns (name → array; a header line, 10 significant digits).

    :func:`firmware_log`'s, and the switching-level and commissioning logs' writers'.
    """
    buf = io.BytesIO()
    np.savetxt(
        buf,
        np.column_stack(list(cols.values())),
        fmt="%.10g",
        delimiter=",",
        header=",".join(cols),
        comments="",
    )
    return buf.getvalue()


def main(argv: list[str] | None = None) -> None:
    """Write the sample firmware log (``-o PATH``), as the module docstring says."""
    from mhe_qp.logio.atomic import write_bytes
    from mhe_qp.logio.logsim import simulate_drive_log
    from mhe_qp.model.motor import MotorParams

    ap = argparse.ArgumentParser(description="Write the sample firmware log.")
    ap.add_argument("-o", "--out", required=True, type=Path)
    args = ap.parse_args(argv)
    s = SAMPLE_SETTINGS
    log = simulate_drive_log(
        MotorParams(),
        s["speed_rpm"],
        s["duration"],
        load_nm=s["load_nm"],
        noise_std=s["noise_std"],
        vdc=s["vdc"],
        seed=s["seed"],
    )
    cols = firmware_log(log, v_dc=s["vdc"], dead_time=s["dead_time"])
    write_bytes(args.out, firmware_log_csv(cols))
    v_err = s["dead_time"] * s["vdc"] / log.ts
    print(f"wrote {args.out}: {log.t.size} rows, dead-time error voltage {v_err:.4g} V")


if __name__ == "__main__":  # pragma: no cover
    main()
