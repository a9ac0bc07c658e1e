"""Polynomial kernels of the generated C: sin, cos of a small angle and atan2 (issue 10).

The estimators' C calls libm for few things, but those calls are a large part of a step: in
the ``condensed`` estimator at N = 2 glibc's ``atan2`` (the angle from the newest state) is
about 110 of 939 instructions and the ``sincos`` of ωT_s in the window function about 90. This
module writes their replacements, each within an ulp or two of libm and falling back to it
outside the range it covers (NaN, infinities, zeros, large angles), so that results and
special cases do not change:

- :func:`small_angle_trig`: in CasADi's C, ``sin(a)`` and ``cos(a)`` become ``mhe_sin_s(a)``
  and ``mhe_cos_s(a)``, the Taylor polynomials for |a| < :data:`SMALL_ANGLE` (their remainders
  below a tenth of an ulp) and libm beyond;
- :func:`atan2_subs`: the constants of the template's ``mhe_atan2``: atan of min/max(|x|, |y|)
  on [0, tan π/8] (above it of (min − max)/(min + max), plus π/4), then the octant's multiple
  of π/4 in two parts; the polynomials are fdlibm's ``atan`` (double, 0.04 ulp on the range)
  and Cephes' ``atanf`` (float, 0.34 ulp).
"""

from __future__ import annotations

import math
import re
from decimal import Decimal, localcontext

import numpy as np

__all__ = [
    "ATAN_POLY",
    "SMALL_ANGLE",
    "atan2_subs",
    "horner",
    "small_angle_degrees",
    "small_angle_trig",
    "small_sin_cos",
]

#: |a| below which sin a, cos a come from the Taylor polynomials without a range reduction
#: (ωT_s ≲ 0.1 rad at the rated speed and 10 kHz).
SMALL_ANGLE = 0.125

#: atan t = t − t S(t²), S(z) = Σ_j T_j z^(j+1), for |t| ≤ tan π/8: the T_j of fdlibm's atan
#: (double) and of Cephes' atanf (float). Their relative errors there, against long double:
#: 0.04 ulp and 0.34 ulp (tests/test_codegen_fastmath.py).
ATAN_POLY = {
    "double": (
        3.33333333333329318027e-01,
        -1.99999999998764832476e-01,
        1.42857142725034663711e-01,
        -1.11111104054623557880e-01,
        9.09088713343650656196e-02,
        -7.69187620504482999495e-02,
        6.66107313738753120669e-02,
        -5.83357013379057348645e-02,
        4.97687799461593236017e-02,
        -3.65315727442169155270e-02,
        1.62858201153657823623e-02,
    ),
    "float": (3.33329491539e-1, -1.99777106478e-1, 1.38776856032e-1, -8.05374449538e-2),
}

_PI = Decimal("3.14159265358979323846264338327950288419716939937510582097494459")


def _lit(x: float) -> str:
    return repr(float(x))


def horner(coef: tuple[float, ...] | list[float], var: str = "z", cast: str = "real_t") -> str:
    """``c0 + var * (c1 + var * (…))``, every coefficient cast to ``cast``."""
    text = f"({cast}){_lit(coef[-1])}"
    for c in reversed(coef[:-1]):
        text = f"({cast}){_lit(c)} + {var} * ({text})"
    return text


def small_angle_degrees(bound: float, float32: bool) -> tuple[int, int]:
    """Taylor terms after a (sin) and after 1 − z/2 (cos) for |a| ≤ ``bound``.

    The fewest whose remainder is below a tenth of an ulp of sin a (relative to |a| ≥ |sin a|;
    ulp(v) > |v| 2^−p) and of cos a (≥ cos ``bound``, in [1/2, 1): ulp 2^−p); p = 24 or 53.
    """
    tenth = 0.1 * 2.0 ** -(24 if float32 else 53)
    z = bound * bound
    n_sin = 1
    while z ** (n_sin + 1) / math.factorial(2 * n_sin + 3) / (math.sin(bound) / bound) >= tenth:
        n_sin += 1
    n_cos = 2
    while z ** (n_cos + 1) / math.factorial(2 * n_cos + 2) >= tenth * math.cos(bound):
        n_cos += 1
    return n_sin, n_cos


def small_sin_cos(float32: bool, cast: str = "real_t") -> tuple[str, str]:
    """The polynomials S, C of sin a = a + a z S(z), cos a = 1 − z (1/2 − z C(z)), z = a²."""
    n_sin, n_cos = small_angle_degrees(SMALL_ANGLE, float32)
    sin_c = [(-1) ** j / math.factorial(2 * j + 1) for j in range(1, n_sin + 1)]
    # cos = 1 − z (1/2 − z (1/24 − z/720 + …)): the coefficients of the inner bracket
    cos_c = [(-1) ** j / math.factorial(2 * j) for j in range(2, n_cos + 1)]
    return horner(sin_c, cast=cast), horner(cos_c, cast=cast)


_CALL = re.compile(r"(?<![\w.])(sin|cos)\(")
_REAL_DEF = re.compile(r"#ifndef casadi_real\n#define casadi_real \w+\n#endif\n")


def small_angle_trig(source: str, float32: bool) -> str:
    """CasADi's C with its ``sin(``, ``cos(`` calls as the small-angle ``mhe_sin_s``, ``mhe_cos_s``.

    Their definitions (static; libm's ``sin``, ``cos`` from :data:`SMALL_ANGLE` on and for
    NaN) go after the file's definition of ``casadi_real``; ``generator.float_math`` then
    makes the fallbacks ``sinf``, ``cosf`` in a float build. A source without such calls
    is returned unchanged.
    """
    if not _CALL.search(source):
        return source
    out = _CALL.sub(lambda m: f"mhe_{m.group(1)}_s(", source)
    s_poly, c_poly = small_sin_cos(float32, cast="casadi_real")
    lim = f"(casadi_real){_lit(SMALL_ANGLE)}"
    block = f"""
/* mhe-qp: sin, cos of |a| < {SMALL_ANGLE!r} by their Taylor polynomials (remainders below a tenth
 * of an ulp), libm beyond and for NaN (mhe_qp.codegen.fastmath.small_angle_trig) */
static casadi_real mhe_sin_s(casadi_real a)
{{
    const casadi_real z = a * a;
    if (!(fabs(a) < {lim})) return sin(a);
    return a + a * z * ({s_poly});
}}

static casadi_real mhe_cos_s(casadi_real a)
{{
    const casadi_real z = a * a;
    if (!(fabs(a) < {lim})) return cos(a);
    return (casadi_real)1 - z * ((casadi_real)0.5 - z * ({c_poly}));
}}
"""
    at = _REAL_DEF.search(out)
    if at is None:
        raise ValueError("CasADi's C does not define casadi_real: nowhere to define mhe_sin_s")
    return out[: at.end()] + block + out[at.end() :]


def _hi_lo(v: Decimal, float32: bool) -> tuple[float, float]:
    cast = np.float32 if float32 else float
    hi = float(cast(float(v)))
    return hi, float(cast(float(v - Decimal(hi))))


def atan2_subs(float32: bool) -> dict:
    """Template constants of ``mhe_atan2``: the polynomial and the octant table.

    The table is indexed by swap · 4 + neg · 2 + red (swap: |y| > |x|; neg: x < 0; red: the
    ratio above tan π/8, reduced by π/4): atan2 = ± (C + s (t − t S(t²))) with C = base + s k,
    (base, s) = (0, +), (π, −), (π/2, −), (π/2, +) and k = red · π/4, C in a high and a low part.
    """
    rows = []
    with localcontext() as ctx:  # 60 digits here, the caller's decimal context untouched
        ctx.prec = 60
        half = _PI / 2
        for swap in (0, 1):
            for neg in (0, 1):
                base, s = [(Decimal(0), 1), (_PI, -1), (half, -1), (half, 1)][swap * 2 + neg]
                for red in (0, 1):
                    rows.append(_hi_lo(base + s * red * _PI / 4, float32))
        red_limit = float(Decimal(2).sqrt() - 1)
    T = ATAN_POLY["float" if float32 else "double"]
    if len(T) > 4:  # two interleaved Horner chains in w = z² (fdlibm's, shorter dependency)
        even, odd = horner(T[0::2], "w"), horner(T[1::2], "w")
        poly = f"z * ({even}) + w * ({odd})"
    else:
        poly = f"z * ({horner(T)})"
    return {
        "atan_poly": poly,
        "atan_pair": len(T) > 4,
        "atan_hi": [f"(real_t){_lit(h)}" for h, _ in rows],
        "atan_lo": [f"(real_t){_lit(lo)}" for _, lo in rows],
        "atan_red": _lit(red_limit),
        # half the largest finite value (exact): below it num + den cannot overflow
        "half_max": _lit(float(np.finfo(np.float32 if float32 else np.float64).max) / 2),
    }
