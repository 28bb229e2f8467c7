#include "runtime/estimator.h"

#include <math.h>

static float clampf(float v, float lim) { return v > lim ? lim : (v < -lim ? -lim : v); }

static void update_alpha(est_t *e)
{
    /* Exact first-order discretisation; expf runs on CONFIG only, never per period. */
    e->wheel_alpha = e->wheel_tf > 0.0f ? 1.0f - expf(-CTL_DT_S / e->wheel_tf) : 1.0f;
    e->incl_alpha = e->incl_tau > 0.0f ? 1.0f - expf(-CTL_DT_S / e->incl_tau) : 1.0f;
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
    update_alpha(e);
    est_reset(e);
}

void est_reset(est_t *e)
{
    e->theta = e->bias = e->incl_model = e->wheel = e->mm_int = 0.0f;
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
        return 0;
    case RT_PARAM_FUSE_KI:
        if (v > 1000.0f) return -2;
        e->fuse_ki = v;
        return 0;
    case RT_PARAM_WHEEL_TF:
        if (v > 10.0f) return -2;
        e->wheel_tf = v;
        update_alpha(e);
        return 0;
    case RT_PARAM_MM_KP:
        if (v > 0.1f) return -2;
        e->mm_kp = v;
        return 0;
    case RT_PARAM_MM_KI:
        if (v > 0.1f) return -2;
        e->mm_ki = v;
        return 0;
    case RT_PARAM_MM_REF_MAX:
        if (v > 0.1745f) return -2;
        e->mm_ref_max = v;
        return 0;
    case RT_PARAM_INCL_TAU:
        if (v > 2.0f) return -2;
        e->incl_tau = v;
        update_alpha(e);
        return 0;
    default: /* RT_PARAM_BEMF */
        if (v > 1.0f) return -2;
        e->bemf = v;
        return 0;
    }
}

est_out_t est_step(est_t *e, float theta_incl, float gyro, uint16_t fly_enc, float theta_ref)
{
    est_out_t o;
    if (!e->primed) {
        /* Start from the inclinometer: the robot is near rest when armed. */
        e->theta = e->incl_model = theta_incl;
        e->enc_prev = fly_enc;
        e->primed = 1;
    }
    if (e->fuse_wc > 0.0f) {
        e->incl_model += e->incl_alpha * (e->theta - e->incl_model);
        float err = theta_incl - e->incl_model;
        float rate = gyro - e->bias;
        e->theta += CTL_DT_S * (rate + e->fuse_wc * err);
        e->bias -= CTL_DT_S * e->fuse_ki * err;
        o.meas.theta = e->theta;
        o.meas.theta_dot = rate;
    } else {
        o.meas.theta = theta_incl;
        o.meas.theta_dot = gyro;
    }

    /* Unsigned subtraction then int16: correct through the counter's wrap as long as
     * |Δ| < 32768 counts per period (far beyond the motor's no-load speed). */
    int16_t d = (int16_t)(uint16_t)(fly_enc - e->enc_prev);
    e->enc_prev = fly_enc;
    float w_raw = (float)d * (RT_FLY_RAD_PER_COUNT / CTL_DT_S);
    e->wheel += e->wheel_alpha * (w_raw - e->wheel);
    o.wheel_speed = e->bemf * e->wheel;

    float shift = e->mm_kp * e->wheel + e->mm_ki * e->mm_int;
    float lim = e->mm_ref_max;
    /* Conditional integration: stop winding up while the shift is clamped the same way. */
    if (!((shift >= lim && e->wheel > 0.0f) || (shift <= -lim && e->wheel < 0.0f)))
        e->mm_int += CTL_DT_S * e->wheel;
    o.meas.theta_ref = theta_ref - clampf(shift, lim);
    return o;
}
