"""The battery picture: a panel per case, bars coloured by estimator family, the best starred."""

from __future__ import annotations

import math

import pytest
from matplotlib.colors import to_hex
from mhe_qp.scenarios.battery_plot import FAMILIES, battery_figure, family

_NAMES = [
    "EKF (tuned)",
    "paper MHE N=2, PLL angle",
    "speed MHE N=2 (default)",
    "flux observer (Hinkkanen 2018)",
    "mine",
    "my file",
]
#: case → θ rms per estimator (electrical °), its best, the bound.
_CASES = {
    "170 rpm": ([0.04, 0.09, 0.03, 9.1, 0.05, 0.6], "speed MHE N=2 (default)", 0.002),
    "dead time 2 µs, 300 rpm": (
        [18.5, 0.47, 3.4, 40.4, math.nan, 0.5],
        "paper MHE N=2, PLL angle",
        None,
    ),
    "70 rpm, rotor 143° off": (
        [30.1, 0.24, 0.06, 30.3, 0.07, 7.0],
        "speed MHE N=2 (default)",
        0.03,
    ),
}


def _result() -> dict:
    cases = []
    for name, (rms, best, bound) in _CASES.items():
        ests = {
            n: {"theta_rms": r, "theta_max": 3.0 * r}
            for n, r in zip(_NAMES, rms, strict=True)
            if not math.isnan(r)  # an estimator a case did not run has no entry
        }
        cases.append(
            {
                "name": name,
                "estimators": ests,
                "best": best,
                "bound": {"theta_rms": bound} if bound else None,
            }
        )
    peers = {"flux observer (Hinkkanen 2018)": "mhe_qp.estimators.peers.FluxObserver"}
    configs = {"my file": {"kind": "mhe", "mhe": {"formulation": "condensed"}}}
    return {
        "estimators": _NAMES,
        "cases": cases,
        "peers": peers,
        "configs": configs,
        "seeds": [1, 2],
    }


def test_families_of_the_battery_estimators():
    res = _result()
    got = [family(n, res) for n in _NAMES]
    assert got == [
        "EKF",
        "φ-form MHE (paper)",
        "speed-state MHE",
        "peer observer",
        "other",
        "φ-form MHE (paper)",
    ]
    res["configs"]["my file"] = {"kind": "ekf"}
    assert family("my file", res) == "EKF"
    res["configs"]["my file"] = {"kind": "mhe", "mhe": {"formulation": "nonlinear"}}
    assert family("my file", res) == "speed-state MHE"
    assert len(set(FAMILIES.values())) == len(FAMILIES)  # one colour per family


def test_one_panel_per_case_in_electrical_degrees_on_a_log_scale(tmp_path):
    import matplotlib.pyplot as plt

    res = _result()
    fig = battery_figure(res)
    try:
        panels = [ax for ax in fig.axes if ax.get_visible() and ax.axison]
        assert [ax.get_title() for ax in panels] == list(_CASES)
        for ax, (rms, best, bound) in zip(panels, _CASES.values(), strict=True):
            assert ax.get_xscale() == "log"
            assert ax.get_xlim() == pytest.approx((0.001, 180.0))
            assert "electrical °" in ax.get_xlabel()
            bars = ax.patches[: len(_NAMES)]
            ends = [b.get_x() + b.get_width() for b in bars]
            for end, r in zip(ends, rms, strict=True):  # a bar ends at the θ rms
                assert end == pytest.approx(r if not math.isnan(r) else 0.001)
            colours = [to_hex(b.get_facecolor()) for b in bars]
            assert colours == [FAMILIES[family(n, res)] for n in _NAMES]
            (star,) = [c for c in ax.collections if c.get_gid() == "best"]
            x, y = star.get_offsets()[0]
            assert round(y) == _NAMES.index(best)
            assert x == pytest.approx(rms[_NAMES.index(best)])
            dashed = [ln for ln in ax.lines if ln.get_linestyle() == "--"]
            assert [ln.get_xdata()[0] for ln in dashed] == ([bound] if bound else [])
        labels = [t.get_text() for t in panels[0].get_yticklabels()]
        assert labels == _NAMES  # the same rows, in the same order, in every panel
        path = tmp_path / "battery.png"
        fig.savefig(path, dpi=40, format="png")
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    finally:
        plt.close(fig)
