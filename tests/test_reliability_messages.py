"""Issue 27: every refusal names its cause and the fix (the unclear-message class).

Each case used to be blamed on the wrong cause (an inductance in the wrong unit as "mA?",
time in ms on the pole pairs or jitter) or, in the generated C, to accept a NaN start and
never recover.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest
from _helpers import run_cli

from mhe_qp.logio.logsim import simulate_drive_log
from mhe_qp.model.motor import MotorParams

COLS = ["t", "u_alpha", "u_beta", "i_alpha", "i_beta", "theta_e", "omega_e"]
MOTOR_TOML = "R = 1.9\nL = {L}\npsi_f = 0.1\npole_pairs = 4\n"


@pytest.fixture(scope="module")
def data() -> np.ndarray:
    log = simulate_drive_log(MotorParams(), 1000.0, 0.08, seed=1)
    return np.column_stack([log.t, log.u, log.i, log.theta_e, log.omega_e])


def write(path, arr):
    np.savetxt(path, arr, fmt="%.10g", delimiter=",", header=",".join(COLS), comments="")
    return path


def motor_file(tmp_path, L="0.003"):
    p = tmp_path / "motor.toml"
    p.write_text(MOTOR_TOML.format(L=L))
    return str(p)


def check(tmp_path, capsys, arr, L="0.003"):
    log = write(tmp_path / "log.csv", arr)
    code, _, err = run_cli(["log", "check", str(log), "--motor", motor_file(tmp_path, L)], capsys)
    assert code == 2, err
    return err


def test_inductance_in_mh_written_as_h_is_named(tmp_path, capsys, data):
    err = check(tmp_path, capsys, data, L="3.0")
    assert "error: inductance:" in err and "mH written as H" in err and "L = 0.003 H" in err
    assert "mA" not in err


@pytest.mark.parametrize(("unit", "factor"), [("ms", 1e3), ("µs", 1e6)])
def test_time_unit_is_named_not_pole_pairs_or_jitter(tmp_path, capsys, data, unit, factor):
    arr = data.copy()
    arr[:, 0] *= factor
    err = check(tmp_path, capsys, arr)
    assert f"t looks like {unit}" in err
    assert "pole" not in err and "jitter" not in err


def test_time_in_ticks_is_named(tmp_path, capsys, data):
    arr = data.copy()
    arr[:, 0] = np.round(arr[:, 0] * 1e4)
    err = check(tmp_path, capsys, arr)
    assert "tick count" in err and "pole" not in err


def test_current_in_ma_is_named(tmp_path, capsys, data):
    arr = data.copy()
    arr[:, 3:5] *= 1e3
    err = check(tmp_path, capsys, arr)
    assert "error: current-unit:" in err and "look like mA" in err


def test_voltage_in_mv_is_named(tmp_path, capsys, data):
    arr = data.copy()
    arr[:, 1:3] *= 1e3
    err = check(tmp_path, capsys, arr)
    assert "error: voltage-unit:" in err and "u looks like mV" in err


def test_estimate_error_says_how_to_go_on(tmp_path, capsys, data):
    arr = data.copy()
    arr[:, 1:3] *= 1e-3
    log = write(tmp_path / "kv.csv", arr)
    argv = ["estimate", "-i", str(log), "-o", str(tmp_path / "o.csv"), "--motor"]
    code, _, err = run_cli([*argv, motor_file(tmp_path)], capsys)
    (line,) = [x for x in err.splitlines() if x.startswith("mhe-qp: error:")]
    assert code == 2 and "kV" in line and "--no-check" in line


# ---------------------------------------------------------------------- the generated C
DRIVER = r"""
#include <math.h>
#include <stdio.h>
#include "mhe.h"
int main(void)
{
    mhe_state s;
    mhe_real i[2] = {0.1f, 0.2f}, u[2] = {1.0f, 2.0f}, th = 0, om = 0;
    int k, st = 0;
    int a = mhe_init(&s, (mhe_real)NAN, 0);
    int b = mhe_init(&s, 0, (mhe_real)(2.0 * MHE_OMEGA_MAX));
    int c = mhe_init(NULL, 0, 0);
    int d = mhe_restart(&s, (mhe_real)INFINITY, 0);
    int e = mhe_step(NULL, i, u, &th, &om);
    int f = mhe_step(&s, NULL, u, &th, &om);
    long g = mhe_run(&s, -1, i, u, NULL, NULL, NULL);
    int h = mhe_init(&s, 0.3f, 100.0f);
    (void)mhe_init(&s, (mhe_real)NAN, (mhe_real)NAN); /* refused, started at 0, 0 */
    for (k = 0; k < 50; ++k) st = mhe_step(&s, i, u, &th, &om);
    printf("%d %d %d %d %d %d %ld %d %d %d\n", a, b, c, d, e, f, g, h, st,
           isfinite(th) && isfinite(om));
    return 0;
}
"""


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
@pytest.mark.parametrize("formulation", ["condensed", "nonlinear"])
def test_c_entry_points_refuse_bad_arguments_and_recover(tmp_path, capsys, formulation):
    pkg = tmp_path / "pkg"
    code, _, err = run_cli(["codegen", "--formulation", formulation, "--out", str(pkg)], capsys)
    assert code == 0, err
    (pkg / "t.c").write_text(DRIVER)
    srcs = ["t.c", "mhe.c", "mhe_casadi.c"]
    flags = ["-std=c99", "-O1", "-Wall", "-Wextra", "-Werror", "-pedantic"]
    subprocess.run(["cc", *flags, *srcs, "-lm", "-o", "t"], cwd=pkg, check=True)
    out = subprocess.run(["./t"], cwd=pkg, capture_output=True, text=True, check=True).stdout
    *refused, ok, last_status, finite = (int(x) for x in out.split())
    assert refused == [-5] * 7, out
    assert ok == 0 and last_status != -5 and finite == 1, out


@pytest.mark.parametrize("cmd", [["log", "simulate", "-o", "-"], ["estimate", "-o", "o.csv"]])
@pytest.mark.parametrize("vdc", ["0", "nan"])
def test_vdc_out_of_range_names_the_range(tmp_path, capsys, data, cmd, vdc):
    extra = ["-i", str(write(tmp_path / "log.csv", data))] if cmd[0] == "estimate" else []
    code, _, err = run_cli([*cmd, *extra, "--vdc", vdc], capsys)
    assert code == 2 and "--vdc must be the DC-link voltage, above 0" in err, err


def test_mat_matrix_instead_of_a_column_is_named(tmp_path, capsys):
    import scipy.io

    p = tmp_path / "log.mat"
    scipy.io.savemat(p, {"t": np.ones((3, 3)), "u_alpha": np.ones(3)})
    code, _, err = run_cli(["estimate", "-i", str(p), "-o", str(tmp_path / "o.csv")], capsys)
    assert code == 2 and "variable 't' is a 3×3 matrix" in err, err
