/* Measurement stage shared by every control law (docs/firmware.md, "Measurement").
 *
 * Three jobs, run once per control period before ctl_step:
 *  1. Lean fusion. The inclinometer is accurate at rest but lags (accelerometer-based
 *     parts filter internally: tens to hundreds of ms); the gyro is fast but biased.
 *     A complementary filter with a bias integrator (PI correction, the "Mahony" form)
 *     integrates the bias-corrected gyro and pulls the angle towards the inclinometer
 *     with crossover `fuse_wc`. The inclinometer is compared with the estimate passed
 *     through a model of the inclinometer's own lag (`incl_tau`, its output filter),
 *     so a fast swing the inclinometer has not yet seen is not "corrected" away:
 *        y += α(τ)·(θ̂ − y),  e = θ_incl − y,  θ̂ += dt·(ω − b̂ + wc·e),  b̂ −= dt·ki·e
 *     The inclinometer's noise is low-passed at wc and a constant gyro bias leaves no
 *     angle error. The law gets θ̂ and ω − b̂.
 *  2. Flywheel speed from the motor encoder: the wrapped 16-bit count difference per
 *     period (0.52 rad/s per count at 8000 counts per flywheel rev and 1.5 ms) through
 *     a first-order filter of time constant `wheel_tf`. Used by the duty map's
 *     back-EMF term and by 3.
 *  3. Momentum management. A lean offset (sensor bias, asymmetric mass) needs a
 *     steady flywheel torque, i.e. a flywheel that accelerates without end. A slow PI
 *     loop on the flywheel speed moves the lean setpoint the law tracks:
 *        θ_ref = θ_ref_cfg − clamp(mm_kp·ω̂_F + mm_ki·∫ω̂_F dt, ±mm_ref_max)
 *     (leaning to −θ makes gravity ask for τ_F < 0, which slows a positive wheel).
 *
 * Settings ride on CONFIG SET_PARAM with indices RT_PARAM_* (common to all laws);
 * selecting a controller restores the defaults, ARM restarts the state.
 */
#ifndef RUNTIME_ESTIMATOR_H
#define RUNTIME_ESTIMATOR_H

#include <stdint.h>

#include "control/controller.h"
#include "control/fx.h"

/* Flywheel motor encoder: 500 lines ×4 edges on the motor shaft, nominal gear 4. */
#define RT_FLY_COUNTS_PER_MOTOR_REV 2000.0f
#define RT_FLY_GEAR 4.0f
#define RT_FLY_RAD_PER_COUNT (2.0f * 3.14159265358979f / (RT_FLY_COUNTS_PER_MOTOR_REV * RT_FLY_GEAR))

/* CONFIG SET_PARAM indices the runtime handles itself (per-law indices are < 200). */
#define RT_PARAM_FIRST 210u
#define RT_PARAM_FUSE_WC 210u     /* rad/s, 0 = no fusion (raw inclinometer and gyro) */
#define RT_PARAM_FUSE_KI 211u     /* 1/s², gyro bias integrator gain, ≥ 0 */
#define RT_PARAM_WHEEL_TF 212u    /* s, flywheel speed filter, 0 = raw differences */
#define RT_PARAM_MM_KP 213u       /* rad per rad/s, ≥ 0 (0 with mm_ki 0 = off) */
#define RT_PARAM_MM_KI 214u       /* rad per rad, ≥ 0 */
#define RT_PARAM_MM_REF_MAX 215u  /* rad, clamp of the setpoint shift, ≥ 0 */
#define RT_PARAM_BEMF 216u        /* 0..1: share of the measured wheel speed the duty map uses */
#define RT_PARAM_INCL_TAU 217u    /* s, inclinometer lag the fusion models, 0 = none */
#define RT_PARAM_LAST 217u

#define RT_FUSE_WC_DEFAULT 2.0f      /* rad/s: crossover 0.32 Hz */
#define RT_FUSE_KI_DEFAULT 1.0f      /* wc²/4: critically damped error dynamics */
#define RT_WHEEL_TF_DEFAULT 0.01f    /* s */
#define RT_MM_KP_DEFAULT 2.0e-4f     /* rad per rad/s: wheel-speed time constant ~2 s */
#define RT_MM_KI_DEFAULT 2.0e-5f     /* rad per rad */
#define RT_MM_REF_MAX_DEFAULT 0.035f /* rad (2°) */
#define RT_INCL_TAU_DEFAULT 0.17f    /* s: the inclinometer output filter, calibrated */
/* Full compensation: 0.7 fell on the nominal plant (too little torque at speed), while
 * 1.0 turns into positive wheel-speed feedback when the real K_e is 20 % below the
 * nominal one — an open robustness finding (docs/firmware.md). */
#define RT_BEMF_DEFAULT 1.0f

/* Fixed-point formats of the per-period arithmetic (no soft-float on the hot path;
 * the float settings above are converted to fx_coef_t on CONFIG):
 *   angles θ̂, y, θ_incl, θ_ref   rad · 2^28 (int32, ±8 rad; the inclinometer count is
 *                                 π/32768 rad = 25 736·2^-28, within 3e-6)
 *   rates ω, b̂                   rad/s · 2^27 (±16 rad/s; gyro LSB = 17 882·2^-27)
 *   flywheel speed               rad/s · 2^16 (count difference × 34 315)
 *   setpoint shift               rad · 2^16; momentum integral mm_ki·∫ω̂ dt, rad · 2^24
 * Every state update saturates instead of wrapping. Coefficients are fx_kmul_t (the
 * shift split decided on CONFIG), bit-identical to fx_coef_mul. */
#define RT_INCL_Q28_PER_COUNT 25736  /* π/32768 · 2^28 = 25 735.9 */
#define RT_GYRO_Q27_PER_COUNT 17882  /* π/180/131 · 2^27 = 17 881.6 */
#define RT_FLY_Q16_PER_COUNT 34315u  /* 2π/8000/0.0015 · 2^16 = 34 314.9 */

typedef struct {
    /* settings */
    float fuse_wc, fuse_ki, wheel_tf, mm_kp, mm_ki, mm_ref_max, incl_tau, bemf;
    float wheel_alpha, incl_alpha; /* from wheel_tf, incl_tau */
    /* the settings as fixed-point coefficients (est_set_param, est_init) */
    fx_kmul_t k_incl, k_wheel, k_wcdt, k_bias, k_bemf, k_mmkp, k_mmki_dt;
    int32_t mm_lim_q16;
    uint8_t fused;          /* fuse_wc > 0 */
    uint32_t theta_ref_bits; /* the float setpoint last converted ... */
    int32_t theta_ref_q28;  /* ... and its value */
    /* state */
    int32_t theta, bias, incl_model, wheel, mm_int;
    uint16_t enc_prev;
    uint8_t primed;
} est_t;

typedef struct {
    ctl_meas_t meas;         /* what the law gets */
    int32_t wheel_speed_q16; /* rad/s · 2^16, flywheel relative to the body, for the duty map */
} est_out_t;

static inline float est_wheel_speed(const est_out_t *o) { return (float)o->wheel_speed_q16 * (1.0f / 65536.0f); }

void est_init(est_t *e);   /* default settings, state reset */
void est_reset(est_t *e);  /* state only: primes again from the next sample */
/* 0 on success, -1 unknown index, -2 bad value (left unchanged). */
int est_set_param(est_t *e, uint8_t index, float value);
/* One period from the raw counts (the runtime's path): inclinometer count, gyro count,
 * flywheel encoder count, configured lean setpoint (rad). */
est_out_t est_step_raw(est_t *e, int16_t incl, int16_t gyro, uint16_t fly_enc, float theta_ref);
/* The same stage from SI inputs (tests, host tools): raw inclinometer angle (rad), raw
 * gyro rate (rad/s), flywheel encoder count, configured lean setpoint (rad). */
est_out_t est_step(est_t *e, float theta_incl, float gyro, uint16_t fly_enc, float theta_ref);

#endif
