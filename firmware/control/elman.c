/* Elman network baseline: 2 inputs, 4 tanh hidden units, context layer = hidden
 * outputs of the previous step, linear output. Fixed weights, no online training:
 * the output weights are solved so the network's small-signal gain equals a PD law
 * that balances the default plant (docs/controllers.md, "Elman"). */
#include "control/fx.h"
#include "control/laws.h"

#include <string.h>

/* Input weights W = [[1, 0], [0, 1], [.5, .5], [.5, −.5]] and output weights v_3 = 1,
 * v_4 = 0.5 of the two mixing units. W is fixed, so the step uses its structure (a sum,
 * a difference and a halving) instead of eight multiplies. */
static const float el_v34[2] = {1.0f, 0.5f};

/* Pre-activations are Q12 int16: beyond |a| = 8, tanh(a) rounds to ±1 in Q15, so the
 * clamp costs nothing; the inputs are kept in int32 (±256) until the sums are formed,
 * so a mixing unit sees (x0 ± x1)/2 of the unclamped inputs. */
#define EL_X_LIM (256l * 4096l)

static int16_t clamp_q12(int32_t a) { return a > 32767 ? 32767 : (a < -32767 ? -32767 : (int16_t)a); }

/* tanh(a), a in Q12, result Q15: tanh|a| = (1 − E)/(1 + E), E = exp(−2|a|).
 * 2|a| in Q11 has the same integer as |a| in Q12, so its bits index the exp table
 * directly (Q8.24 would be |a| << 13, a 13-step shift loop on the AVR). 1/(1 + E) comes
 * from the reciprocal table, whose domain [2^15, 2^16) is exactly 32768 + E in Q15. */
static int16_t tanh_q12(int16_t a)
{
    uint16_t ax = a < 0 ? (uint16_t)-a : (uint16_t)a; /* < 2^15: a is clamped */
    uint8_t n = (uint8_t)(ax >> 11);                  /* whole part of 2|a|, < 16 */
    uint8_t i = (uint8_t)(ax >> 3);                   /* 1/256 steps */
    uint8_t frac = (uint8_t)(ax << 5);                /* interpolation weight */
    uint16_t lo = FX_READ_U16(&fx_exp_frac[i]);
    uint16_t hi = FX_READ_U16(&fx_exp_frac[i + 1]);
    uint16_t ef = (uint16_t)(lo - (uint16_t)(((uint16_t)(lo - hi) * (uint16_t)frac + 128u) >> 8));
    uint32_t p = fx_umul(ef, FX_READ_U16(&fx_exp_whole[n]));
    uint16_t e = (uint16_t)((uint16_t)((p + (1ul << 16)) >> 16) >> 1); /* E, Q15, < 2^15 */
    uint8_t ri = (uint8_t)(e >> 7);
    uint8_t rf = (uint8_t)(e & 0x7Fu);
    uint16_t rlo = FX_READ_U16(&fx_recip_tab[ri]);
    uint16_t rhi = FX_READ_U16(&fx_recip_tab[ri + 1]);
    uint16_t rr = (uint16_t)(rlo - (uint16_t)(((uint16_t)(rlo - rhi) * rf + 64u) >> 7)); /* 2^30/(2^15+E) */
    /* (2^15 − E)·rr ≤ 2^30: Q15 after >> 15, rounded; (p << 1) >> 16 avoids a shift loop */
    uint32_t q = fx_umul((uint16_t)(32768u - e), rr) + (1ul << 14);
    uint16_t t = (uint16_t)((q << 1) >> 16);
    if (t > 32767u) t = 32767u;
    return a < 0 ? (int16_t)-(int16_t)t : (int16_t)t;
}

static void elman_quantise(ctl_elman_t *n)
{
    n->s_th = 4096.0f / n->th_s;
    n->s_dth = 4096.0f / n->dth_s;
    n->ctx_q = fx_from_float(n->ctx, 32768.0f);
    /* One shift for the four output weights: the largest |v| gets 13 bits (so the sum
     * of four products with Q15 outputs stays below 2^30). |v| ≥ v_3 = 1 and
     * |v| ≤ kd·dth_s + 1 ≤ 2·10^4 bound it to 2^-2 .. 2^12. */
    float vmax = 0.0f;
    for (uint8_t j = 0; j < CTL_EL_H; ++j) {
        float a = n->vout[j] < 0.0f ? -n->vout[j] : n->vout[j];
        if (a > vmax) vmax = a;
    }
    int8_t sh = 12;
    float scale = 4096.0f; /* 2^sh */
    while (sh > -2 && vmax * scale >= 8191.0f) {
        scale *= 0.5f;
        sh--;
    }
    for (uint8_t j = 0; j < CTL_EL_H; ++j) n->v_q[j] = fx_from_float(n->vout[j], scale);
    n->v_fsh = (uint8_t)(15 + sh);
}

static void elman_build(ctl_elman_t *n)
{
    /* Linearised around 0 with context weight c: h = W·x/(1 − c), so the output gain
     * on x_i is Σ_j v_j W_ji/(1 − c); solve v_1, v_2 for (kp·th_s, kd·dth_s). */
    float g = 1.0f - n->ctx;
    n->vout[2] = el_v34[0];
    n->vout[3] = el_v34[1];
    n->vout[0] = g * n->kp * n->th_s - 0.5f * (el_v34[0] + el_v34[1]);
    n->vout[1] = g * n->kd * n->dth_s - 0.5f * (el_v34[0] - el_v34[1]);
    elman_quantise(n);
}

void elman_defaults(ctl_elman_t *n)
{
    n->kp = 150.0f;
    n->kd = 18.0f;
    n->th_s = 0.05f;
    n->dth_s = 0.5f;
    n->ctx = 0.25f;
    memset(n->h, 0, sizeof n->h);
    elman_build(n);
}

void elman_reset(ctl_elman_t *n) { memset(n->h, 0, sizeof n->h); }

int elman_set_param(ctl_elman_t *n, uint8_t index, float v)
{
    switch (index) {
    case 0: if (!(v >= 0.0f && v <= 1e4f)) return -2; n->kp = v; break;
    case 1: if (!(v >= 0.0f && v <= 1e3f)) return -2; n->kd = v; break;
    case 2: if (!(v >= 1e-3f && v <= 1.0f)) return -2; n->th_s = v; break;
    case 3: if (!(v >= 1e-2f && v <= 20.0f)) return -2; n->dth_s = v; break;
    case 4: if (!(v >= 0.0f && v <= 0.9f)) return -2; n->ctx = v; break;
    default: return -1;
    }
    elman_build(n);
    return 0;
}

float elman_step(ctl_elman_t *n, const ctl_meas_t *m)
{
    int32_t x0 = fx_i32_from_float_p2_fast((m->theta - m->theta_ref) * n->s_th, 0);
    int32_t x1 = fx_i32_from_float_p2_fast(m->theta_dot * n->s_dth, 0);
    x0 = x0 > EL_X_LIM ? EL_X_LIM : (x0 < -EL_X_LIM ? -EL_X_LIM : x0);
    x1 = x1 > EL_X_LIM ? EL_X_LIM : (x1 < -EL_X_LIM ? -EL_X_LIM : x1);
    int32_t wx[CTL_EL_H] = {x0, x1, (x0 + x1) >> 1, (x0 - x1) >> 1}; /* W·x, Q12 */
    int32_t out = 0;
    for (uint8_t j = 0; j < CTL_EL_H; ++j) {
        /* ctx·h(N−1): Q15·Q15 high word is Q14, two more bits to Q12 */
        int16_t c = (int16_t)((fx_hi16(fx_mul(n->ctx_q, n->h[j])) + 2) >> 2);
        int16_t h = tanh_q12(clamp_q12(wx[j] + c));
        n->h[j] = h;
        out += fx_mul(n->v_q[j], h);
    }
    return fx_to_float_p2(out, n->v_fsh);
}
