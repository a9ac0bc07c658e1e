"""The README and the docs: links and paths exist, nothing points outside, tables match the code."""

from __future__ import annotations

import re
import shutil
import subprocess
from dataclasses import MISSING, fields
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "mhe_qp" / "docs").glob("*.md"))
FILES = [ROOT / "README.md", *DOCS, ROOT / "formulations" / "README.md",
         ROOT / "scenarios" / "README.md"]  # fmt: skip
_PATH = re.compile(r"`((?:mhe_qp|formulations|solvers_compare|scenarios|tests)/[\w./-]+)`")


@pytest.mark.parametrize("doc", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_links_and_paths_exist(doc):
    text = doc.read_text(encoding="utf-8")
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
        if "://" in target:
            continue
        assert (doc.parent / target).exists(), f"{doc.name}: link {target}"
    for path in _PATH.findall(text):
        path = path.rstrip(".")
        if "<" in path or "*" in path:
            continue
        assert (ROOT / path).exists() or (ROOT / path).with_suffix(".py").exists(), (
            f"{doc.name}: {path}"
        )
    assert "../shared" not in text and "/work/" not in text and "shared notes" not in text


def test_weight_table_matches_the_code():
    from mhe_qp.estimators.registry import available_formulations, formulation_info

    text = (ROOT / "mhe_qp" / "docs" / "estimator_file.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| `([\w-]+)` \| `(\w+)` \| ([^|]+) \|", text, re.M)
    table: dict[str, dict[str, str]] = {}
    for form, weight, default in rows:
        table.setdefault(form, {})[weight] = default.strip()
    weighted = [n for n in available_formulations() if formulation_info(n).weight_defaults()]
    assert set(table) == set(weighted)
    for name in weighted:
        code = formulation_info(name).weight_defaults()
        assert set(table[name]) == set(code), name
        for w, d in code.items():
            assert table[name][w] == ("derived" if d is None else repr(float(d))), (name, w)


def test_every_configuration_key_is_documented():
    from mhe_qp.estimators.config import EstimatorConfig

    text = (ROOT / "mhe_qp" / "docs" / "estimator_file.md").read_text(encoding="utf-8")
    for name, f in EstimatorConfig.model_fields.items():
        assert re.search(rf"\b{name}\b", text), name
        for key in getattr(f.annotation, "model_fields", {}) or {}:
            assert re.search(rf"\b{key}\b", text), f"{name}.{key}"


def test_drive_table_matches_the_code():
    from mhe_qp.drive.sim import DriveConfig

    text = (ROOT / "mhe_qp" / "docs" / "scenario_file.md").read_text(encoding="utf-8")
    rows = dict(re.findall(r"^\| `(\w+)` \| `([^`]*)` \|", text, re.M))
    for f in fields(DriveConfig):
        if f.name in ("motor", "model"):
            continue
        assert f.name in rows, f.name
        if f.default is not MISSING and isinstance(f.default, float):
            assert float(rows[f.name]) == f.default, f.name


def _compile(cc: str, out: Path, extra: list[str]) -> None:
    isr = ROOT / "mhe_qp" / "docs" / "example_isr.c"
    cmd = [cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", *extra, "-I", str(out),
           "-c", str(isr), "-o", str(out / "isr.o")]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("real", ["double", "float"])
def test_example_isr_compiles_against_a_generated_package(real, tmp_path, capsys):
    from mhe_qp.cli import main

    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler")
    out = tmp_path / "mhe"
    with pytest.raises(SystemExit) as exc:
        main(["codegen", "--out", str(out), *(["--float"] if real == "float" else [])])
    assert exc.value.code in (0, None)
    _compile(cc, out, [])
    # with the commissioned inverter's C (codegen --inverter): -DMHE_WITH_INVERTER
    inv = tmp_path / "inverter.toml"
    inv.write_text(
        "period_dead_time = 2e-6\nperiod_c_node = 1e-9\nperiod_v_drop = 0.5\n"
        "period_r = 0.0\nperiod_inductance = 0.004\ni_gain = [1.01, 0.99, 1.0]\n"
    )
    with_inv = tmp_path / "mhe_inv"
    args = ["codegen", "--out", str(with_inv), "--inverter", str(inv)]
    with pytest.raises(SystemExit) as exc:
        main([*args, *(["--float"] if real == "float" else [])])
    assert exc.value.code in (0, None)
    _compile(cc, with_inv, ["-DMHE_WITH_INVERTER"])
    arm = shutil.which("arm-none-eabi-gcc")
    if arm is not None:
        _compile(arm, out, ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"])


def _layout_blocks() -> dict[str, str]:
    """The estimator-file layout as written in config.py's docstring and in the reference."""
    import textwrap

    import mhe_qp.estimators.config

    doc = mhe_qp.estimators.config.__doc__
    body = doc.split("Layout of an estimator file", 1)[1].split("::", 1)[1]
    body = body.split("\n\nEvery table and key", 1)[0]
    ref = (ROOT / "mhe_qp" / "docs" / "estimator_file.md").read_text(encoding="utf-8")
    block = ref.split("```toml\n", 1)[1].split("```", 1)[0]
    return {"mhe_qp/estimators/config.py": textwrap.dedent(body), "estimator_file.md": block}


@pytest.mark.parametrize("where", ["mhe_qp/estimators/config.py", "estimator_file.md"])
def test_documented_layout_is_the_defaults(where):
    """Every value the layout shows is the code's default (the docs cannot drift)."""
    import tomllib

    from mhe_qp.estimators.config import EstimatorConfig

    shown = tomllib.loads(_layout_blocks()[where])
    real = EstimatorConfig().to_dict()

    def walk(s: dict, r: dict, path: str) -> None:
        for k, v in s.items():
            assert k in r, f"{where}: {path}{k} is not a configuration key"
            if isinstance(v, dict) and k != "weights":
                walk(v, r[k], f"{path}{k}.")
            else:
                assert v == r[k], f"{where}: {path}{k} = {v!r}, the default is {r[k]!r}"

    walk(shown, real, "")
    missing = {k for k in real if k not in shown and k != "motor"}
    assert not missing, f"{where}: tables or keys not shown: {missing}"


def test_scenario_file_example_loads_and_builds(tmp_path):
    """The documented scenario file is a real one: it loads and every estimator builds."""
    from mhe_qp.scenarios.runner import build_estimator, load_scenario

    text = (ROOT / "mhe_qp" / "docs" / "scenario_file.md").read_text(encoding="utf-8")
    (block,) = re.findall(r"^```toml\n(.*?)^```$", text, re.M | re.S)
    path = tmp_path / "example.toml"
    path.write_text(block, encoding="utf-8")
    sc = load_scenario(path)
    assert [e.name for e in sc.estimators] == ["mhe", "ekf"]
    for e in sc.estimators:
        assert build_estimator(e, sc.config.motor, sc.config.ts) is not None
