"""Issue 27, silent and wrong: every command says what it assumed and honours what it was asked.

The motor: without ``--motor`` one warning line says the paper's motor is used, and every
JSON result (and tune's and identify's files) records the motor and where it came from;
``--set 'motor={R=0.5}'`` changes R of the motor given, nothing else. The output's format:
``-o`` with ``.parquet``, ``.csv.gz``, ``.feather``, ``.mat`` writes that format, another
suffix is refused with the list; an input whose bytes are another format than its name says
is refused naming what it is. ``log simulate`` keeps every row within its voltage limit.
"""

from __future__ import annotations

import gzip
import json
import math
import sys

import numpy as np
import pytest
from _helpers import run_cli

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

MOTOR = "R = 2.1\nL = 0.0031\npsi_f = 0.11\npole_pairs = 4\n"
WARNING = "the paper's built-in motor is used"


@pytest.fixture
def files(tmp_path, capsys):
    """A short log of the motor in ``motor.toml`` (with truth), in tmp_path."""
    (tmp_path / "motor.toml").write_text(MOTOR)
    log = tmp_path / "log.csv"
    code, _, err = run_cli(
        ["log", "simulate", "--duration", "0.15", "--motor", tmp_path / "motor.toml", "-o", log],
        capsys,
    )
    assert code == 0, err
    return tmp_path


@pytest.fixture
def tune_log(files, capsys):
    """A log long enough to tune on (0.7 s: parts of it are scored after 0.1 s)."""
    log = files / "long.csv"
    argv = ["log", "simulate", "--duration", "0.7", "--motor", files / "motor.toml", "-o", log]
    code, _, err = run_cli(argv, capsys)
    assert code == 0, err
    return log


def _estimate(files, capsys, *extra):
    js = files / "e.json"
    argv = ["estimate", "-i", files / "log.csv", "--estimator", "ekf", "--json", js]
    code, _, err = run_cli([*argv, "--no-progress", *extra], capsys)
    return code, err, (json.loads(js.read_text()) if js.exists() else None)


# ---------------------------------------------------------------------- the motor
def test_estimate_without_motor_warns_once_and_the_json_says_built_in(files, capsys):
    code, err, doc = _estimate(files, capsys, "-o", files / "e.csv")
    assert code == 0, err
    assert err.count(WARNING) == 1
    assert doc["motor"]["source"] == "built-in default"
    assert (doc["motor"]["R"], doc["motor"]["L"], doc["motor"]["pole_pairs"]) == (1.9, 3e-3, 4)


def test_estimate_json_names_the_motor_file_and_its_values(files, capsys):
    m = files / "motor.toml"
    code, err, doc = _estimate(files, capsys, "-o", files / "e.csv", "--motor", m)
    assert code == 0, err
    assert WARNING not in err
    assert doc["motor"]["source"] == str(m)
    assert (doc["motor"]["R"], doc["motor"]["L"], doc["motor"]["psi_f"]) == (2.1, 0.0031, 0.11)


def test_compare_json_records_the_motor(files, capsys):
    js = files / "c.json"
    argv = ["compare", "--horizons", "1", "--solvers", "kkt", "--formulations", "paper"]
    code, _, err = run_cli([*argv, "--windows", "2", "--repeats", "1", "--json", js], capsys)
    assert code == 0, err
    assert err.count(WARNING) == 1
    doc = json.loads(js.read_text())
    assert doc["motor"]["source"] == "built-in default" and doc["motor"]["R"] == 1.9


def test_run_json_records_the_scenarios_motor(tmp_path, capsys):
    sc = tmp_path / "tiny.toml"
    sc.write_text(
        'name = "tiny"\n[motor]\nR = 2.0\n[drive]\nduration = 0.05\n'
        'speed_profile = [[0.0, 500.0]]\nstartup = "none"\n[run]\nclosing = "true"\n'
        '[metrics]\nwindow = [0.02, 0.05]\n[[estimators]]\nname = "ekf"\nkind = "ekf"\n'
    )
    js = tmp_path / "m.json"
    code, _, err = run_cli(["run", sc, "--json", js, "--quiet"], capsys)
    assert code == 0, err
    motor = json.loads(js.read_text())["motor"]
    assert motor["R"] == 2.0 and motor["source"] == f"{sc} [motor]"


def test_tune_takes_a_motor_and_its_result_says_where_the_motor_came_from(files, tune_log, capsys):
    out = files / "tuned.toml"
    m = files / "motor.toml"
    argv = ["tune", "-i", tune_log, "--estimator", "ekf", "--trials", "1", "-o", out]
    code, _, err = run_cli([*argv, "--no-progress", "--motor", m], capsys)
    assert code == 0, err
    assert WARNING not in err
    text = out.read_text()
    assert f"# motor: {m}" in text
    assert tomllib.loads(text)["motor"]["R"] == 2.1


def test_tune_without_motor_warns_and_its_result_says_built_in(files, tune_log, capsys):
    out = files / "tuned.toml"
    argv = ["tune", "-i", tune_log, "--estimator", "ekf", "--trials", "1", "-o", out]
    code, _, err = run_cli([*argv, "--no-progress"], capsys)
    assert code == 0, err
    assert err.count(WARNING) == 1
    assert "# motor: built-in default" in out.read_text()


def test_identify_output_says_where_the_pole_pairs_came_from(files, capsys):
    log, out = files / "varied.csv", files / "id.toml"
    speed = "0:300,0.05:300,0.1:1000,0.15:1000,0.2:-500,0.25:-500,0.3:800"
    argv = ["log", "simulate", "--speed", speed, "--duration", "0.3", "--load", "0.5"]
    code, _, err = run_cli([*argv, "--motor", files / "motor.toml", "-o", log], capsys)
    assert code == 0, err
    code, _, err = run_cli(["tune", "--identify", "-i", log, "-o", out], capsys)
    assert code == 0, err
    assert err.count(WARNING) == 1
    assert "built-in default" in out.read_text()


def test_set_motor_table_merges_into_the_motor_given(files, capsys):
    m = files / "motor.toml"
    code, out, err = run_cli(["config", "show", "--motor", m, "--set", "motor={R=0.5}"], capsys)
    assert code == 0, err
    motor = tomllib.loads(out)["motor"]
    assert (motor["R"], motor["L"], motor["psi_f"]) == (0.5, 0.0031, 0.11)


def test_log_simulate_without_motor_warns(tmp_path, capsys):
    code, _, err = run_cli(["log", "simulate", "--duration", "0.01", "-o", tmp_path / "l"], capsys)
    assert code == 0, err
    assert err.count(WARNING) == 1


# ---------------------------------------------------------------------- log simulate
def test_log_simulate_keeps_every_row_within_its_voltage_limit(tmp_path, capsys):
    out = tmp_path / "fast.csv"
    argv = ["log", "simulate", "--speed", "5000", "--duration", "0.02", "-o", out]
    code, _, err = run_cli(argv, capsys)
    assert code == 0, err
    data = np.genfromtxt(out, delimiter=",", names=True)
    limit = 311.0 / math.sqrt(3.0)
    assert np.hypot(data["u_alpha"], data["u_beta"]).max() <= limit * (1 + 1e-9)
    assert f"{limit:.1f} V" in err  # the limit it keeps is stated


# ---------------------------------------------------------------------- formats
@pytest.mark.parametrize(
    ("name", "read"),
    [
        ("e.parquet", lambda p: __import__("pyarrow.parquet").parquet.read_table(p).to_pydict()),
        ("e.feather", lambda p: __import__("pyarrow.feather").feather.read_table(p).to_pydict()),
        (
            "e.mat",
            lambda p: {
                k: v.ravel()
                for k, v in __import__("scipy.io").io.loadmat(p).items()
                if not k.startswith("__")
            },
        ),
        ("e.csv.gz", lambda p: np.genfromtxt(gzip.open(p), delimiter=",", names=True)),
    ],
)
def test_estimate_writes_the_format_its_output_is_named(files, capsys, name, read):
    code, err, _ = _estimate(files, capsys, "-o", files / "ref.csv")
    assert code == 0, err
    ref = np.genfromtxt(files / "ref.csv", delimiter=",", names=True)
    code, err, _ = _estimate(files, capsys, "-o", files / name)
    assert code == 0, err
    got = read(files / name)
    for col in ("t", "theta_hat", "omega_hat", "status"):
        assert np.allclose(np.asarray(got[col], float), ref[col], atol=1e-6), col


def test_estimate_refuses_an_output_format_it_does_not_write(files, capsys):
    code, err, _ = _estimate(files, capsys, "-o", files / "e.xlsx")
    assert code == 2 and err.count("\n") == 1, err
    assert ".xlsx" in err and ".parquet" in err and ".csv.gz" in err and ".mat" in err
    assert not (files / "e.xlsx").exists()


def test_a_gzip_log_named_csv_is_named_gzip(files, capsys):
    gz = files / "packed.csv"
    gz.write_bytes(gzip.compress((files / "log.csv").read_bytes()))
    code, _, err = run_cli(["estimate", "-i", gz, "-o", files / "e.csv"], capsys)
    assert code == 2 and err.count("\n") == 1, err
    assert "gzip data: name it packed.csv.gz" in err


def test_a_csv_named_parquet_is_named_text(files, capsys):
    pq = files / "log.parquet"
    pq.write_bytes((files / "log.csv").read_bytes())
    code, _, err = run_cli(["estimate", "-i", pq, "-o", files / "e.csv"], capsys)
    assert code == 2 and err.count("\n") == 1, err
    assert "text data, not Parquet" in err


# ---------------------------------------------------------------------- report
def test_report_counts_an_input_given_twice_once(tmp_path, capsys):
    spec = tmp_path / "spec.toml"
    spec.write_text(
        'mode = "grid"\nseed = 3\nduration = 0.12\n[conditions]\nspeed_rpm = 500.0\n'
        '[[estimators]]\nname = "EKF"\nkind = "ekf"\n'
    )
    res = tmp_path / "res"
    argv = ["sweep", spec, "--out", res, "--workers", "0", "--no-plots", "--no-progress"]
    code, _, err = run_cli(argv, capsys)
    assert code == 0, err
    html = tmp_path / "r.html"
    code, out, err = run_cli(["report", res, res / "summary.json", res, "-o", html], capsys)
    assert code == 0, err
    assert "; 1 sweep)" in out


# ---------------------------------------------------------------------- tune --storage
def test_tune_storage_refuses_a_study_made_for_another_log(files, tune_log, capsys):
    import optuna

    from mhe_qp.errors import InvalidParameterError
    from mhe_qp.estimators.config import EstimatorConfig
    from mhe_qp.logio.readers import read_log
    from mhe_qp.studies.tune import tune

    other = files / "other.csv"
    argv = ["log", "simulate", "--duration", "0.7", "--seed", "7", "--speed", "700", "-o", other]
    assert run_cli(argv, capsys)[0] == 0
    storage = optuna.storages.InMemoryStorage()  # what --storage opens, without the database
    start = EstimatorConfig(kind="ekf")
    tune(start, read_log(tune_log, require_truth=True), trials=1, storage=storage, study_name="s")
    with pytest.raises(InvalidParameterError, match="made for another log"):
        tune(start, read_log(other, require_truth=True), trials=1, storage=storage, study_name="s")
