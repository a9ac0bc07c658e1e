"""The C harnesses of ``mhe-qp bench-c``: the estimator's timer and OSQP's.

:data:`HOST_HARNESS` times ``PFX_step`` call by call (``PFX`` is replaced by the generated
package's prefix); :data:`OSQP_HARNESS` times OSQP's generated ``osqp_update_data_vec`` +
``osqp_solve`` on the windows of :func:`mhe_qp.codegen.bench_osqp.osqp_bench`.
"""

__all__ = ["HOST_HARNESS", "OSQP_HARNESS"]

#: The helpers both harnesses share: ``cmp`` orders doubles for ``qsort``, ``now_ns`` reads
#: the monotonic clock (ns).
_TIMING = r"""
static int cmp(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec * 1e9 + (double)t.tv_nsec;
}
"""

#: Harness of the generated estimator (``time CALLS STREAM`` or ``count STEPS STREAM``).
HOST_HARNESS = (
    r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "PFX.h"
"""
    + _TIMING
    + r"""
int main(int argc, char **argv)
{
    long n, m, k, bad = 0;
    double *buf, *t, sum = 0, over, check = 0;
    PFX_real *io;
    PFX_state s;
    FILE *f;
    if (argc != 4) return 2;
    n = atol(argv[2]);
    f = fopen(argv[3], "rb");
    if (!f) return 3;
    fseek(f, 0, SEEK_END);
    m = ftell(f) / (long)(4 * sizeof(double));
    fseek(f, 0, SEEK_SET);
    buf = malloc((size_t)m * 4 * sizeof(double));
    io = malloc((size_t)m * 4 * sizeof(PFX_real));
    if (fread(buf, sizeof(double), (size_t)m * 4, f) != (size_t)m * 4) return 4;
    fclose(f);
    for (k = 0; k < 4 * m; ++k) io[k] = (PFX_real)buf[k];
    PFX_init(&s, 0, 0);
    for (k = 0; k < 1000; ++k) { /* fill the window, settle the PLL */
        PFX_real th, om;
        PFX_step(&s, io + 4 * k, io + 4 * k + 2, &th, &om);
    }
    if (strcmp(argv[1], "count") == 0) {
        for (k = 0; k < n; ++k) {
            PFX_real th, om;
            long j = 1000 + k % (m - 1000);
            bad += PFX_step(&s, io + 4 * j, io + 4 * j + 2, &th, &om) != 0;
            check += (double)th;
        }
        printf("{\"bad\": %ld, \"check\": %.6g}\n", bad, check);
        return 0;
    }
    t = malloc((size_t)n * sizeof(double));
    for (k = 0; k < n; ++k) {
        PFX_real th, om;
        long j = 1000 + k % (m - 1000);
        double t0 = now_ns(), t1;
        int st = PFX_step(&s, io + 4 * j, io + 4 * j + 2, &th, &om);
        t1 = now_ns();
        t[k] = t1 - t0;
        bad += st != 0;
        check += (double)th;
    }
    for (k = 0; k < n; ++k) sum += t[k];
    qsort(t, (size_t)n, sizeof(double), cmp);
    {
        double med = t[n / 2], p99 = t[(long)(0.99 * (double)n)];
        double *e = malloc(100000 * sizeof(double));
        for (k = 0; k < 100000; ++k) {
            double t0 = now_ns();
            e[k] = now_ns() - t0;
        }
        qsort(e, 100000, sizeof(double), cmp);
        over = e[50000];
        printf("{\"median_ns\": %.2f, \"p99_ns\": %.2f, \"mean_ns\": %.2f, \"timer_ns\": %.2f, "
               "\"bad\": %ld, \"check\": %.6g}\n",
               med - over, p99 - over, sum / (double)n - over, over, bad, check);
    }
    return 0;
}
"""
)

#: Harness of OSQP's generated C (``CALLS WINDOWS N_Z M``).
OSQP_HARNESS = (
    r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "osqp.h"
#include "bq_workspace.h"
"""
    + _TIMING
    + r"""
int main(int argc, char **argv)
{
    long n = atol(argv[1]), nz = atol(argv[3]), m = atol(argv[4]), w, k, iters = 0, bad = 0;
    long per = nz + m, nw;
    double *buf, *t, sum = 0;
    FILE *f = fopen(argv[2], "rb");
    if (!f) return 3;
    fseek(f, 0, SEEK_END);
    nw = ftell(f) / (long)(per * sizeof(double));
    fseek(f, 0, SEEK_SET);
    buf = malloc((size_t)(nw * per) * sizeof(double));
    if (fread(buf, sizeof(double), (size_t)(nw * per), f) != (size_t)(nw * per)) return 4;
    fclose(f);
    t = malloc((size_t)n * sizeof(double));
    for (k = 0; k < n; ++k) {
        double *q, *l, t0;
        w = k % nw;
        q = buf + w * per;
        l = q + nz;
        t0 = now_ns();
        osqp_update_data_vec(&bq_solver, q, l, l);
        if (osqp_solve(&bq_solver) != 0) ++bad;
        t[k] = now_ns() - t0;
        iters += bq_solver.info->iter;
        if (bq_solver.info->status_val != OSQP_SOLVED) ++bad;
    }
    for (k = 0; k < n; ++k) sum += t[k];
    qsort(t, (size_t)n, sizeof(double), cmp);
    printf("{\"median_ns\": %.2f, \"p99_ns\": %.2f, \"mean_ns\": %.2f, \"iter\": %.3f, "
           "\"bad\": %ld}\n", t[n / 2], t[(long)(0.99 * (double)n)], sum / (double)n,
           (double)iters / (double)n, bad);
    return 0;
}
"""
)
