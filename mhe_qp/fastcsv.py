"""Optional compiled fast path of the log reader and the estimate writer.

The C source below (``_C_SOURCE``) parses a block of log lines and formats estimate rows
several times faster than ``numpy.loadtxt`` and the vectorised numpy formatter, which lets
``mhe-qp estimate --backend c`` stream at the C estimator's speed. It is compiled once
with the system C compiler by :mod:`mhe_qp.codegen.build` into the same self-repairing
cache as the generated estimators (``$MHE_QP_CACHE``, default the user cache dir). It only
ever takes the easy cases: any block it declines (quotes, blank lines, short rows, cells
that are not plain numbers) is parsed by the careful Python path, which names the line and
column of the problem; its output is byte-identical to the numpy formatter's.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

__all__ = ["FastCsv", "load_fastcsv"]

_CFLAGS = ("-std=c99", "-O2", "-fPIC")
_ROW_BYTES = 128  # upper bound of one formatted estimate row


class FastCsv:
    """ctypes wrapper of the compiled ``fastcsv`` library.

    Parameters
    ----------
    library : Path
        The shared library.
    """

    def __init__(self, library: Path) -> None:
        lib = ctypes.CDLL(str(library))
        dp = ctypes.POINTER(ctypes.c_double)
        self._parse = lib.fc_parse
        self._parse.argtypes = [
            ctypes.c_char_p,
            ctypes.c_long,
            ctypes.c_char,
            ctypes.c_int,
            ctypes.POINTER(ctypes.c_int),
            ctypes.c_int,
            dp,
            ctypes.c_long,
        ]
        self._parse.restype = ctypes.c_long
        self._format = lib.fc_format
        self._format.argtypes = [dp, dp, dp, ctypes.c_void_p, ctypes.c_long, ctypes.c_int]
        self._format.argtypes += [ctypes.c_void_p]
        self._format.restype = ctypes.c_long
        self.library = Path(library)

    def parse(
        self, block: bytes, n_lines: int, delimiter: str, ncols: int, usecols: tuple[int, ...]
    ) -> np.ndarray | None:
        """Rows of the used columns (n_lines, len(usecols)), or None to take the careful path."""
        slot = (ctypes.c_int * ncols)(*([-1] * ncols))
        for j, c in enumerate(usecols):
            if c >= ncols:
                return None
            slot[c] = j
        out = np.empty((n_lines, len(usecols)), dtype=np.float64)
        rows = self._parse(
            block,
            len(block),
            delimiter.encode("ascii"),
            ncols,
            slot,
            len(usecols),
            out.ctypes.data_as(ctypes.POINTER(ctypes.c_double)),
            n_lines,
        )
        return out if rows == n_lines else None

    def format(
        self,
        t: np.ndarray,
        theta: np.ndarray,
        omega: np.ndarray,
        status: np.ndarray,
        t_decimals: int,
    ) -> memoryview:
        """Estimate rows as bytes (finite inputs, |ω|·1e4 and |t|·10^t_decimals < 9e18)."""
        n = t.shape[0]
        cols = [np.ascontiguousarray(a, dtype=np.float64) for a in (t, theta, omega)]
        st = np.ascontiguousarray(status, dtype=np.int64)
        buf = np.empty(n * _ROW_BYTES, dtype=np.uint8)
        dp = ctypes.POINTER(ctypes.c_double)
        size = self._format(
            *(c.ctypes.data_as(dp) for c in cols), st.ctypes.data, n, t_decimals, buf.ctypes.data
        )
        return memoryview(buf)[:size]


def load_fastcsv(cache: Path | None = None) -> FastCsv | None:
    """Compile (once, cached) and load the fast path; None when there is no C compiler.

    Parameters
    ----------
    cache : Path, optional
        Cache root (default :func:`mhe_qp.codegen.build.cache_root`).
    """
    from mhe_qp.codegen.build import cached_build
    from mhe_qp.errors import MheQpError

    src = _C_SOURCE.encode("utf-8")

    def populate(work: Path) -> tuple[str, ...]:
        (work / "fastcsv.c").write_bytes(src)
        return ("fastcsv.c",)

    try:
        entry = cached_build(
            "fastcsv", src, populate, cflags=_CFLAGS, library="libfastcsv.so", cache=cache
        )
    except (MheQpError, OSError):  # no compiler, no cache folder: the numpy path does the job
        return None
    try:
        return FastCsv(entry.library)
    except OSError:
        return None


_C_SOURCE = r"""/* fastcsv.c -- fast path of mhe-qp's log reader and estimate writer (fastcsv.py).
 *
 * fc_parse: parse a block of whole lines into a row-major double matrix of the used
 *   columns. Returns the number of rows, or -1 when the block needs the careful path
 *   (a blank line, a quote, a short row, a cell that is not a plain number); the caller
 *   then parses it again in Python to name the line and column.
 *   Numbers: decimal with at most 19 significant digits and |exponent| <= 22 are
 *   converted exactly (Clinger's fast path: one correctly rounded IEEE operation);
 *   everything else (nan, inf, long mantissas, large exponents) goes through strtod.
 * fc_format: write rows "t,theta,omega,status\n" in fixed point (t with t_dec decimals,
 *   trailing zeros dropped keeping one; theta 7 decimals; omega 4; status an integer),
 *   rounding half to even like numpy.rint. Returns the bytes written.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

static const double P10[23] = {1e0,  1e1,  1e2,  1e3,  1e4,  1e5,  1e6,  1e7,
                               1e8,  1e9,  1e10, 1e11, 1e12, 1e13, 1e14, 1e15,
                               1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};

/* Parse [s, e) as a number; 0 on success. */
static int parse_number(const char *s, const char *e, double *out) {
  while (s < e && (*s == ' ' || *s == '\t')) s++;
  while (e > s && (e[-1] == ' ' || e[-1] == '\t' || e[-1] == '\r')) e--;
  if (s == e) return 1;
  const char *p = s;
  int neg = 0;
  if (*p == '+' || *p == '-') neg = (*p++ == '-');
  uint64_t m = 0;
  int digits = 0, frac = 0, any = 0;
  while (p < e && *p >= '0' && *p <= '9') {
    if (m || *p != '0') digits++;
    if (digits > 19) goto slow;
    m = m * 10 + (uint64_t)(*p - '0');
    p++;
    any = 1;
  }
  if (p < e && *p == '.') {
    p++;
    while (p < e && *p >= '0' && *p <= '9') {
      if (m || *p != '0') digits++;
      if (digits > 19) goto slow;
      m = m * 10 + (uint64_t)(*p - '0');
      frac++;
      p++;
      any = 1;
    }
  }
  if (!any) goto slow;
  int ex = 0;
  if (p < e && (*p == 'e' || *p == 'E')) {
    p++;
    int eneg = 0;
    if (p < e && (*p == '+' || *p == '-')) eneg = (*p++ == '-');
    if (p == e || *p < '0' || *p > '9') return 1;
    while (p < e && *p >= '0' && *p <= '9') {
      if (ex < 10000) ex = ex * 10 + (*p - '0');
      p++;
    }
    if (eneg) ex = -ex;
  }
  if (p != e) return 1;
  ex -= frac;
  if (m <= (UINT64_C(1) << 53) && ex >= -22 && ex <= 22) {
    double v = (double)m;
    v = ex < 0 ? v / P10[-ex] : v * P10[ex];
    *out = neg ? -v : v;
    return 0;
  }
slow : {
  char buf[64];
  size_t n = (size_t)(e - s);
  if (n >= sizeof buf) return 1;
  memcpy(buf, s, n);
  buf[n] = 0;
  for (size_t i = 0; i < n; i++) /* strtod also takes hex and "infinity": keep to decimals */
    if (buf[i] == 'x' || buf[i] == 'X' || buf[i] == '_') return 1;
  char *end;
  double v = strtod(buf, &end);
  if (end != buf + n) return 1;
  *out = v;
  return 0;
}
}

long fc_parse(const char *buf, long len, char delim, int ncols, const int *slot, int nslots,
              double *out, long max_rows) {
  const char *p = buf, *end = buf + len;
  long row = 0;
  while (p < end) {
    const char *eol = memchr(p, '\n', (size_t)(end - p));
    if (!eol) eol = end;
    if (row >= max_rows) return -1;
    const char *q = p;
    int col = 0, seen = 0;
    while (1) {
      const char *f = q;
      while (q < eol && *q != delim) {
        if (*q == '"') return -1;
        q++;
      }
      if (col < ncols && slot[col] >= 0) {
        if (parse_number(f, q, &out[row * nslots + slot[col]])) return -1;
        seen++;
      }
      col++;
      if (q >= eol) break;
      q++; /* skip the delimiter */
    }
    if (seen != nslots) return -1; /* short row or blank line */
    row++;
    p = eol + 1;
  }
  return row;
}

/* Fixed point of x with dec decimals at o; returns the new end. */
static char *put_fixed(char *o, double x, int dec, int strip) {
  static const int64_t S[10] = {1, 10, 100, 1000, 10000, 100000, 1000000, 10000000,
                                100000000, 1000000000};
  int64_t a = (int64_t)nearbyint(fabs(x) * (double)S[dec]);
  if (a != 0 && signbit(x)) *o++ = '-';
  int64_t ip = a / S[dec], fp = a % S[dec];
  char tmp[24];
  int n = 0;
  do {
    tmp[n++] = (char)('0' + ip % 10);
    ip /= 10;
  } while (ip);
  while (n) *o++ = tmp[--n];
  if (dec > 0) {
    *o++ = '.';
    char *d = o;
    for (int k = dec - 1; k >= 0; k--) {
      d[k] = (char)('0' + fp % 10);
      fp /= 10;
    }
    o += dec;
    if (strip)
      while (o > d + 1 && o[-1] == '0') o--;
  }
  return o;
}

long fc_format(const double *t, const double *th, const double *om, const int64_t *st, long n,
               int t_dec, char *out) {
  char *o = out;
  for (long k = 0; k < n; k++) {
    o = put_fixed(o, t[k], t_dec, 1);
    *o++ = ',';
    o = put_fixed(o, th[k], 7, 0);
    *o++ = ',';
    o = put_fixed(o, om[k], 4, 0);
    *o++ = ',';
    o = put_fixed(o, (double)st[k], 0, 0);
    *o++ = '\n';
  }
  return (long)(o - out);
}
"""
