"""The φ-form MHE's tables: ``[pll]`` (angle output and speed tracking) and ``[arrival]``."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from mhe_qp.estimators.config_base import Diag4, Frequency, PosDiag4, Positive, Section, meta

__all__ = ["ArrivalConfig", "PllConfig"]


class PllConfig(Section):
    """Angle and speed after the MHE: the type-2 PLL and the branch (sign) logic.

    Attributes
    ----------
    speed_bandwidth_hz : float
        Natural frequency of the speed PLL (Hz), damping 1.
    sign_band : float
        Speed (electrical rad/s) that |φ̂| and |ω̂| must both exceed for the sign of ω̂ to
        correct the angle branch θ ∈ {ψ, ψ + π} (15 rad/s = 36 rpm at 4 pole pairs).
    sign_hold_s : float
        Time the branch must disagree with the sign of ω̂ before it flips (s).
    angle_output : {"pll", "mhe", "type3"}
        θ̂ from the type-2 PLL (filtered), the MHE's newest state (the paper's), or a type-3
        tracking loop (angle, speed and acceleration; no lag in a constant acceleration,
        which the type-2 PLL follows α/ω_n² behind); ``type3`` replaces the type-2 PLL for
        ω̂ too.
    type3_bandwidth_hz : float
        ``type3``: natural frequency f of the tracking loop at and above
        ``type3_full_speed`` (Hz), its three poles at s = −2πf.
    type3_full_speed : float
        ``type3``: |φ̂| (electrical rad/s) from which the full bandwidth applies; below it the
        natural frequency falls in proportion to |φ̂| (the window angle's noise grows as
        1/|φ̂|), down to ``type3_min_bandwidth_hz``; below ``sign_band`` the loop coasts on
        its speed and acceleration (no correction: the window angle is noise there).
    type3_min_bandwidth_hz : float
        ``type3``: the lowest natural frequency (Hz).
    """

    speed_bandwidth_hz: Frequency = Field(
        40.0,
        **meta("Speed PLL natural frequency (Hz), default 40.", flag="--speed-bandwidth", order=6),
    )
    sign_band: Annotated[float, Field(gt=0.0, le=1e6, allow_inf_nan=False)] = 15.0
    sign_hold_s: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 5e-3
    angle_output: Literal["pll", "mhe", "type3"] = Field(
        "pll",
        **meta(
            "θ from the PLL ('pll', default), the MHE ('mhe') or a type-3 loop ('type3').",
            flag=True,
            order=7,
        ),
    )
    type3_bandwidth_hz: Frequency = 80.0
    type3_full_speed: Annotated[float, Field(gt=0.0, le=1e6, allow_inf_nan=False)] = 200.0
    type3_min_bandwidth_hz: Frequency = 25.0


class ArrivalConfig(Section):
    """Arrival cost of the MHE.

    Attributes
    ----------
    mode : {"fixed", "kalman"}
        The formulation's fixed weights, or W = r·P⁻¹ from the Kalman covariance recursion
        (Rao, Rawlings & Lee 2001; needs a formulation with a full arrival matrix,
        ``condensed-kf``).
    q_diag : 4 floats
        Process noise per step, diag over [i_α, i_β, φ1, φ2] (A², A², (rad/s)², (rad/s)²):
        the best of a grid at 170 rpm, FCS-MPC, seed 1 (formulations/README.md).
    r_var : float
        Current measurement variance (A²): 0.02 A noise.
    p0_diag : 4 floats
        Covariance of the first window's prior, units as ``q_diag``.
    """

    mode: Literal["fixed", "kalman"] = "fixed"
    q_diag: Diag4 = (1e-6, 1e-6, 1e-4, 1e-4)
    r_var: Positive = 4e-4
    p0_diag: PosDiag4 = (1e-2, 1e-2, 1e4, 1e4)
