#include "runtime/actuation.h"

#include "runtime/convert.h"
#include "runtime/sat.h"
#include "runtime/runtime.h"

static uint32_t float_bits(float x)
{
    union {
        float f;
        uint32_t u;
    } c = {x};
    return c.u;
}

static void set_tau_max(act_t *a, float tau_max)
{
    a->map.tau_max = tau_max;
    a->tau_max_bits = float_bits(tau_max);
    a->tau_max_q22 = fx_i32_from_float_p2(tau_max, 22);
}

static fx_kmul_t coef(float k) { return fx_kmul_from_coef(fx_coef_from_float(k)); }

void actuation_init(act_t *a)
{
    ctl_duty_map_default(&a->map);
    ctl_drive_init(&a->drive);
    const ctl_drive_t *d = &a->drive;
    /* CONFIG-time float work: every per-period product becomes one fx_coef_t. */
    set_tau_max(a, a->map.tau_max);
    a->k_dpn = coef(a->map.duty_per_nm * (1.0f / 64.0f));
    a->k_bemf = coef(a->map.bemf_duty);
    a->k_p = coef(d->kp * RT_ENC_M_PER_COUNT * 256.0f);
    a->k_i = coef(d->ki * CTL_DT_S * RT_ENC_M_PER_COUNT * 65536.0f);
    a->k_d = coef(d->kd * RT_ENC_M_PER_COUNT / CTL_DT_S);
    a->k_f = coef(CTL_DT_S / (d->tf + CTL_DT_S));
    a->duty_max_q16 = fx_i32_from_float_p2(d->duty_max, 16);
    a->i_limit_q24 = fx_i32_from_float_p2(d->i_limit, 24);
    a->x_ref_bits = 0; /* +0.0f */
    a->x_ref_q8 = 0;
    actuation_reset(a);
}

void actuation_reset(act_t *a)
{
    ctl_drive_reset(&a->drive);
    a->enc_prev = a->v_f = a->integ = 0;
    a->primed = 0;
}

int16_t actuation_quantise(float duty)
{
    if (!(duty == duty)) return 0; /* NaN */
    float v = duty * (float)RT_PWM_MAX;
    if (v >= (float)RT_PWM_MAX) return RT_PWM_MAX;
    if (v <= -(float)RT_PWM_MAX) return -RT_PWM_MAX;
    return (int16_t)(v >= 0.0f ? v + 0.5f : v - 0.5f);
}

int16_t actuation_quantise_q16(int32_t d)
{
    uint32_t m = d < 0 ? (uint32_t)0 - (uint32_t)d : (uint32_t)d;
    if (m >= 65536ul) return d < 0 ? -RT_PWM_MAX : RT_PWM_MAX;
    /* |d|·255 = (|d| << 8) − |d|: a byte move and a subtract */
    uint16_t q = (uint16_t)((((m << 8) - m) + 32768ul) >> 16);
    return d < 0 ? (int16_t)-(int16_t)q : (int16_t)q;
}

static int32_t clamp32(int32_t v, int32_t lim) { return v > lim ? lim : (v < -lim ? -lim : v); }

/* ctl_drive_step in fixed point at dt = CTL_DT_S (same equations, see controller.c). */
static int32_t drive_step(act_t *a, int32_t enc, float x_ref)
{
    uint32_t xb = float_bits(x_ref);
    if (xb != a->x_ref_bits) { /* CONFIG or a moving SENSOR reference: one conversion */
        a->x_ref_bits = xb;
        a->x_ref_q8 = fx_i32_from_float_p2(x_ref * (1.0f / RT_ENC_M_PER_COUNT), 8);
    }
    if (!a->primed) {
        a->enc_prev = enc;
        a->primed = 1;
    }
    int32_t dx = rt_sub_sat32(enc, a->enc_prev);
    a->enc_prev = enc;
    dx = clamp32(dx, 32767); /* counts per period; the wheel does < 100 */
    int32_t vraw = dx * 65536;
    a->v_f = rt_add_sat32(a->v_f, fx_kmul(rt_sub_sat32(vraw, a->v_f), a->k_f));
    int32_t x_q8 = clamp32(enc, 0x7FFFFF) * 256;
    int32_t e = rt_sub_sat32(a->x_ref_q8, x_q8);
    a->integ = clamp32(rt_add_sat32(a->integ, fx_kmul(e, a->k_i)), a->i_limit_q24);
    int32_t u = rt_add_sat32(fx_kmul(e, a->k_p), a->integ / 256);
    u = rt_sub_sat32(u, fx_kmul(a->v_f, a->k_d));
    return clamp32(u, a->duty_max_q16);
}

act_result_t actuation_step(act_t *a, const ctl_t *c, float tau, int32_t wheel_speed_q16,
                            int32_t enc, float x_ref)
{
    act_result_t r;
    /* The law's own clamp is the torque limit the map saturates at. */
    if (float_bits(c->tau_max) != a->tau_max_bits) set_tau_max(a, c->tau_max);
    /* ctl_torque_to_duty: clamp(τ, ±τ_max)·duty_per_nm + bemf_duty·ω, clamp ±1 (NaN
     * torque -> 0 by the conversion) */
    int32_t t = fx_i32_from_float_p2_fast(tau, 22);
    int32_t tc = clamp32(t, a->tau_max_q22);
    int32_t dl = rt_add_sat32(fx_kmul(tc, a->k_dpn), fx_kmul(wheel_speed_q16, a->k_bemf));
    dl = clamp32(dl, 65536);
    int32_t dd = drive_step(a, enc, x_ref);
    r.duty_lean = actuation_quantise_q16(dl);
    r.duty_drive = actuation_quantise_q16(dd);
    r.sat_lean = (uint8_t)(t >= a->tau_max_q22 || t <= -a->tau_max_q22 || dl >= 65536 || dl <= -65536);
    r.sat_drive = (uint8_t)(dd >= a->duty_max_q16 || dd <= -a->duty_max_q16);
    return r;
}
