/* hpipm_peer_driver.c -- times HPIPM and the generated full-space estimator on the same windows.
 *
 * Built by hpipm_peer.py into a scratch folder next to a generated `fullspace` package with the
 * prefix "hp" (hp.c, hp_casadi.c, hp.h); this file includes hp.c so that the package's static
 * QP solve (mhe_solve: the Riccati kernel of riccati.py) can be called and timed on its own.
 *
 *   driver WINDOWS STREAM CALLS ROUNDS OUT
 *
 * WINDOWS: per window (doubles) k, A_d (4x4 column-major), Q_0 .. Q_N (4x4 column-major),
 *          q_0 .. q_N (4 each), b_0 .. b_(N-1) (4 each) -- the OCP QP
 *          min sum_i 1/2 x_i' Q_i x_i + q_i' x_i  s.t.  x_(i+1) = A_d x_i + b_i  (no inputs,
 *          no inequalities), taken from the Python estimator's window QP.
 * STREAM:  i_a, i_b, u_a, u_b per sample (doubles), the stream the windows come from.
 * OUT:     prefix of the binary outputs OUT.hpipm (HPIPM's x), OUT.ours (our z), OUT.data (the q
 *          and l our window function computed), all per window.
 *
 * Prints one JSON line: median / p99 ns of four timed regions, with the median cost of an
 * empty clock_gettime pair subtracted, the calls are split into ROUNDS interleaved blocks. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "hp.c"

#include <hpipm_d_ocp_qp.h>
#include <hpipm_d_ocp_qp_dim.h>
#include <hpipm_d_ocp_qp_ipm.h>
#include <hpipm_d_ocp_qp_sol.h>

#define NH HP_HORIZON
#define NXS 4
#define NZ (NXS * (NH + 1))
#define REC (1 + 16 + 16 * (NH + 1) + NXS * (NH + 1) + NXS * NH)

static double now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec * 1e9 + (double)t.tv_nsec;
}

static int cmp(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double *read_doubles(const char *path, long *n)
{
    FILE *f = fopen(path, "rb");
    double *buf;
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    *n = ftell(f) / (long)sizeof(double);
    fseek(f, 0, SEEK_SET);
    buf = malloc((size_t)*n * sizeof(double));
    if (buf && fread(buf, sizeof(double), (size_t)*n, f) != (size_t)*n) {
        free(buf);
        buf = NULL;
    }
    fclose(f);
    return buf;
}

/* HPIPM objects, set up once for the window sizes */
static struct d_ocp_qp_dim dim;
static struct d_ocp_qp qp;
static struct d_ocp_qp_sol sol;
static struct d_ocp_qp_ipm_arg arg;
static struct d_ocp_qp_ipm_ws ws;

/* external linkage: the untimed copy into g_cur is stored before the timer call (the compiler
 * cannot prove clock_gettime does not read it) and the solve cannot be moved out of the region */
hp_state g_cur;
real_t g_z[NZ];
volatile double g_sink;

static void hpipm_setup(void)
{
    int nx[NH + 1], nu[NH + 1], nbx[NH + 1], nbu[NH + 1], ng[NH + 1], ns[NH + 1], i;
    enum hpipm_mode mode = SPEED_ABS;
    for (i = 0; i <= NH; ++i) {
        nx[i] = NXS;
        nu[i] = nbx[i] = nbu[i] = ng[i] = ns[i] = 0;
    }
    d_ocp_qp_dim_create(NH, &dim, malloc(d_ocp_qp_dim_memsize(NH)));
    d_ocp_qp_dim_set_all(nx, nu, nbx, nbu, ng, ns, &dim);
    d_ocp_qp_create(&dim, &qp, malloc(d_ocp_qp_memsize(&dim)));
    d_ocp_qp_set_all_zero(&qp);
    d_ocp_qp_sol_create(&dim, &sol, malloc(d_ocp_qp_sol_memsize(&dim)));
    d_ocp_qp_ipm_arg_create(&dim, &arg, malloc(d_ocp_qp_ipm_arg_memsize(&dim)));
    d_ocp_qp_ipm_arg_set_default(mode, &arg);
    d_ocp_qp_ipm_ws_create(&dim, &arg, &ws, malloc(d_ocp_qp_ipm_ws_memsize(&dim, &arg)));
}

/* one window's data into HPIPM's qp (converted to BLASFEO's panel-major storage) */
static void hpipm_load(double *rec)
{
    double *Ad = rec + 1, *Q = Ad + 16, *q = Q + 16 * (NH + 1), *b = q + NXS * (NH + 1);
    int i;
    for (i = 0; i < NH; ++i) {
        d_ocp_qp_set_A(i, Ad, &qp);
        d_ocp_qp_set_b(i, b + NXS * i, &qp);
    }
    for (i = 0; i <= NH; ++i) {
        d_ocp_qp_set_Q(i, Q + 16 * i, &qp);
        d_ocp_qp_set_q(i, q + NXS * i, &qp);
    }
}

static void summary(const char *name, double *t, long n, double over, int last)
{
    qsort(t, (size_t)n, sizeof(double), cmp);
    printf("\"%s\": {\"median_ns\": %.2f, \"p99_ns\": %.2f}%s", name, t[n / 2] - over,
           t[(long)(0.99 * (double)n)] - over, last ? "" : ", ");
}

int main(int argc, char **argv)
{
    long nwd, nsd, nw, calls, rounds, per, k, c, r, w, bad_h = 0, bad_o = 0, n_t = 0;
    double *win, *io, *t_hs, *t_hls, *t_os, *t_step, *e, over, *out_h, *out_o, *out_d;
    hp_state s, *saved;
    char path[4096];
    FILE *f;
    if (argc != 6) return 2;
    win = read_doubles(argv[1], &nwd);
    io = read_doubles(argv[2], &nsd);
    calls = atol(argv[3]);
    rounds = atol(argv[4]);
    if (!win || !io || calls < 1 || rounds < 1) return 3;
    nw = nwd / REC;
    per = calls / rounds;
    calls = per * rounds;
    hpipm_setup();

    /* HPIPM on every window: its solution */
    out_h = malloc((size_t)(nw * NZ) * sizeof(double));
    for (w = 0; w < nw; ++w) {
        int status, i;
        hpipm_load(win + w * REC);
        d_ocp_qp_ipm_solve(&qp, &sol, &arg, &ws);
        d_ocp_qp_ipm_get_status(&ws, &status);
        bad_h += status != 0;
        for (i = 0; i <= NH; ++i) d_ocp_qp_sol_get_x(i, &sol, out_h + w * NZ + NXS * i);
    }

    /* our estimator over the stream up to the last window; at each window's sample the state
     * (with the window function's outputs for that window) is kept and its QP solved alone */
    saved = malloc((size_t)nw * sizeof(hp_state));
    out_o = malloc((size_t)(nw * NZ) * sizeof(double));
    out_d = malloc((size_t)(nw * (NZ + NXS * NH)) * sizeof(double));
    hp_init(&s, 0, 0);
    for (k = 0, w = 0; w < nw && 4 * k < nsd; ++k) {
        real_t th, om, ia[2], ua[2];
        int st, i;
        ia[0] = (real_t)io[4 * k];
        ia[1] = (real_t)io[4 * k + 1];
        ua[0] = (real_t)io[4 * k + 2];
        ua[1] = (real_t)io[4 * k + 3];
        st = hp_step(&s, ia, ua, &th, &om);
        if ((long)win[w * REC] != k) continue;
        saved[w] = s;
        bad_o += st != 0 || mhe_solve(&saved[w], g_z) != 0;
        for (i = 0; i < NZ; ++i) out_o[w * NZ + i] = (double)g_z[i];
        for (i = 0; i < NZ; ++i) out_d[w * (NZ + NXS * NH) + i] = (double)s.q[i];
        for (i = 0; i < NXS * NH; ++i) out_d[w * (NZ + NXS * NH) + NZ + i] = (double)s.l[i];
        ++w;
    }
    if (w != nw) return 4;

    /* timing: rounds of the four regions, interleaved */
    t_hs = malloc((size_t)calls * sizeof(double));
    t_hls = malloc((size_t)calls * sizeof(double));
    t_os = malloc((size_t)calls * sizeof(double));
    t_step = malloc((size_t)calls * sizeof(double));
    {
        /* the stream for the mhe_step timing continues from the last window, as bench-c */
        long k0 = k, m = nsd / 4;
        for (r = 0; r < rounds; ++r) {
            for (c = 0; c < per; ++c) { /* HPIPM solve alone, the data loaded before */
                double t0;
                hpipm_load(win + ((r * per + c) % nw) * REC);
                t0 = now_ns();
                d_ocp_qp_ipm_solve(&qp, &sol, &arg, &ws);
                t_hs[r * per + c] = now_ns() - t0;
            }
            for (c = 0; c < per; ++c) { /* HPIPM: load the window's data and solve */
                double t0 = now_ns();
                hpipm_load(win + ((r * per + c) % nw) * REC);
                d_ocp_qp_ipm_solve(&qp, &sol, &arg, &ws);
                t_hls[r * per + c] = now_ns() - t0;
            }
            for (c = 0; c < per; ++c) { /* our QP solve alone, the window's data copied before */
                double t0;
                int st;
                g_cur = saved[(r * per + c) % nw];
                t0 = now_ns();
                st = mhe_solve(&g_cur, g_z);
                t_os[r * per + c] = now_ns() - t0;
                g_sink += (double)g_z[0] + st;
            }
            for (c = 0; c < per; ++c) { /* our whole mhe_step on the stream */
                real_t th, om, ia[2], ua[2];
                double t0;
                long j = k0 + n_t % (m - k0);
                ia[0] = (real_t)io[4 * j];
                ia[1] = (real_t)io[4 * j + 1];
                ua[0] = (real_t)io[4 * j + 2];
                ua[1] = (real_t)io[4 * j + 3];
                t0 = now_ns();
                bad_o += hp_step(&s, ia, ua, &th, &om) != 0;
                t_step[r * per + c] = now_ns() - t0;
                g_sink += (double)th;
                ++n_t;
            }
        }
    }
    e = malloc(100000 * sizeof(double));
    for (c = 0; c < 100000; ++c) {
        double t0 = now_ns();
        e[c] = now_ns() - t0;
    }
    qsort(e, 100000, sizeof(double), cmp);
    over = e[50000];

    snprintf(path, sizeof path, "%s.hpipm", argv[5]);
    if (!(f = fopen(path, "wb"))) return 5;
    fwrite(out_h, sizeof(double), (size_t)(nw * NZ), f);
    fclose(f);
    snprintf(path, sizeof path, "%s.ours", argv[5]);
    if (!(f = fopen(path, "wb"))) return 5;
    fwrite(out_o, sizeof(double), (size_t)(nw * NZ), f);
    fclose(f);
    snprintf(path, sizeof path, "%s.data", argv[5]);
    if (!(f = fopen(path, "wb"))) return 5;
    fwrite(out_d, sizeof(double), (size_t)(nw * (NZ + NXS * NH)), f);
    fclose(f);

    printf("{");
    summary("hpipm_solve", t_hs, calls, over, 0);
    summary("hpipm_load_solve", t_hls, calls, over, 0);
    summary("ours_solve", t_os, calls, over, 0);
    summary("ours_step", t_step, calls, over, 0);
    printf("\"timer_ns\": %.2f, \"windows\": %ld, \"calls\": %ld, \"rounds\": %ld, "
           "\"hpipm_bad\": %ld, \"ours_bad\": %ld}\n",
           over, nw, calls, rounds, bad_h, bad_o);
    return 0;
}
