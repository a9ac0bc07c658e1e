"""The generated C on a microcontroller: arm-none-eabi cross build, emulated Cortex-M4F run."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import pytest
from mhe_qp.formulations import get_builder

from mhe_qp.codegen import generate_c
from mhe_qp.codegen.cortex_m import CORTEX_M4F_FLAGS, target_available
from mhe_qp.codegen.generator import float_math

ARM_CC = shutil.which("arm-none-eabi-gcc")
needs_arm = pytest.mark.skipif(ARM_CC is None, reason="arm-none-eabi-gcc not installed")
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
#: every formulation the generator accepts (the others are refused: test_codegen_names)
FORMULATIONS = ["condensed", "condensed-kf", "fullspace", "paper", "noise"]
#: software double-precision helpers of the ARM EABI: none may appear in a float build
DOUBLE_HELPER = re.compile(r"^(__aeabi_d\w+|__aeabi_f2d|__aeabi_[lu]?l?2d|__\w+df[23]|\w+df2)$")


def test_float_math_rewrites_only_libm_calls():
    src = "a=sin(x); b=casadi_sq(y); c=atan2(u,v); d=mysin(z); e=fabs(w); f=x.cos(1);"
    assert float_math(src) == (
        "a=sinf(x); b=casadi_sq(y); c=atan2f(u,v); d=mysin(z); e=fabsf(w); f=x.cos(1);"
    )


@needs_arm
@pytest.mark.parametrize("name", FORMULATIONS)
def test_cross_compiles_for_cortex_m4f(name, tmp_path):
    form = get_builder(name)(2)
    for f32 in (False, True):
        gen = generate_c(form, tmp_path / f"g{int(f32)}", float32=f32, raw=True)
        for src in (*gen.sources, "mhe_raw.c"):
            obj = tmp_path / f"{src}.{int(f32)}.o"
            proc = subprocess.run(
                [ARM_CC, *STRICT, *CORTEX_M4F_FLAGS, "-c", str(gen.out_dir / src), "-o", obj],
                capture_output=True,
                text=True,
                check=False,
            )
            assert proc.returncode == 0 and not proc.stderr, proc.stderr
            if f32:
                undef = subprocess.run(
                    ["arm-none-eabi-nm", "-u", str(obj)], capture_output=True, text=True
                ).stdout.split()
                names = [s for s in undef if s != "U"]
                assert not [s for s in names if DOUBLE_HELPER.match(s)], (src, names)
                assert not {"sin", "cos", "exp", "atan2", "sqrt", "fabs", "fmod"} & set(names)


@pytest.mark.skipif(target_available() is not None, reason=str(target_available()))
def test_bench_c_cortex_m4f_short_stream(tmp_path, capsys):
    from mhe_qp.cli import main

    out = tmp_path / "m4.json"
    argv = ["bench-c", "--target", "cortex-m4f", "--formulations", "condensed,fullspace",
            "--horizons", "2", "--steps", "300", "--json", str(out)]  # fmt: skip
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code in (0, None), capsys.readouterr().err
    rows = json.loads(out.read_text())["rows"]
    assert [(r["formulation"], r["horizon"]) for r in rows] == [("condensed", 2), ("fullspace", 2)]
    for r in rows:
        assert r["target"] == "cortex-m4f" and r["real"] == "float"
        # counts are exact for one build; loose bounds catch a broken harness, not tuning
        assert 200 < r["instructions_per_step"] < 20_000
        assert r["text_bytes"] > 1000 and r["state_bytes"] > 100
        assert r["max_abs_diff_deg"] < 0.01
        assert 0.0 <= r["second_half_max_abs_diff_deg"] < 0.01
