"""The per-period inverter model fitted to a standstill commissioning log.

:func:`~mhe_qp.studies.commissioning.fit_standstill` fits a smooth V–I curve per phase to the
steps' means; this module fits the physical model of
:func:`mhe_qp.model.inverter_period.applied_voltage` — the dead time t_d, the node
capacitance C_node, the devices' constant drop V_0 and R — to the same steps, period by
period: for each DC step's measuring window, the mean of the model's applied αβ voltage
(from the logged duties and currents, the sensor offsets measured with the PWM off removed)
must equal R ī + L Δi / Δt (standstill: no back-EMF). The dead time and the drop differ in
how they go through zero current — the dead time over the edges' currents, rounded by
C_node V_dc / t_d; the drop over the ripple — which the plan's small steps and the phases
90° from a step's direction (zero current) show. The devices' resistance and R add up at
DC: r is the inverter file's device resistance and R takes the rest.

Nonlinear least squares (:func:`scipy.optimize.least_squares`) from the V–I curve's values;
the parameters' standard errors come from the Jacobian at the solution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from mhe_qp.errors import InvalidDataError
from mhe_qp.logio.phases import clarke, inverse_clarke
from mhe_qp.model.inverter_period import PeriodInverter, applied_voltage
from mhe_qp.studies.commissioning import CommissioningFit, PlanStep

__all__ = [
    "PeriodFit",
    "add_period_model",
    "commissioned_keys",
    "fit_period_inverter",
    "period_fields",
    "raw_drive_columns",
    "sensor_zero_and_gains",
]

_MIN_ROWS = 8


@dataclass(frozen=True)
class PeriodFit:
    """Result of :func:`fit_period_inverter`.

    Attributes
    ----------
    inverter : PeriodInverter
        The fitted model (t_d s, C_node F, V_0 V; r Ω from the inverter file).
    R : float
        Motor resistance per phase (Ω).
    se : dict of str → float
        Standard errors of ``dead_time`` (s), ``c_node`` (F), ``v_drop`` (V), ``R`` (Ω).
    residual_rms_v : float
        RMS of the steps' residual voltages (V).
    steps : int
        DC steps used.
    """

    inverter: PeriodInverter
    R: float
    se: dict
    residual_rms_v: float
    steps: int


def _windows(t: np.ndarray, steps: list[PlanStep]) -> list[tuple[int, int, PlanStep]]:
    """Row ranges of the dc steps' measuring windows."""
    out = []
    for s in steps:
        if s.mode != "dc":
            continue
        a, b = np.searchsorted(t, [s.t_start + s.settle_s, s.t_end - 1e-12], side="left")
        if b - a >= _MIN_ROWS:
            out.append((int(a), int(b), s))
    return out


def _slope(x: np.ndarray, ts: float) -> np.ndarray:
    """Least-squares slope of each column of x over its rows (units of x per s)."""
    k = np.arange(x.shape[0], dtype=float)
    k -= k.mean()
    return (k @ (x - x.mean(axis=0))) / (float(k @ k) * ts)


def fit_period_inverter(
    t: np.ndarray,
    d_abc: np.ndarray,
    i_abc: np.ndarray,
    v_dc: np.ndarray | float,
    steps: list[PlanStep],
    *,
    ts: float,
    inductance: float,
    curve: CommissioningFit,
    r_device: float = 0.0,
) -> PeriodFit:
    """Fit the per-period inverter model to a standstill commissioning log.

    Parameters
    ----------
    t : ndarray (n,)
        Log times on the plan's clock (s).
    d_abc : ndarray (n, 3)
        Duties as loaded, applied over [t_k, t_{k+1}).
    i_abc : ndarray (n, 3)
        Phase currents as sampled (A); the common mode is removed and the offsets of
        ``curve`` subtracted.
    v_dc : float or ndarray (n,)
        DC-link voltage (V).
    steps : list of PlanStep
        The plan the log followed.
    ts : float
        PWM period = sample time (s).
    inductance : float
        Phase inductance L (H), for the ripple.
    curve : CommissioningFit
        The V–I curve fitted to the same log (:func:`~mhe_qp.studies.commissioning.fit_standstill`):
        the start values and the sensors' offsets.
    r_device : float
        The devices' resistance (Ω) from the inverter file (R takes the rest).

    Returns
    -------
    PeriodFit

    Raises
    ------
    InvalidDataError
        With fewer than 6 dc steps in the log.
    """
    t = np.asarray(t, dtype=float)
    n = t.size
    vdc = np.broadcast_to(np.asarray(v_dc, dtype=float), (n,))
    i_ab = np.column_stack(clarke(*np.asarray(i_abc, dtype=float).T))
    if curve.i_offset is not None:
        i_ab = i_ab - np.array(clarke(*np.asarray(curve.i_offset, dtype=float)))
    i3 = np.column_stack(inverse_clarke(i_ab[:, 0], i_ab[:, 1]))
    wins = _windows(t, steps)
    if len(wins) < 6:
        raise InvalidDataError(f"the log covers {len(wins)} dc step(s); the fit needs at least 6")
    rows = np.concatenate([np.arange(a, b) for a, b, _ in wins])
    nxt = np.minimum(rows + 1, n - 1)
    d_w, i_w, i_n, v_w = np.asarray(d_abc, dtype=float)[rows], i3[rows], i3[nxt], vdc[rows]
    bounds = np.cumsum([0] + [b - a for a, b, _ in wins])
    i_mean = np.array([i_ab[a:b].mean(axis=0) for a, b, _ in wins])
    di_dt = np.array([_slope(i_ab[a:b], ts) for a, b, _ in wins])
    v_mean = float(np.mean(v_w))

    def model(p: np.ndarray) -> PeriodInverter:
        return PeriodInverter(
            dead_time=p[0] * 1e-6,
            c_node=math.exp(p[1]) * 1e-9,
            v0_fwd=p[2],
            v0_rev=p[2],
            r_fwd=r_device,
            r_rev=r_device,
        )

    def residual(p: np.ndarray) -> np.ndarray:
        u = applied_voltage(d_w, i_w, v_w, ts, inductance, model(p), i_next=i_n)
        u_mean = np.add.reduceat(u, bounds[:-1], axis=0) / np.diff(bounds)[:, None]
        return (u_mean - p[3] * i_mean - inductance * di_dt).ravel()

    v0 = float(np.mean(curve.v_err))
    i_c = max(0.5 * float(np.mean(curve.i_smooth)), 1e-6)
    td0 = max(v0, 0.0) * ts / v_mean
    c0 = max(i_c * max(td0, 1e-8) / v_mean, 1e-12)
    start = np.array([td0 * 1e6, math.log(c0 * 1e9), 0.0, curve.R + r_device])
    lo = np.array([0.0, math.log(1e-4), 0.0, 0.0])
    hi = np.array([0.25 * ts * 1e6, math.log(1e3), 10.0, np.inf])
    sol = least_squares(residual, np.clip(start, lo, hi), bounds=(lo, hi), x_scale="jac")
    r = sol.fun
    dof = max(r.size - sol.x.size, 1)
    s2 = float(r @ r) / dof
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * s2
        se_p = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        se_p = np.full(sol.x.size, np.inf)
    p = sol.x
    fit = model(p)
    return PeriodFit(
        inverter=fit,
        R=float(p[3] - r_device),
        se={
            "dead_time": float(se_p[0] * 1e-6),
            "c_node": float(fit.c_node * se_p[1]),
            "v_drop": float(se_p[2]),
            "R": float(se_p[3]),
        },
        residual_rms_v=math.sqrt(float(r @ r) / r.size),
        steps=len(wins),
    )


def period_fields(fit: PeriodFit, *, r_total_device: float, r_motor: float, inductance: float):
    """The inverter file's ``period_*`` keys for a fit (dict, SI units).

    Parameters
    ----------
    fit : PeriodFit
    r_total_device : float
        The devices' resistance the fit assumed (Ω).
    r_motor : float
        The R of the motor file the estimator will use (Ω): ``period_r`` is what the
        commissioning's total resistance has beyond it.
    inductance : float
        The L the fit used for the ripple (H).
    """
    inv = fit.inverter
    return {
        "period_dead_time": float(inv.dead_time),
        "period_c_node": float(inv.c_node),
        "period_v_drop": float(inv.v0_fwd),
        "period_r": float(fit.R + r_total_device - r_motor),
        "period_inductance": float(inductance),
    }


def raw_drive_columns(path, rename: dict[str, str] | None = None) -> dict[str, np.ndarray] | None:
    """``t, d_a, d_b, d_c, i_a, i_b, i_c`` (+ ``v_dc``) of a CSV drive log, or None.

    For the per-period fit, after the log has passed the readers' checks: None when the log
    has no duties or no phase currents, or is not delimited text. ``i_c`` is −i_a − i_b when
    the log has two phases; ``three_sensors`` says whether it had three.
    """
    import pyarrow.csv as pacsv

    name = str(path).lower()
    if not name.endswith((".csv", ".csv.gz", ".txt", ".tsv")):
        return None
    try:
        table = pacsv.read_csv(str(path))
    except Exception:  # the fit is optional: an unreadable table skips it
        return None
    cols = {c.lower(): c for c in table.column_names}
    for canon, given in (rename or {}).items():
        if given.lower() in cols:
            cols[canon] = cols[given.lower()]
    need = ("t", "d_a", "d_b", "d_c", "i_a", "i_b")
    if not all(c in cols for c in need):
        return None
    out = {c: table.column(cols[c]).to_numpy().astype(float) for c in need}
    three = "i_c" in cols
    out["i_c"] = (
        table.column(cols["i_c"]).to_numpy().astype(float) if three else -out["i_a"] - out["i_b"]
    )
    out["three_sensors"] = three
    if "v_dc" in cols:
        out["v_dc"] = table.column(cols["v_dc"]).to_numpy().astype(float)
    return out


def commissioned_keys(
    t: np.ndarray,
    d_abc: np.ndarray,
    i_abc: np.ndarray,
    v_dc: np.ndarray | float,
    steps: list[PlanStep],
    *,
    ts: float,
    motor,
    curve: CommissioningFit,
    r_device: float,
    r_motor: float,
    three_sensors: bool,
) -> tuple[dict, PeriodFit, tuple | None]:
    """The inverter file's keys a standstill log gives beyond the V–I curve.

    The per-period model (:func:`fit_period_inverter` with the motor's L, ``period_*``
    through :func:`period_fields`, ``period_r`` against ``r_motor``) and, from three sensors,
    their zero and relative gains (:func:`sensor_zero_and_gains`, ``i_offset`` and
    ``i_gain``). Returns the keys, the fit and the sensors' (zero, gains) or None.
    """
    pf = fit_period_inverter(
        t, d_abc, i_abc, v_dc, steps, ts=ts, inductance=motor.L, curve=curve, r_device=r_device
    )
    keys = period_fields(pf, r_total_device=r_device, r_motor=r_motor, inductance=motor.L)
    sensors = sensor_zero_and_gains(t, i_abc, steps) if three_sensors else None
    if sensors is not None:
        keys.update(i_offset=list(sensors[0]), i_gain=list(sensors[1]))
    return keys, pf, sensors


def add_period_model(
    fitted,
    log_path,
    rename: dict[str, str] | None,
    steps: list[PlanStep],
    curve: CommissioningFit,
    motor,
    *,
    motor_given: bool,
    motor_written: bool,
) -> tuple[object, list[str]]:
    """The commissioned inverter file with the per-period model, and its note lines.

    ``fitted`` (an :class:`~mhe_qp.model.inverter.InverterParams` with the V–I curve) gains
    the ``period_*`` keys when the log has duties and phase currents and the motor (its L,
    for the ripple) was given; otherwise it is returned as it is, with a line that says why.
    ``period_r`` is taken against the R the estimator will use: the fitted R when the motor
    file is written with it (``motor_written``), else the given motor's.
    """
    if not motor_given:
        return fitted, ["no per-period model: give --motor (its L sets the PWM ripple)"]
    raw = raw_drive_columns(log_path, rename)
    if raw is None:
        return fitted, [
            "no per-period model: the log has no duties d_a, d_b, d_c with phase currents"
        ]
    t = raw["t"]
    ts = float(np.median(np.diff(t)))
    vdc = raw.get("v_dc", fitted.v_dc)
    if vdc is None:
        return fitted, [
            "no per-period model: no DC-link voltage (a v_dc column or v_dc in the file)"
        ]
    d = np.column_stack([raw["d_a"], raw["d_b"], raw["d_c"]])
    i = np.column_stack([raw["i_a"], raw["i_b"], raw["i_c"]])
    r_motor = curve.R if motor_written else motor.R
    keys, pf, sensors = commissioned_keys(
        t, d, i, vdc, steps, ts=ts, motor=motor, curve=curve,
        r_device=fitted.device_drop()[1], r_motor=r_motor, three_sensors=raw["three_sensors"],
    )  # fmt: skip
    se = pf.se
    note = [
        f"per-period model: t_d {pf.inverter.dead_time * 1e6:.4g} "
        f"± {se['dead_time'] * 1e6:.2g} µs, "
        f"C_node {pf.inverter.c_node * 1e9:.4g} ± {se['c_node'] * 1e9:.2g} nF, "
        f"V_0 {pf.inverter.v0_fwd:.4g} ± {se['v_drop']:.2g} V, "
        f"residual {pf.residual_rms_v:.3g} V "
        f"over {pf.steps} steps; period_r against R = {r_motor:.6g} Ω"
    ]
    if sensors is not None:
        gains = ", ".join(f"{g:.4f}" for g in sensors[1])
        note.append(f"three current sensors: relative gains {gains} (zero-sum test)")
    return fitted.replace(**keys), note


def sensor_zero_and_gains(
    t: np.ndarray, i_abc: np.ndarray, steps: list[PlanStep]
) -> tuple[tuple[float, float, float], tuple[float, float, float]] | None:
    """Three current sensors' zero and relative gains, from a standstill commissioning log.

    The zero is each phase's mean with the PWM off (the plan's ``off`` step). The gains
    follow from the three currents summing to zero in a star-connected motor: with
    m_x = g_x i_x + o_x, every dc step's means satisfy Σ_x (m_x − o_x) / g_x = 0, a
    homogeneous linear system in c_x = 1 / g_x whose least-squares solution is the smallest
    right singular vector. Only the ratios are determined; they are scaled to a mean gain
    of 1 (a common gain error scales every current alike and is R's and L's to absorb).

    Parameters
    ----------
    t : ndarray (n,)
        Log times on the plan's clock (s).
    i_abc : ndarray (n, 3)
        The three phase currents as sampled (A).
    steps : list of PlanStep

    Returns
    -------
    ((o_a, o_b, o_c), (g_a, g_b, g_c)) or None
        Offsets (A) and relative gains (-); None without an ``off`` step or with fewer than
        three dc steps.
    """
    t = np.asarray(t, dtype=float)
    i_abc = np.asarray(i_abc, dtype=float)
    off = [s for s in steps if s.mode == "off"]
    if not off:
        return None
    a, b = np.searchsorted(t, [off[0].t_start + off[0].settle_s, off[0].t_end - 1e-12])
    if b - a < _MIN_ROWS:
        return None
    zero = i_abc[a:b].mean(axis=0)
    rows = [i_abc[a0:b0].mean(axis=0) - zero for a0, b0, _ in _windows(t, steps)]
    if len(rows) < 3:
        return None
    _, _, vt = np.linalg.svd(np.array(rows))
    c = vt[-1] / np.mean(vt[-1])
    if not np.all(c > 0.0):
        return None
    gains = 1.0 / c
    gains = gains / np.mean(gains)
    return tuple(float(x) for x in zero), tuple(float(x) for x in gains)
