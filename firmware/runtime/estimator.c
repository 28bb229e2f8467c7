#include "runtime/estimator.h"

#include <math.h>

#include "runtime/convert.h"
#include "runtime/sat.h"

static fx_kmul_t coef(float k) { return fx_kmul_from_coef(fx_coef_from_float(k)); }

static void update_coefs(est_t *e)
{
    /* Exact first-order discretisation; expf and the float products run on CONFIG
     * only, never per period. Units of each product: estimator.h, "Fixed-point". */
    e->wheel_alpha = e->wheel_tf > 0.0f ? 1.0f - expf(-CTL_DT_S / e->wheel_tf) : 1.0f;
    e->incl_alpha = e->incl_tau > 0.0f ? 1.0f - expf(-CTL_DT_S / e->incl_tau) : 1.0f;
    e->k_incl = coef(e->incl_alpha);
    e->k_wheel = coef(e->wheel_alpha);
    e->k_wcdt = coef(e->fuse_wc * CTL_DT_S);          /* Q28 error -> Q28 angle */
    e->k_bias = coef(e->fuse_ki * CTL_DT_S * 0.5f);   /* Q28 -> Q27 rate */
    e->k_bemf = coef(e->bemf);
    e->k_mmkp = coef(e->mm_kp);                       /* Q16 speed -> Q16 rad */
    /* the integrator holds mm_ki·∫ω dt (one product per period instead of two):
     * Q16 speed · mm_ki·dt·2^8 -> rad·2^24 */
    e->k_mmki_dt = coef(e->mm_ki * CTL_DT_S * 256.0f);
    e->mm_lim_q16 = fx_i32_from_float_p2(e->mm_ref_max, 16);
    e->fused = e->fuse_wc > 0.0f;
}

void est_init(est_t *e)
{
    e->fuse_wc = RT_FUSE_WC_DEFAULT;
    e->fuse_ki = RT_FUSE_KI_DEFAULT;
    e->wheel_tf = RT_WHEEL_TF_DEFAULT;
    e->mm_kp = RT_MM_KP_DEFAULT;
    e->mm_ki = RT_MM_KI_DEFAULT;
    e->mm_ref_max = RT_MM_REF_MAX_DEFAULT;
    e->incl_tau = RT_INCL_TAU_DEFAULT;
    e->bemf = RT_BEMF_DEFAULT;
    update_coefs(e);
    e->theta_ref_bits = 0; /* +0.0f */
    e->theta_ref_q28 = 0;
    est_reset(e);
}

void est_reset(est_t *e)
{
    e->theta = e->bias = e->incl_model = e->wheel = e->mm_int = 0;
    e->enc_prev = 0;
    e->primed = 0;
}

int est_set_param(est_t *e, uint8_t index, float v)
{
    if (index < RT_PARAM_FIRST || index > RT_PARAM_LAST) return -1;
    /* Bounds keep the forward-Euler steps stable at 1.5 ms (wc·dt, ki·dt² ≪ 1). */
    if (!isfinite(v) || v < 0.0f) return -2;
    switch (index) {
    case RT_PARAM_FUSE_WC:
        if (v > 100.0f) return -2;
        e->fuse_wc = v;
        break;
    case RT_PARAM_FUSE_KI:
        if (v > 1000.0f) return -2;
        e->fuse_ki = v;
        break;
    case RT_PARAM_WHEEL_TF:
        if (v > 10.0f) return -2;
        e->wheel_tf = v;
        break;
    case RT_PARAM_MM_KP:
        if (v > 0.1f) return -2;
        e->mm_kp = v;
        break;
    case RT_PARAM_MM_KI:
        if (v > 0.1f) return -2;
        e->mm_ki = v;
        break;
    case RT_PARAM_MM_REF_MAX:
        if (v > 0.1745f) return -2;
        e->mm_ref_max = v;
        break;
    case RT_PARAM_INCL_TAU:
        if (v > 2.0f) return -2;
        e->incl_tau = v;
        break;
    default: /* RT_PARAM_BEMF */
        if (v > 1.0f) return -2;
        e->bemf = v;
        break;
    }
    update_coefs(e);
    return 0;
}

/* The fused part: angles rad·2^28, rates rad/s·2^27 (estimator.h). Fills
 * meas.theta and meas.theta_dot only when fusing; the callers pass the raw sample
 * through otherwise. Inlined into both callers: as a call, its 16-byte result went
 * through memory once more (~80 cycles of est_step_raw). */
static inline __attribute__((always_inline)) est_out_t step_q(est_t *e, int32_t th_incl, int32_t gyro, uint16_t fly_enc,
                        float theta_ref)
{
    est_out_t o;
    if (!e->primed) {
        /* Start from the inclinometer: the robot is near rest when armed. */
        e->theta = e->incl_model = th_incl;
        e->enc_prev = fly_enc;
        e->primed = 1;
    }
    if (e->fused) {
        e->incl_model = rt_add_sat32(e->incl_model,
                                     fx_kmul(rt_sub_sat32(e->theta, e->incl_model), e->k_incl));
        int32_t err = rt_sub_sat32(th_incl, e->incl_model);
        int32_t rate = rt_sub_sat32(gyro, e->bias);
        /* dt·rate: Q27 -> Q28 is ×2, so the factor is 2·dt = 0.003 = 50 332·2^-24 */
        static const fx_kmul_t k_dt2 = {50332u, 128u, 1u, 0u, 0u, 0u};
        /* A plain add: |rate|, |err| <= 2^31 and the factors are 0.003 and wc·dt <=
         * 100·0.0015 = 0.15 (est_set_param's bound), so |sum| <= 0.153·2^31 + 1. */
        e->theta = rt_add_sat32(e->theta, fx_kmul(rate, k_dt2) + fx_kmul(err, e->k_wcdt));
        e->bias = rt_sub_sat32(e->bias, fx_kmul(err, e->k_bias));
        o.meas.theta = fx_to_float_p2(e->theta, 28);
        o.meas.theta_dot = fx_to_float_p2(rate, 27);
    }

    /* Unsigned subtraction then int16: correct through the counter's wrap as long as
     * |Δ| < 32768 counts per period (far beyond the motor's no-load speed). */
    int16_t d = (int16_t)(uint16_t)(fly_enc - e->enc_prev);
    e->enc_prev = fly_enc;
    /* int16 × uint16, exact: inline MULs (the C product is a __usmulhisi3 call) */
    int32_t w_raw = fx_mulsu(d, RT_FLY_Q16_PER_COUNT);
    e->wheel = rt_add_sat32(e->wheel, fx_kmul(rt_sub_sat32(w_raw, e->wheel), e->k_wheel));
    o.wheel_speed_q16 = fx_kmul(e->wheel, e->k_bemf);

    /* mm_int >> 8: rad·2^24 -> 2^16, a byte move. A plain add: |wheel| <= 2^31 and
     * mm_kp <= 0.1 (est_set_param), so |mm_kp·wheel| <= 0.1·2^31 + 1, and
     * |mm_int >> 8| <= 2^23: |sum| < 0.11·2^31. */
    int32_t shift = fx_kmul(e->wheel, e->k_mmkp) + (e->mm_int >> 8);
    int32_t lim = e->mm_lim_q16;
    /* Conditional integration: stop winding up while the shift is clamped the same way. */
    if (!((shift >= lim && e->wheel > 0) || (shift <= -lim && e->wheel < 0)))
        e->mm_int = rt_add_sat32(e->mm_int, fx_kmul(e->wheel, e->k_mmki_dt));
    shift = shift > lim ? lim : (shift < -lim ? -lim : shift);
    union {
        float f;
        uint32_t u;
    } r = {theta_ref};
    if (r.u != e->theta_ref_bits) { /* the setpoint changes on CONFIG only */
        e->theta_ref_bits = r.u;
        e->theta_ref_q28 = fx_i32_from_float_p2(theta_ref, 28);
    }
    /* |shift| <= mm_ref_max <= 0.1745 rad (est_set_param), so the Q16 -> Q28 shift
     * cannot overflow (|shift·4096| <= 0.1745·2^28 < 2^26), and the difference is a
     * plain subtract: |theta_ref_q28| <= 2^30 (fx_i32_from_float_p2 saturates there),
     * so |difference| < 2^30 + 2^26 < 2^31. */
    o.meas.theta_ref = fx_to_float_p2(e->theta_ref_q28 - shift * 4096, 28);
    return o;
}

est_out_t est_step_raw(est_t *e, int16_t incl, int16_t gyro, uint16_t fly_enc, float theta_ref)
{
    est_out_t o = step_q(e, fx_mul(incl, RT_INCL_Q28_PER_COUNT),
                         fx_mul(gyro, RT_GYRO_Q27_PER_COUNT), fly_enc, theta_ref);
    if (!e->fused) {
        o.meas.theta = rt_incl_rad(incl);
        o.meas.theta_dot = rt_gyro_rad_s(gyro);
    }
    return o;
}

est_out_t est_step(est_t *e, float theta_incl, float gyro, uint16_t fly_enc, float theta_ref)
{
    est_out_t o = step_q(e, fx_i32_from_float_p2(theta_incl, 28),
                         fx_i32_from_float_p2(gyro, 27), fly_enc, theta_ref);
    if (!e->fused) {
        o.meas.theta = theta_incl;
        o.meas.theta_dot = gyro;
    }
    return o;
}
