"""Issue 27, data loss: no command writes over one of its inputs or over what it did not write.

Each case names one way a user's file used to be destroyed: an output naming an input
(the same path, a hard link, a file inside an input folder), a sweep writing into a folder
it does not own or re-run with another spec, two sweeps in one folder at once. Every
refusal is one line and exit code 2, and the user's file is byte-for-byte unchanged.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _helpers import run_cli, tiny_scenario

# the marker and lock names of mhe_qp.logio.outputs (literal: the CLI cases run on any tree)
MARKER, LOCK = ".mhe-qp-owner.json", ".mhe-qp-lock"

MOTOR = "R = 2.1\nL = 0.0031\npsi_f = 0.11\npole_pairs = 4\n"
ESTIMATOR = 'kind = "ekf"\n'
SCENARIO = tiny_scenario('name = "ekf"\nkind = "ekf"\n')
SWEEP = """\
mode = "grid"
seed = 3
duration = 0.12
[conditions]
speed_rpm = [500.0, 1000.0]
[[estimators]]
name = "EKF"
kind = "ekf"
"""


def refused(code: int, err: str, *fragments: str) -> str:
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mhe-qp: error: "), err
    for f in fragments:
        assert f in lines[0], err
    return lines[0]


@pytest.fixture
def files(tmp_path, capsys):
    """A log with truth, a motor file and an estimator file, in tmp_path."""
    log = tmp_path / "log.csv"
    (tmp_path / "motor.toml").write_text(MOTOR)
    run_cli(
        ["log", "simulate", "--duration", "0.05", "--motor", tmp_path / "motor.toml", "-o", log],
        capsys,
    )
    assert log.stat().st_size > 1000
    (tmp_path / "est.toml").write_text(ESTIMATOR)
    return tmp_path


def unchanged(path: Path, text: str) -> None:
    assert path.read_text() == text


# ---------------------------------------------------------------------- estimate
def test_estimate_output_onto_the_motor_file_is_refused(files, capsys):
    m = files / "motor.toml"
    code, _, err = run_cli(
        ["estimate", "-i", files / "log.csv", "--motor", m, "-o", m, "--estimator", "ekf"], capsys
    )
    refused(code, err, "--out", "--motor")
    unchanged(m, MOTOR)


def test_estimate_json_onto_the_estimator_file_is_refused(files, capsys):
    c = files / "est.toml"
    argv = ["estimate", "-i", files / "log.csv", "-o", files / "e.csv", "--config", c]
    code, _, err = run_cli([*argv, "--json", c], capsys)
    refused(code, err, "--json", "--config")
    unchanged(c, ESTIMATOR)
    assert not (files / "e.csv").exists()


def test_estimate_output_on_a_hard_link_of_the_log_is_refused(files, capsys):
    log = files / "log.csv"
    before = log.read_bytes()
    os.link(log, files / "alias.csv")
    code, _, err = run_cli(
        ["estimate", "-i", log, "-o", files / "alias.csv", "--estimator", "ekf"], capsys
    )
    refused(code, err, "same file by another name")
    assert log.read_bytes() == before == (files / "alias.csv").read_bytes()


def test_estimate_output_on_a_hard_link_of_the_motor_file_is_refused(files, capsys):
    m = files / "motor.toml"
    os.link(m, files / "m2.toml")
    code, _, err = run_cli(
        ["estimate", "-i", files / "log.csv", "--motor", m, "-o", files / "m2.toml"], capsys
    )
    refused(code, err, "--motor")
    unchanged(files / "m2.toml", MOTOR)


# ---------------------------------------------------------------------- compare, log, run
def test_compare_json_onto_the_motor_file_is_refused(files, capsys):
    m = files / "motor.toml"
    argv = ["compare", "--horizons", "1", "--solvers", "kkt", "--formulations", "paper"]
    code, _, err = run_cli([*argv, "--windows", "2", "--motor", m, "--json", m], capsys)
    refused(code, err, "--json", "--motor")
    unchanged(m, MOTOR)


def test_log_simulate_out_onto_the_motor_file_is_refused(files, capsys):
    m = files / "motor.toml"
    code, _, err = run_cli(
        ["log", "simulate", "--duration", "0.01", "--motor", m, "--out", m], capsys
    )
    refused(code, err, "--out", "--motor")
    unchanged(m, MOTOR)


def test_run_json_onto_the_scenario_is_refused(tmp_path, capsys):
    sc = tmp_path / "tiny.toml"
    sc.write_text(SCENARIO)
    code, _, err = run_cli(["run", sc, "--json", sc, "--quiet"], capsys)
    refused(code, err, "--json", "scenario")
    unchanged(sc, SCENARIO)


# ---------------------------------------------------------------------- tune, identify
def test_tune_out_onto_its_estimator_file_is_refused(files, capsys):
    c = files / "est.toml"
    argv = ["tune", "-i", files / "log.csv", "--config", c, "-o", c, "--trials", "1"]
    code, _, err = run_cli([*argv, "--no-progress"], capsys)
    refused(code, err, "--out", "--config")
    unchanged(c, ESTIMATOR)


def test_identify_out_onto_its_estimator_file_is_refused(files, capsys):
    c, log = files / "est.toml", files / "varied.csv"
    speed = "0:300,0.05:300,0.1:1000,0.15:1000,0.2:-500,0.25:-500,0.3:800"  # identifiable
    run_cli(["log", "simulate", "--speed", speed, "--duration", "0.3", "-o", log], capsys)
    code, _, err = run_cli(["tune", "--identify", "-i", log, "--config", c, "-o", c], capsys)
    refused(code, err, "--out", "--config")
    unchanged(c, ESTIMATOR)


def test_identify_inverter_plan_onto_the_motor_file_is_refused(files, capsys):
    m = files / "motor.toml"
    argv = ["identify", "inverter", "plan", "--motor", m, "--current", "2", "-o", m]
    code, _, err = run_cli(argv, capsys)
    refused(code, err, "--out", "--motor")
    unchanged(m, MOTOR)


# ---------------------------------------------------------------------- sweep
@pytest.fixture
def sweep_spec(tmp_path):
    p = tmp_path / "spec.toml"
    p.write_text(SWEEP)
    return p


def _sweep(spec, out, capsys, *extra):
    return run_cli(
        ["sweep", spec, "--out", out, "--workers", "0", "--no-plots", "--no-progress", *extra],
        capsys,
    )


def _tree(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


def test_sweep_into_a_folder_of_the_users_own_spec_and_runs_is_refused(
    sweep_spec, tmp_path, capsys
):
    out = tmp_path / "mine"
    (out / "runs").mkdir(parents=True)
    (out / "spec.json").write_text('{"my": "spec"}')
    (out / "summary.json").write_text('{"my": "summary"}')
    (out / "runs" / "run-00001-0123456789ab.parquet").write_bytes(b"my run")
    before = _tree(out)
    code, _, err = _sweep(sweep_spec, out, capsys)
    refused(code, err, "spec.json", "--force")
    assert _tree(out) == before


def test_sweep_rerun_with_a_changed_spec_is_refused_and_keeps_the_runs(
    sweep_spec, tmp_path, capsys
):
    out = tmp_path / "res"
    code, _, err = _sweep(sweep_spec, out, capsys)
    assert code == 0, err
    before = _tree(out)
    assert sum(k.startswith("runs/") for k in before) == 2
    sweep_spec.write_text(SWEEP.replace("seed = 3", "seed = 4"))
    code, _, err = _sweep(sweep_spec, out, capsys)
    refused(code, err, "another sweep spec")
    assert _tree(out) == before


def test_sweep_force_moves_the_earlier_contents_aside_and_deletes_nothing(
    sweep_spec, tmp_path, capsys
):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    code, _, err = _sweep(sweep_spec, out, capsys, "--force")
    assert code == 0, err
    aside = [p for p in tmp_path.iterdir() if p.name.startswith("mine.moved-")]
    assert len(aside) == 1 and (aside[0] / "notes.txt").read_text() == "keep me"
    assert "moved" in err and aside[0].name in err
    assert (out / MARKER).exists() and len(list((out / "runs").glob("run-*.parquet"))) == 2


_HOLDER = """
import sys
from mhe_qp.logio.outputs import owned_folder
with owned_folder(sys.argv[1], command="sweep", spec={"other": 1}):
    print("held", flush=True)
    sys.stdin.read()
"""


def test_a_second_sweep_into_a_folder_being_written_is_refused(sweep_spec, tmp_path, capsys):
    out = tmp_path / "busy"
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(out)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        code, _, err = _sweep(sweep_spec, out, capsys)
        refused(code, err, f"pid {holder.pid}", "writing this folder now")
        assert not (out / "runs").exists()
    finally:
        holder.communicate("", timeout=60)
    assert holder.returncode == 0


def test_a_stale_lock_of_a_dead_writer_is_taken_over(sweep_spec, tmp_path, capsys):
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    out = tmp_path / "stale"
    out.mkdir()
    (out / LOCK).write_text(json.dumps({"pid": int(dead.stdout), "command": "sweep"}))
    code, _, err = _sweep(sweep_spec, out, capsys)
    assert code == 0, err
    assert not (out / LOCK).exists() and len(list((out / "runs").glob("*.parquet"))) == 2


# ---------------------------------------------------------------------- report, study
@pytest.fixture
def sweep_dir(sweep_spec, tmp_path, capsys):
    out = tmp_path / "res"
    code, _, err = _sweep(sweep_spec, out, capsys)
    assert code == 0, err
    return out


def test_report_out_onto_a_sweeps_summary_is_refused(sweep_dir, capsys):
    summary = sweep_dir / "summary.json"
    before = summary.read_bytes()
    code, _, err = run_cli(["report", sweep_dir, "--out", summary], capsys)
    refused(code, err, "inside the PATH input folder")
    assert summary.read_bytes() == before


def test_report_out_onto_a_sweeps_run_file_is_refused(sweep_dir, capsys):
    run = sorted((sweep_dir / "runs").glob("run-*.parquet"))[0]
    before = run.read_bytes()
    code, _, err = run_cli(["report", sweep_dir, "--out", run], capsys)
    refused(code, err, "inside the PATH input folder")
    assert run.read_bytes() == before


def test_study_horizon_into_a_folder_it_did_not_write_is_refused(tmp_path, capsys):
    out = tmp_path / "study"
    out.mkdir()
    (out / "horizon_study.json").write_text("my own results")
    argv = ["study", "horizon", "--horizons", "1", "--rpm", "500", "--duration", "0.05"]
    code, _, err = run_cli([*argv, "--formulation", "condensed", "--out", out], capsys)
    refused(code, err, "horizon_study.json", "--force")
    unchanged(out / "horizon_study.json", "my own results")


# ---------------------------------------------------------------------- the helper
def test_one_helper_compares_every_output_with_every_input(tmp_path):
    from mhe_qp.logio.outputs import check_distinct

    a = tmp_path / "a.toml"
    a.write_text("x")
    os.symlink(a, tmp_path / "link.toml")
    os.link(a, tmp_path / "hard.toml")
    for alias in ("a.toml", "link.toml", "hard.toml", "./a.toml"):
        with pytest.raises(Exception, match="--motor"):
            check_distinct({"--json": tmp_path / alias}, {"--config": None, "--motor": a})
    with pytest.raises(Exception, match="same file"):
        check_distinct({"-o": tmp_path / "x.csv", "--json": tmp_path / "x.csv"}, {})
    check_distinct({"-o": tmp_path / "new.csv", "--json": "-"}, {"--motor": a, "-i": "-"})


def test_a_command_may_claim_its_own_folder_twice_in_one_process(tmp_path):
    from mhe_qp.logio.outputs import owned_folder

    with (
        owned_folder(tmp_path / "f", command="sweep", spec={"a": 1}) as outer,
        owned_folder(tmp_path / "f", command="sweep", spec={"a": 1}) as inner,
    ):
        assert inner.resumed and not outer.resumed
    assert not (tmp_path / "f" / LOCK).exists()


def test_a_second_codegen_into_the_same_folder_refuses(tmp_path):
    """codegen swaps its package in whole: its lock lives beside --out, held for the command."""
    from mhe_qp.logio.outputs import sibling_lock

    out = tmp_path / "fw" / "mhe"
    with sibling_lock(out, command="codegen"):  # another codegen is writing --out now
        cmd = [sys.executable, "-m", "mhe_qp", "codegen", "--formulation", "condensed",
               "--out", str(out)]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        assert proc.returncode == 2, proc.stderr
        assert f"--out {out}: mhe-qp codegen (pid {os.getpid()}) is writing" in proc.stderr
        assert not out.exists()
    with sibling_lock(out, command="codegen"):  # released: taken again
        pass
    assert not (out.parent / f".{out.name}.mhe-qp-lock").exists()
