/* example_isr.c -- sensorless field-oriented control of a surface PMSM with mhe-qp's
 * generated estimator, for a generic microcontroller.
 *
 * Generate the estimator first (prefix "mhe"):
 *     mhe-qp codegen --config est.toml --motor motor.toml --out firmware/mhe
 * then compile this file next to it:
 *     cc -std=c99 -Wall -Wextra -Werror -pedantic -I firmware/mhe -c example_isr.c
 * and link it with firmware/mhe/mhe.c, firmware/mhe/mhe_casadi.c, libm and your board code.
 *
 * Timing (one ISR per PWM period T_s, triggered at the carrier valley t_k):
 *   - the ADC has sampled the phase currents at t_k (middle of the zero vector);
 *   - the duties written in this ISR are loaded by the timer at the next period start,
 *     so the voltage computed at t_k is applied over [t_(k+1), t_(k+2)): one period of
 *     computational delay;
 *   - mhe_step at t_k wants i_k and the AVERAGE voltage over [t_(k-1), t_k), i.e. the
 *     voltage computed two ISRs ago. Passing the voltage computed in the last ISR instead
 *     is the "voltage one row off" mistake `mhe-qp log check` warns about in logs.
 *
 * With a commissioned inverter (mhe-qp identify inverter fit --motor), generate with
 *     mhe-qp codegen ... --inverter commissioned.toml
 * and compile with -DMHE_WITH_INVERTER (and firmware/mhe/mhe_inverter.c): the estimator then
 * gets the voltage the inverter applied over the last period, from the duties that ran over
 * it, and the currents without the sensors' zero and gains (mhe_qp/docs/inverter_model.md).
 *
 * Conventions (mhe_qp/docs/DESIGN.md §5): peak amplitude-invariant Clarke transform,
 * alpha on phase a; theta electrical with the d axis on the PM flux; SI units.
 * The board functions (adc_*, pwm_*) are declarations only: implement them for your MCU.
 */
#include <math.h>

#include "mhe.h"
#ifdef MHE_WITH_INVERTER
#include "mhe_inverter.h"
#endif

/* ---- board support: implement these for your MCU -------------------------------- */
/* Phase currents sampled at the carrier valley (A; with MHE_WITH_INVERTER as the sensors read
 * them: the commissioning's zero and gains are removed by mhe_inverter_apply3). */
void adc_read_phase_currents(float *i_a, float *i_b, float *i_c);
/* DC-link voltage (V). */
float adc_read_vdc(void);
/* Duty cycles of the three legs, 0..1, loaded by the timer at the next period start. */
void pwm_write_duties(float d_a, float d_b, float d_c);

/* ---- controller settings (your drive's) ----------------------------------------- */
#define TS ((float)MHE_TS)       /* the sample time the estimator was generated for (s) */
#define SQRT3 1.7320508f
#define INV_SQRT3 0.57735027f
#define KP_I 9.42f               /* current PI: L * 2 pi * 500 Hz (V/A) */
#define KI_I 5969.0f             /* R * 2 pi * 500 Hz (V/(A s)) */
#define LOST_RESTART 200         /* periods "lost" (20 ms at 10 kHz) before mhe_init again */

typedef struct {
    mhe_state est;                 /* the estimator: no malloc, one per motor */
    mhe_real u_ab_applied[2];      /* voltage computed in the last ISR: applied now */
    mhe_real u_ab_prev[2];         /* voltage applied over [t_(k-1), t_k) */
    float int_d, int_q;            /* current PI integrators (V) */
    float id_ref, iq_ref;          /* current references (A), from the speed loop */
    float theta, omega;            /* last estimate (electrical rad, rad/s) */
    int valid;                     /* the estimate can close the loop (trust: tracking) */
    int lost;                      /* consecutive periods the trust signal said lost */
#ifdef MHE_WITH_INVERTER
    mhe_inverter_state inv;        /* the per-period inverter model's history */
    mhe_inv_real d_written[3];     /* duties written in the last ISR: running now */
    mhe_inv_real d_ran[3];         /* duties that ran over [t_(k-1), t_k) */
#endif
} drive_state;

static drive_state drive;

/* Call once before enabling the ISR; theta0 and omega0 are the best guess (0, 0). */
void drive_init(void)
{
    drive.u_ab_applied[0] = drive.u_ab_applied[1] = 0;
    drive.u_ab_prev[0] = drive.u_ab_prev[1] = 0;
    drive.int_d = drive.int_q = 0.0f;
    drive.id_ref = drive.iq_ref = 0.0f;
    drive.theta = drive.omega = 0.0f;
    drive.valid = 0;
    drive.lost = 0;
#ifdef MHE_WITH_INVERTER
    mhe_inverter_reset(&drive.inv);
    for (int leg = 0; leg < 3; ++leg) drive.d_written[leg] = drive.d_ran[leg] = 0.5f;
#endif
    mhe_init(&drive.est, 0, 0);
}

static float clampf(float x, float lo, float hi)
{
    return x < lo ? lo : (x > hi ? hi : x);
}

/* PWM period interrupt at t_k. */
void pwm_period_isr(void)
{
    float i_a, i_b, i_c, vdc, c, s, i_d, i_q, e_d, e_q, v_d, v_q, v_max, v_abs;
    float u_a, u_b, v_x[3], v0, vmin, vmax, th_next;
    mhe_real i_ab[2], theta_e, omega_e, sigma_theta;
    int status, trust, leg;

    /* 1. ADC -> Clarke (amplitude-invariant, alpha on phase a) */
    adc_read_phase_currents(&i_a, &i_b, &i_c);
    vdc = adc_read_vdc();
    i_ab[0] = (mhe_real)i_a;
    i_ab[1] = (mhe_real)((i_b - i_c) * INV_SQRT3);

    /* 2. the estimator: i_k and the voltage applied over the last period; then its trust
     *    signal (mhe_qp/docs/robustness.md): the loop is closed on the estimate only while
     *    it says tracking */
#ifdef MHE_WITH_INVERTER
    {   /* the voltage the inverter applied over the last period, and each sensor's zero and
         * gain removed (the model's float or double: mhe_inv_real; two sensors: pass the
         * alpha-beta currents to mhe_inverter_apply instead) */
        mhe_inv_real i_in[3], u_inv[2], i_out[2];
        i_in[0] = (mhe_inv_real)i_a;
        i_in[1] = (mhe_inv_real)i_b;
        i_in[2] = (mhe_inv_real)i_c;
        mhe_inverter_apply3(&drive.inv, drive.d_ran, (mhe_inv_real)vdc, i_in, u_inv, i_out);
        i_ab[0] = (mhe_real)i_out[0];
        i_ab[1] = (mhe_real)i_out[1];
        drive.u_ab_prev[0] = (mhe_real)u_inv[0];
        drive.u_ab_prev[1] = (mhe_real)u_inv[1];
    }
#endif
    status = mhe_step(&drive.est, i_ab, drive.u_ab_prev, &theta_e, &omega_e);
#ifdef MHE_STATUS_LOST /* the speed-state MHE's package (the default) has the trust signal */
    trust = status == MHE_STATUS_INVALID_INPUT ? status : mhe_trust(&drive.est, &sigma_theta, 0);
#else /* a phi-form package: its step status alone (0 valid, > 0 filling, -1, -2) */
    trust = status;
    (void)sigma_theta;
#endif
    if (status != MHE_STATUS_INVALID_INPUT) {
        drive.theta = (float)theta_e;
        drive.omega = (float)omega_e;
    }
    drive.valid = trust == MHE_STATUS_OK; /* tracking: consistent, observable (1 sigma in sigma_theta) */
#ifdef MHE_STATUS_LOST
    drive.lost = trust == MHE_STATUS_LOST ? drive.lost + 1 : 0;
    if (drive.lost >= LOST_RESTART) { /* lost for 20 ms: start the estimator again */
        mhe_init(&drive.est, drive.theta, drive.omega);
        drive.lost = 0;
    }
#endif
    /* not tracking: > 0 converging (after mhe_init), MHE_STATUS_LOW_SPEED (the back-EMF is
     * below what the noise resolves), MHE_STATUS_LOST (the innovations fail the chi^2 test),
     * -1 a refused sample (sensor fault; the estimator kept its state), -2 a window not
     * solved. The current loop below then runs on the start-up's imposed angle instead. */

    /* 3. control: dq current PI at the estimated angle (start-up, e.g. V/f, not shown:
     *    while !drive.valid, impose the angle and voltage of your start-up here) */
    c = cosf(drive.theta);
    s = sinf(drive.theta);
    i_d = c * (float)i_ab[0] + s * (float)i_ab[1];
    i_q = -s * (float)i_ab[0] + c * (float)i_ab[1];
    e_d = drive.id_ref - i_d;
    e_q = drive.iq_ref - i_q;
    v_d = KP_I * e_d + drive.int_d;
    v_q = KP_I * e_q + drive.int_q;
    v_max = vdc * INV_SQRT3;             /* linear range of SVPWM */
    v_abs = sqrtf(v_d * v_d + v_q * v_q);
    if (v_abs > v_max) {                 /* limit, and stop integrating (anti-windup) */
        v_d *= v_max / v_abs;
        v_q *= v_max / v_abs;
    } else {
        drive.int_d += KI_I * TS * e_d;
        drive.int_q += KI_I * TS * e_q;
    }
    /* the voltage is applied over [t_(k+1), t_(k+2)): rotate it to the middle, 1.5 periods on */
    th_next = drive.theta + 1.5f * drive.omega * TS;
    c = cosf(th_next);
    s = sinf(th_next);
    u_a = c * v_d - s * v_q;
    u_b = s * v_d + c * v_q;

    /* 4. SVPWM (min-max zero-sequence injection) and the duties */
    v_x[0] = u_a;
    v_x[1] = -0.5f * u_a + 0.5f * SQRT3 * u_b;
    v_x[2] = -0.5f * u_a - 0.5f * SQRT3 * u_b;
    vmin = fminf(v_x[0], fminf(v_x[1], v_x[2]));
    vmax = fmaxf(v_x[0], fmaxf(v_x[1], v_x[2]));
    v0 = -0.5f * (vmin + vmax);
    for (leg = 0; leg < 3; ++leg) {
        v_x[leg] = clampf(0.5f + (v_x[leg] + v0) / vdc, 0.0f, 1.0f);
    }
    pwm_write_duties(v_x[0], v_x[1], v_x[2]);
#ifdef MHE_WITH_INVERTER
    for (leg = 0; leg < 3; ++leg) {
        drive.d_ran[leg] = drive.d_written[leg];  /* runs over [t_k, t_(k+1)): the next ISR's */
        drive.d_written[leg] = (mhe_inv_real)v_x[leg];
    }
#endif

    /* 5. voltage history for the next mhe_step: the one applied now becomes "previous",
     *    the one just computed is applied from the next period start */
    drive.u_ab_prev[0] = drive.u_ab_applied[0];
    drive.u_ab_prev[1] = drive.u_ab_applied[1];
    drive.u_ab_applied[0] = (mhe_real)u_a;
    drive.u_ab_applied[1] = (mhe_real)u_b;
}
