/* Fuzzy baselines on a 3x3 Gaussian grid over (e = θ − θ_ref, θ̇): a Mamdani-like
 * law with singleton consequents and a Takagi–Sugeno law with linear consequents,
 * both defuzzified by the weighted average (centre of gravity of singletons).
 * Widths equal the centre spacing; exp through the fixed-point table. */
#include "control/fx.h"
#include "control/laws.h"

/* With centres −a, 0, a, width a and a weighted average, a linear consequent
 * table c·x_i gives slope γ·c at the origin, γ = 4e^{-1}/(1 + 2e^{-1}). */
#define FZ_GAMMA 0.84776f

/* Memberships in Q15 of x on the grid −a, 0, a with width a: u = x/a in Q12 (one
 * float multiply by the cached 4096/a), z_i = u − (i−1) in Q12, z² in Q24 is exactly the
 * Q8.24 argument of the exp table. Returns Σμ (Q15, up to 3·32767). */
static uint32_t memberships_q(float x, float s, uint16_t mu[CTL_FZ_N])
{
    int16_t u = fx_from_float(x, s);
    /* beyond ±7 widths every membership is below exp(−36): clamp so z fits int16 */
    if (u > 28671) u = 28671;
    if (u < -28671) u = -28671;
    uint32_t sum = 0;
    for (uint8_t i = 0; i < CTL_FZ_N; ++i) {
        int16_t z = (int16_t)(u - 4096 * ((int16_t)i - 1));
        mu[i] = (uint16_t)fx_exp_neg_q24((uint32_t)fx_mul(z, z));
        sum += mu[i];
    }
    return sum;
}

/* Σμ·Σν ≤ 1e-6 in real units (the float law's fallback test), with Q15 sums. */
static uint8_t weights_vanish(uint32_t smu, uint32_t snu)
{
    return smu == 0 || snu == 0 ||
           (smu < 1074u && snu < 1074u && fx_umul((uint16_t)smu, (uint16_t)snu) <= 1073u);
}

/* n_i = w_i / Σw in Q15 through the table reciprocal (relative error ≤ 2^-14): a
 * 16x16 product and byte shifts instead of a division. */
static void normalise(const uint16_t w[CTL_FZ_N], uint32_t sum, uint16_t n[CTL_FZ_N])
{
    fx_pf_t r = fx_pf_recip(fx_pf_from_u32(sum));
    int16_t sh = (int16_t)(-(r.e + 15)); /* n = w·m·2^(e+15) */
    for (uint8_t i = 0; i < CTL_FZ_N; ++i) {
        uint32_t p = fx_umul(w[i], r.m);
        uint8_t k = (uint8_t)sh;
        if (sh <= 0) {
            n[i] = (uint16_t)p; /* only for Σw = 1, where p <= 32768 */
            continue;
        }
        if (k >= 16) {
            p >>= 16;
            k -= 16;
        }
        if (k >= 8) {
            p >>= 8;
            k -= 8;
        }
        n[i] = (uint16_t)(p >> k);
    }
}

static fx_coef_t q15_coef(uint16_t w)
{
    /* w/32768 as c·2^-16 (w <= 32768 after normalisation) */
    fx_coef_t k;
    if (w >= 32768u) {
        k.c = 0;
        k.sh = FX_COEF_ONE;
    } else {
        k.c = (uint16_t)(w << 1);
        k.sh = 0;
    }
    return k;
}

static void fuzzy_quantise(ctl_fuzzy_t *f)
{
    f->s_th = 4096.0f / f->a_th;
    f->s_dth = 4096.0f / f->a_dth;
    for (uint8_t i = 0; i < CTL_FZ_N; ++i)
        for (uint8_t j = 0; j < CTL_FZ_N; ++j) f->out_q[i][j] = fx_from_float(f->out[i][j], 128.0f);
}

static void fuzzy_build(ctl_fuzzy_t *f)
{
    for (uint8_t i = 0; i < CTL_FZ_N; ++i)
        for (uint8_t j = 0; j < CTL_FZ_N; ++j)
            f->out[i][j] = (f->kp * f->a_th * (float)((int8_t)i - 1) +
                            f->kd * f->a_dth * (float)((int8_t)j - 1)) / FZ_GAMMA;
    fuzzy_quantise(f);
}

void fuzzy_defaults(ctl_fuzzy_t *f)
{
    /* Same small-signal PD as the PID baseline; outer rules give ±kp·a/γ ≈ 8.8 N·m,
     * beyond τ_max: the law's own clamp saturates it. */
    f->a_th = 0.05f;
    f->a_dth = 0.5f;
    f->kp = 150.0f;
    f->kd = 18.0f;
    fuzzy_build(f);
}

int fuzzy_set_param(ctl_fuzzy_t *f, uint8_t index, float v)
{
    if (index >= 10 && index < 10 + CTL_FZ_N * CTL_FZ_N) {
        if (!(v >= -100.0f && v <= 100.0f)) return -2;
        f->out[(index - 10) / CTL_FZ_N][(index - 10) % CTL_FZ_N] = v; /* one singleton */
        fuzzy_quantise(f);
        return 0;
    }
    switch (index) {
    case 0: if (!(v >= 0.0f && v <= 1e4f)) return -2; f->kp = v; break;
    case 1: if (!(v >= 0.0f && v <= 1e3f)) return -2; f->kd = v; break;
    case 2: if (!(v >= 1e-3f && v <= 1.0f)) return -2; f->a_th = v; break;
    case 3: if (!(v >= 1e-2f && v <= 20.0f)) return -2; f->a_dth = v; break;
    default: return -1;
    }
    fuzzy_build(f); /* a grid parameter rebuilds the singleton table */
    return 0;
}

float fuzzy_step(ctl_fuzzy_t *f, const ctl_meas_t *m)
{
    float e = m->theta - m->theta_ref;
    uint16_t mu[CTL_FZ_N], nu[CTL_FZ_N];
    uint32_t smu = memberships_q(e, f->s_th, mu);
    uint32_t snu = memberships_q(m->theta_dot, f->s_dth, nu);
    /* Far outside the grid every weight underflows the table: fall back to the
     * small-signal PD (ctl_step saturates it) so the law still pushes back. */
    if (weights_vanish(smu, snu)) return f->kp * e + f->kd * m->theta_dot;
    /* Product t-norm and weighted average: Σ_ij μ_i ν_j out_ij / (Σμ Σν) =
     * Σ_i m_i (Σ_j n_j out_ij) with the normalised weights m, n, so every partial
     * sum is a weighted average of singletons (N·m·2^22, no overflow). */
    uint16_t mn[CTL_FZ_N], nn[CTL_FZ_N];
    normalise(mu, smu, mn);
    normalise(nu, snu, nn);
    int32_t u = 0;
    for (uint8_t i = 0; i < CTL_FZ_N; ++i) {
        int32_t r = 0;
        for (uint8_t j = 0; j < CTL_FZ_N; ++j) r += fx_mulsu(f->out_q[i][j], nn[j]);
        u += fx_coef_mul(r, q15_coef(mn[i]));
    }
    return fx_to_float_p2(u, 22);
}

static void tsfuzzy_quantise(ctl_tsfuzzy_t *f)
{
    f->s_th = 4096.0f / f->a_th;
    f->s_dth = 4096.0f / f->a_dth;
    for (uint8_t i = 0; i < CTL_FZ_N; ++i) {
        f->p_q[i] = fx_i32_from_float_p2(f->p[i], 8);
        f->d_q[i] = fx_i32_from_float_p2(f->d[i], 8);
    }
}

void tsfuzzy_defaults(ctl_tsfuzzy_t *f)
{
    /* Gain scheduling: stiffer and more damped rules for large |e| and |θ̇|. */
    f->a_th = 0.05f;
    f->a_dth = 0.5f;
    f->p[0] = f->p[2] = 195.0f;
    f->p[1] = 150.0f;
    f->d[0] = f->d[2] = 21.0f;
    f->d[1] = 18.0f;
    tsfuzzy_quantise(f);
}

int tsfuzzy_set_param(ctl_tsfuzzy_t *f, uint8_t index, float v)
{
    switch (index) {
    case 0: if (!(v >= 0.0f && v <= 1e4f)) return -2; f->p[1] = v; break;
    case 1: if (!(v >= 0.0f && v <= 1e4f)) return -2; f->p[0] = f->p[2] = v; break;
    case 2: if (!(v >= 0.0f && v <= 1e3f)) return -2; f->d[1] = v; break;
    case 3: if (!(v >= 0.0f && v <= 1e3f)) return -2; f->d[0] = f->d[2] = v; break;
    case 4: if (!(v >= 1e-3f && v <= 1.0f)) return -2; f->a_th = v; break;
    case 5: if (!(v >= 1e-2f && v <= 20.0f)) return -2; f->a_dth = v; break;
    default: return -1;
    }
    tsfuzzy_quantise(f);
    return 0;
}

float tsfuzzy_step(ctl_tsfuzzy_t *f, const ctl_meas_t *m)
{
    float e = m->theta - m->theta_ref;
    uint16_t mu[CTL_FZ_N], nu[CTL_FZ_N];
    uint32_t smu = memberships_q(e, f->s_th, mu);
    uint32_t snu = memberships_q(m->theta_dot, f->s_dth, nu);
    if (weights_vanish(smu, snu)) return f->p[0] * e + f->d[0] * m->theta_dot; /* outer rule */
    /* Under the product t-norm the rule sum factors exactly:
     *   Σ_ij μ_i ν_j (p_i e + d_j θ̇) / (Σμ Σν) = (Σ_i m_i p_i)·e + (Σ_j n_j d_j)·θ̇
     * with the normalised weights: two 3-term weighted averages of the gains. */
    uint16_t mn[CTL_FZ_N], nn[CTL_FZ_N];
    normalise(mu, smu, mn);
    normalise(nu, snu, nn);
    int32_t p = 0, d = 0;
    for (uint8_t i = 0; i < CTL_FZ_N; ++i) {
        p += fx_coef_mul(f->p_q[i], q15_coef(mn[i]));
        d += fx_coef_mul(f->d_q[i], q15_coef(nn[i]));
    }
    return fx_to_float_p2(p, 8) * e + fx_to_float_p2(d, 8) * m->theta_dot;
}
