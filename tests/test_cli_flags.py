"""The estimator flags come from the configuration schema (each field's ``meta``) and reach it."""

from __future__ import annotations

import subprocess
import sys

import pytest
import tomllib
from _helpers import run_cli
from pydantic import BaseModel, Field

from mhe_qp.cli._config import ESTIMATOR_FLAGS, EstimatorFlags, field_help, flags_of
from mhe_qp.estimators.config import EstimatorConfig
from mhe_qp.estimators.config_base import meta

#: a non-default value per flag and the value its configuration field then holds
VALUES = {
    "--estimator": (["--estimator", "ekf"], "ekf"),
    "--backend": (["--backend", "c"], "c"),
    "--formulation": (["--formulation", "condensed"], "condensed"),
    "--solver": (["--formulation", "condensed", "--solver", "kkt-ldl"], "kkt-ldl"),
    "--horizon": (["-N", "7"], 7),
    "--speed-bandwidth": (["--formulation", "condensed", "--speed-bandwidth", "55"], 55.0),
    "--angle-output": (["--formulation", "condensed", "--angle-output", "type3"], "type3"),
    "--eta": (["--formulation", "condensed", "--eta", "eta_phi=0.25"], {"eta_phi": 0.25}),
    "--i-max": (["--i-max", "12.5"], 12.5),
    "--u-max": (["--u-max", "99"], 99.0),
}


def test_every_flag_names_a_configuration_field():
    assert {f.name for f in ESTIMATOR_FLAGS} == set(VALUES)
    assert {f.param for f in ESTIMATOR_FLAGS} == set(EstimatorFlags.__dataclass_fields__)
    for flag in ESTIMATOR_FLAGS:
        node = EstimatorConfig.model_fields
        for part in flag.path.split("."):
            assert part in node, flag
            node = getattr(node[part].annotation, "model_fields", {})
        assert field_help(flag.path, flag.help)  # every flag has a help text


def test_a_field_with_a_flag_in_its_metadata_is_a_flag():
    class Inner(BaseModel):
        gain: float = Field(1.0, **meta("A gain (-).", flag=True))
        hidden: float = Field(2.0, **meta("Only through --set."))

    class Outer(BaseModel):
        mode: str = Field("a", **meta("The mode.", flag="--the-mode", short="-m", order=1))
        inner: Inner = Inner()
        table: dict[str, float] = Field(default_factory=dict, **meta("K=V.", flag="--kv"))

    flags = {f.name: f for f in flags_of(Outer)}
    assert list(flags) == ["--the-mode", "--gain", "--kv"]  # numbered first, then in order
    gain = flags["--gain"]
    assert (gain.param, gain.path, gain.help, gain.annotation) == (
        "gain",
        "inner.gain",
        "A gain (-).",
        float | None,
    )
    mode = flags["--the-mode"]
    assert (mode.param, mode.path, mode.short, mode.annotation) == (
        "the_mode",
        "mode",
        "-m",
        str | None,
    )
    assert flags["--kv"].annotation == list[str]  # a table: repeatable NAME=VALUE


def test_the_flags_help_is_the_fields_description():
    for flag in ESTIMATOR_FLAGS:
        node, info = EstimatorConfig, None
        for part in flag.path.split("."):
            info = node.model_fields[part]
            node = info.annotation
        assert flag.help == info.description and flag.help


@pytest.mark.parametrize("flag", list(ESTIMATOR_FLAGS), ids=lambda f: f.name)
def test_config_show_sets_the_flags_field(flag):
    argv, expected = VALUES[flag.name]
    # a real process: what `config show > est.toml` writes (in-process, a solver's banner can
    # reach the captured stdout)
    cmd = [sys.executable, "-m", "mhe_qp", "config", "show", "--all", *argv]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    node = tomllib.loads(out)
    for part in flag.path.split("."):
        node = node[part]
    if isinstance(expected, dict):
        assert {k: node[k] for k in expected} == expected
    else:
        assert node == expected


def test_estimate_takes_out_and_its_old_name(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "300")
    code, out, _ = run_cli(["estimate", "--help"], capsys)
    assert code == 0 and "--out" in out and "--output" in out and "old name" in out
    # the old spelling names the same option: a missing log is refused, not the option
    for name in ("--out", "--output", "-o"):
        code, _, err = run_cli(["estimate", "-i", str(tmp_path / "no.csv"), name, "x.csv"], capsys)
        assert code == 2 and "no.csv" in err and "Missing option" not in err, err


def test_codegen_reals_and_the_old_float(tmp_path, capsys):
    common = ["codegen", "--formulation", "condensed", "-N", "2"]
    code, out, err = run_cli([*common, "--reals", "float", "-o", str(tmp_path / "a")], capsys)
    assert code == 0, err
    assert ", float," in out
    code, out, err = run_cli([*common, "--float", "-o", str(tmp_path / "b")], capsys)
    assert code == 0, err
    assert ", float," in out
    # the same package but for the command line it records
    a, b = ((tmp_path / d / "mhe.h").read_text().splitlines() for d in "ab")
    assert [x for x in a if "mhe-qp codegen" not in x] == [
        x for x in b if "mhe-qp codegen" not in x
    ]
    code, out, err = run_cli([*common, "--reals", "double", "-o", str(tmp_path / "c")], capsys)
    assert code == 0 and ", double," in out, err
    for bad in (["--reals", "half"], ["--reals", "double", "--float"]):
        code, _, err = run_cli([*common, *bad, "-o", str(tmp_path / "d")], capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "d").exists()
