"""The polynomial atan2, sin and cos of the generated estimators (mhe_qp.codegen.fastmath).

Each is cut out of a generated package, compiled with the strict flags and compared on a
million arguments with the exact value (long double): atan2 within 2 ulps in double and 2.5 in
float (1.87 and 2.11 measured), sin and cos within one; and with libm's own result, bit for bit,
where they fall back to it (special cases, near overflow, beyond the small-angle range).
"""

from __future__ import annotations

import re
import subprocess

import numpy as np
import pytest
from mhe_qp.formulations import get_builder

from mhe_qp.codegen import generate_c
from mhe_qp.codegen.fastmath import ATAN_POLY, small_angle_trig

FLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-ffp-contract=off"]


def _cut(text: str, start: str) -> str:
    """From ``start`` to the end of the function that follows it (a line holding only '}')."""
    i = text.index(start)
    return text[i : text.index("\n}\n", i) + 3]


@pytest.fixture(scope="module", params=[False, True], ids=["double", "float"])
def package(request, tmp_path_factory):
    f32 = request.param
    out = tmp_path_factory.mktemp("fm") / "g"
    generate_c(get_builder("condensed")(2), out, prefix="b", float32=f32)
    return f32, (out / "b.c").read_text(), (out / "b_casadi.c").read_text()


def _run(tmp_path, body: str) -> str:
    (tmp_path / "t.c").write_text(body)
    subprocess.run(["cc", *FLAGS, "t.c", "-lm"], cwd=tmp_path, check=True)
    return subprocess.run(
        ["./a.out"], cwd=tmp_path, capture_output=True, text=True, check=True
    ).stdout


def test_atan2_within_two_ulps_and_libm_on_special_cases(package, tmp_path):
    """Against the exact value (long double) on 10⁶ pairs, subnormal and near-overflow ones
    included; libm's own result, bit for bit, where it falls back (zeros, NaN, infinities,
    |x| or |y| above half the largest finite value, where num + den would overflow)."""
    f32, c_text, _ = package
    real = "float" if f32 else "double"
    f = "f" if f32 else ""
    big = "FLT_MAX" if f32 else "DBL_MAX"
    tiny = "(FLT_MIN * FLT_EPSILON)" if f32 else "(DBL_MIN * DBL_EPSILON)"  # the least subnormal
    fn = _cut(c_text, "static const real_t mhe_atan_hi")
    body = f"""#include <float.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#define KEEP(w, e) ((w) = (e) > (w) ? (e) : (w))
typedef {real} real_t;
{fn}
static double worst = 0;
static long bad = 0;
static double frac(void) {{ return rand() / (double)RAND_MAX; }}
static void check(real_t y, real_t x)
{{
    const real_t g = mhe_atan2(y, x), l = atan2{f}(y, x);
    const int fallback = y == 0 || x == 0 || y != y || x != x || isinf(y) || isinf(x) ||
                         fabs{f}(y) > {big} / 2 || fabs{f}(x) > {big} / 2;
    if (fallback) {{
        bad += !((g == l && signbit(g) == signbit(l)) || (g != g && l != l));
    }} else {{
        const long double exact = atan2l((long double)y, (long double)x);
        const real_t ref = (real_t)exact;
        const real_t ulp = nextafter{f}(fabs{f}(ref), (real_t)INFINITY) - fabs{f}(ref);
        KEEP(worst, (double)(fabsl((long double)g - exact) / ulp));
    }}
}}
int main(void)
{{
    long i;
    const real_t sp[] = {{0, -0.0, 1, -1, 1e-30f, -2.5f, {tiny}, -{big}, {big} / 2,
                         INFINITY, -INFINITY, NAN}};
    const int n_sp = (int)(sizeof sp / sizeof sp[0]);
    srand(7);
    for (i = 0; i < 1000000; ++i) {{
        double a = frac() * 2 - 1, b = frac() * 2 - 1;
        const double sc = pow(10, frac() * 8 - 4);
        if (i % 4 == 1) b *= 1e-3;
        if (i % 4 == 2) a *= 1e-3;
        check((real_t)(a * sc), (real_t)(b * sc));
    }}
    for (i = 0; i < 20000; ++i) {{ /* near overflow and subnormal: either path */
        const real_t s1 = frac() < 0.5 ? -1 : 1, s2 = frac() < 0.5 ? -1 : 1;
        check(s1 * (real_t)(frac() * {big}), s2 * (real_t)(frac() * {big}));
        check(s1 * (real_t)(frac() * 1e4 * {tiny}), s2 * (real_t)(frac() * 1e4 * {tiny}));
    }}
    for (i = 0; i < n_sp * n_sp; ++i) check(sp[i / n_sp], sp[i % n_sp]);
    printf("%.4f %ld\\n", worst, bad);
    return 0;
}}
"""
    worst, bad = _run(tmp_path, body).split()
    # measured: 1.87 ulp (double), 2.11 (float), against the exact value rounded
    assert float(worst) <= 2.0 if not f32 else float(worst) <= 2.5
    assert int(bad) == 0


def test_small_angle_sin_cos_within_an_ulp_and_libm_beyond(package, tmp_path):
    f32, _, cas = package
    real = "float" if f32 else "double"
    f = "f" if f32 else ""
    assert "mhe_sin_s(" in cas and not re.search(r"(?<![\w.])(sin|cos)f?\(a0", cas)
    fns = _cut(cas, "static casadi_real mhe_sin_s") + _cut(cas, "static casadi_real mhe_cos_s")
    body = f"""#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#define KEEP(w, e) ((w) = (e) > (w) ? (e) : (w))
#define casadi_real {real}
{fns}
int main(void)
{{
    double worst = 0;
    long i, beyond = 0;
    srand(3);
    for (i = 0; i < 1000000; ++i) {{
        const casadi_real a = (casadi_real)((rand() / (double)RAND_MAX * 2 - 1) * 0.13);
        const long double es = sinl((long double)a), ec = cosl((long double)a);
        const casadi_real s = mhe_sin_s(a), c = mhe_cos_s(a);
        const casadi_real rs = (casadi_real)es, rc = (casadi_real)ec;
        double us, uc;
        if (!(fabs{f}(a) < (casadi_real)0.125)) {{
            beyond += s != sin{f}(a) || c != cos{f}(a);
            continue;
        }}
        if (a == 0) continue;
        us = (double)(nextafter{f}(fabs{f}(rs), (casadi_real)INFINITY) - fabs{f}(rs));
        uc = (double)(nextafter{f}(fabs{f}(rc), (casadi_real)INFINITY) - fabs{f}(rc));
        KEEP(worst, (double)fabsl((long double)s - es) / us);
        KEEP(worst, (double)fabsl((long double)c - ec) / uc);
    }}
    beyond += !isnan(mhe_sin_s(NAN)) || mhe_sin_s((casadi_real)3) != sin{f}((casadi_real)3);
    printf("%.4f %ld\\n", worst, beyond);
    return 0;
}}
"""
    worst, beyond = _run(tmp_path, body).split()
    assert float(worst) <= 1.0
    assert int(beyond) == 0


@pytest.mark.skipif(
    np.finfo(np.longdouble).eps >= np.finfo(np.float64).eps, reason="no long double"
)
@pytest.mark.parametrize("f32", [False, True], ids=["double", "float"])
def test_atan_polynomials_on_the_reduced_range(f32):
    """atan t = t − t S(t²) on [0, tan π/8]: fdlibm's 0.04 ulp, Cephes' 0.34 ulp (long double)."""
    ld = np.longdouble
    t = np.linspace(ld(0), np.sqrt(ld(2)) - 1, 200001, dtype=ld)[1:]
    z = t * t
    acc = ld(0)
    for c in reversed(ATAN_POLY["float" if f32 else "double"]):
        acc = ld(c) + z * acc
    err = float(np.abs((t - t * z * acc) / np.arctan(t) - 1).max())
    assert err < (0.35 * 2.0**-24 if f32 else 0.05 * 2.0**-53)


def test_small_angle_trig_leaves_other_calls_and_needs_casadi_real():
    src = "#ifndef casadi_real\n#define casadi_real double\n#endif\nx=sin(a)+casadi_sin(b)+asin(c);"
    out = small_angle_trig(src, False)
    assert "mhe_sin_s(a)" in out and "casadi_sin(b)" in out and "asin(c)" in out
    assert small_angle_trig("x = 1;", False) == "x = 1;"
    with pytest.raises(ValueError, match="casadi_real"):
        small_angle_trig("x = sin(a);", False)
