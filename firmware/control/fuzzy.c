/* Fuzzy baselines on a 3x3 Gaussian grid over (e = θ − θ_ref, θ̇): a Mamdani-like
 * law with singleton consequents and a Takagi–Sugeno law with linear consequents,
 * both defuzzified by the weighted average (centre of gravity of singletons).
 * Widths equal the centre spacing; exp through the fixed-point table. */
#include "control/fx.h"
#include "control/laws.h"

/* With centres −a, 0, a, width a and a weighted average, a linear consequent
 * table c·x_i gives slope γ·c at the origin, γ = 4e^{-1}/(1 + 2e^{-1}). */
#define FZ_GAMMA 0.84776f

static void memberships(float x, float a, float mu[CTL_FZ_N])
{
    float inv = 1.0f / a;
    for (uint8_t i = 0; i < CTL_FZ_N; ++i) {
        float z = (x - a * (float)((int8_t)i - 1)) * inv;
        mu[i] = fx_expf_neg(z * z);
    }
}

static void fuzzy_build(ctl_fuzzy_t *f)
{
    for (uint8_t i = 0; i < CTL_FZ_N; ++i)
        for (uint8_t j = 0; j < CTL_FZ_N; ++j)
            f->out[i][j] = (f->kp * f->a_th * (float)((int8_t)i - 1) +
                            f->kd * f->a_dth * (float)((int8_t)j - 1)) / FZ_GAMMA;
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
    float mu[CTL_FZ_N], nu[CTL_FZ_N];
    memberships(m->theta - m->theta_ref, f->a_th, mu);
    memberships(m->theta_dot, f->a_dth, nu);
    float num = 0.0f, den = 0.0f;
    for (uint8_t i = 0; i < CTL_FZ_N; ++i)
        for (uint8_t j = 0; j < CTL_FZ_N; ++j) {
            float w = mu[i] * nu[j]; /* product t-norm */
            num += w * f->out[i][j];
            den += w;
        }
    /* Far outside the grid every weight underflows the table: fall back to the
     * small-signal PD (ctl_step saturates it) so the law still pushes back. */
    if (!(den > 1e-6f)) {
        float e = m->theta - m->theta_ref;
        return f->kp * e + f->kd * m->theta_dot;
    }
    return num / den;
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
}

int tsfuzzy_set_param(ctl_tsfuzzy_t *f, uint8_t index, float v)
{
    switch (index) {
    case 0: if (!(v >= 0.0f && v <= 1e4f)) return -2; f->p[1] = v; return 0;
    case 1: if (!(v >= 0.0f && v <= 1e4f)) return -2; f->p[0] = f->p[2] = v; return 0;
    case 2: if (!(v >= 0.0f && v <= 1e3f)) return -2; f->d[1] = v; return 0;
    case 3: if (!(v >= 0.0f && v <= 1e3f)) return -2; f->d[0] = f->d[2] = v; return 0;
    case 4: if (!(v >= 1e-3f && v <= 1.0f)) return -2; f->a_th = v; return 0;
    case 5: if (!(v >= 1e-2f && v <= 20.0f)) return -2; f->a_dth = v; return 0;
    default: return -1;
    }
}

float tsfuzzy_step(ctl_tsfuzzy_t *f, const ctl_meas_t *m)
{
    float e = m->theta - m->theta_ref;
    float mu[CTL_FZ_N], nu[CTL_FZ_N];
    memberships(e, f->a_th, mu);
    memberships(m->theta_dot, f->a_dth, nu);
    float num = 0.0f, den = 0.0f;
    for (uint8_t i = 0; i < CTL_FZ_N; ++i)
        for (uint8_t j = 0; j < CTL_FZ_N; ++j) {
            float w = mu[i] * nu[j];
            num += w * (f->p[i] * e + f->d[j] * m->theta_dot);
            den += w;
        }
    if (!(den > 1e-6f)) return f->p[0] * e + f->d[0] * m->theta_dot; /* outer rule */
    return num / den;
}
