/* RIBTC: backstepping + adaptive output-recurrent TSK CMAC + robust H-infinity term,
 * in fixed point so that one step with all four adaptive laws fits the AVR budget.
 * Equations, formats and every interpretation of the paper: docs/controllers.md.
 *
 * Formats (value = integer / 2^F):
 *   x, x_r, m, v (forward, int16)  Q2.13    storage of m, v (int32)  Q2.29
 *   d = (x_r - m)/v  (int16)        Q3.12    s = Σ d² (uint32)        Q8.24
 *   b (int16)                        Q1.15    w = 1/v (int16)          Q6.9
 *   q (forward int16)                Q5.10    storage of q (int32)     Q5.26
 *   r (forward int16)                r·2^18   storage of r (int32)     r·2^34
 *   y_prev (int16)                   Q7.8     b·ψ, y (int32)           Q.23 / Q.20
 *   gradients G_m, G_v, h (int16)    Q6.9
 */
#include "control/fx.h"
#include "control/laws.h"

#include <string.h>

#define NF CTL_RB_NF
#define NI CTL_RB_NI

#define A_ONE 8192.0f               /* Q2.13 */
#define A_ST (536870912.0f)         /* Q2.29 = 2^29 */
#define Q_ST (67108864.0f)          /* Q5.26 = 2^26 */
#define R_ST (17179869184.0f)       /* 2^34 */
#define Q_MAX ((int32_t)(28.0f * Q_ST)) /* |q| <= 28 keeps Σ b·ψ inside int32 */
#define M_MAX ((int32_t)(3.99f * A_ST))
#define V_MAX ((int32_t)(3.99f * A_ST))
#define R_MAX ((int32_t)(0.124f * R_ST))
#define DEG (0.017453292519943295f)

/* Paper's initial values (section IV): simulation set in rad, experimental set in
 * degrees, converted here to SI so the network runs in one unit system. */
static const float sim_m[NF] = {-0.21f, -0.15f, -0.09f, -0.03f, 0.03f, 0.09f, 0.15f, 0.21f};
static const float sim_q0[NF] = {-10.0f, -7.5f, -5.0f, -2.5f, 2.5f, 5.0f, 7.5f, 10.0f};
static const float exp_m_deg[NF] = {-3.0f, -2.0f, -1.0f, -0.5f, 0.5f, 1.0f, 2.0f, 3.0f};
static const float exp_q0[NF] = {-1.5f, -1.125f, -0.75f, -0.375f, 0.375f, 0.75f, 1.125f, 1.5f};

static int32_t clamp32(int32_t x, int32_t lo, int32_t hi) { return x < lo ? lo : (x > hi ? hi : x); }

/* Saturating int32 add: a learning step can never wrap a parameter around. */
static int32_t add_sat(int32_t a, int32_t b)
{
    int32_t s;
    if (__builtin_add_overflow(a, b, &s)) return b > 0 ? INT32_MAX : INT32_MIN;
    return s;
}

/* g·G·4 with the product clamped first: one learning step moves a parameter by at
 * most 2^29 storage LSB (1 rad for m, v; 0.03 rad/(N·m) for r). */
static int32_t step_x4(int16_t g, uint8_t fine, int16_t grad)
{
    int32_t s = fx_mul(g, grad);
    if (fine) s >>= 8; /* g was scaled by 256 more: see rate2() */
    if (s > (1l << 27)) s = 1l << 27;
    if (s < -(1l << 27)) s = -(1l << 27);
    return s * 4;
}

static int16_t recip_w(int32_t v_st)
{
    /* 1/v in Q6.9 from v in Q2.29 (init and the rare large-jump path only). */
    float v = (float)v_st * (1.0f / A_ST);
    return fx_from_float(1.0f / v, 512.0f);
}

static float unit_scale(const ctl_ribtc_t *p) { return p->set ? 1.0f / DEG : 1.0f; }

static void update_kr(ctl_ribtc_t *p)
{
    /* u_R = (δ²+1)/(2δ²)·e2 with e2 in the set's unit (rad/s or deg/s), N·m out. */
    float d2 = p->delta * p->delta;
    p->kr = unit_scale(p) * (d2 + 1.0f) / (2.0f * d2);
}

void ribtc_load_network(ctl_ribtc_t *p)
{
    for (uint8_t k = 0; k < NF; ++k) {
        float m, v, r, q0, q1;
        if (p->set == 0) {
            m = sim_m[k]; v = 0.5f; r = 0.005f; q0 = sim_q0[k]; q1 = 5.0f;
        } else {
            m = exp_m_deg[k] * DEG; v = 1.9f * DEG; r = 0.1f * DEG; q0 = exp_q0[k];
            q1 = 0.15f / DEG;
        }
        p->q[k][0] = (int32_t)(q0 * Q_ST);
        p->q[k][1] = p->q[k][2] = (int32_t)(q1 * Q_ST);
        for (uint8_t i = 0; i < NI; ++i) {
            p->m[i][k] = (int32_t)(m * A_ST);
            p->v[i][k] = (int32_t)(v * A_ST);
            p->r[i][k] = (int32_t)(r * R_ST);
            p->w[i][k] = recip_w(p->v[i][k]);
        }
    }
    p->y_prev = 0;
    p->phase = 0;
    p->y = p->u_r = 0.0f;
}

static void set_defaults_of_set(ctl_ribtc_t *p)
{
    p->k1 = p->set ? 0.8f : 5.0f;
    p->delta = p->set ? 1.0f : 0.5f;
    update_kr(p);
    ribtc_load_network(p);
}

void ribtc_defaults(ctl_ribtc_t *p)
{
    memset(p, 0, sizeof *p);
    p->set = 0;
    p->adapt = 0x0F;
    p->amortise = 0;
    p->mu[0] = 1000.0f; p->mu[1] = p->mu[2] = p->mu[3] = 100.0f;
    p->eps = 1.0f;
    p->v_floor = 0.02f;
    set_defaults_of_set(p);
}

void ribtc_reset(ctl_ribtc_t *p) { ribtc_load_network(p); }

int ribtc_set_param(ctl_ribtc_t *p, uint8_t index, float v)
{
    switch (index) {
    case 0:
        if (!(v > 0.0f && v <= 100.0f)) return -2;
        p->k1 = v;
        return 0;
    case 1:
        if (!(v >= 0.05f && v <= 100.0f)) return -2;
        p->delta = v;
        update_kr(p);
        return 0;
    case 2: case 3: case 4: case 5:
        if (!(v >= 0.0f && v <= 1e5f)) return -2;
        p->mu[index - 2] = v;
        return 0;
    case 6:
        if (!(v >= 1e-3f && v <= 1e6f)) return -2;
        p->eps = v;
        return 0;
    case 7:
        if (!(v >= 0.02f && v <= 1.0f)) return -2; /* 1/v must fit Q6.9 */
        p->v_floor = v;
        return 0;
    case 8:
        if (!(v == 0.0f || v == 1.0f)) return -2;
        p->set = (uint8_t)v;
        set_defaults_of_set(p);
        return 0;
    case 9:
        if (!(v >= 0.0f && v <= 15.0f) || v != (float)(uint8_t)v) return -2;
        p->adapt = (uint8_t)v;
        return 0;
    case 10:
        if (!(v == 0.0f || v == 1.0f)) return -2;
        p->amortise = (uint8_t)v;
        return 0;
    default:
        return -1;
    }
}

/* g = dt·μ·e2/(ε + n·2^-nshift), returned as int16 scaled by 2^gshift (saturated:
 * the cap is a clipped learning rate, see docs). */
static int16_t rate(float dt_mu_e2, float eps, uint32_t n, float n_scale, float g_scale)
{
    float g = dt_mu_e2 / (eps + (float)n * n_scale);
    return fx_from_float(g, g_scale);
}

/* As rate(), with 8 more bits when the rate is small: a normalised rate is small
 * exactly when ‖Q_s‖² is large, and a plain int16 would keep only a few bits. */
static int16_t rate2(float dt_mu_e2, float eps, uint32_t n, float n_scale, float g_scale,
                     uint8_t *fine)
{
    float g = dt_mu_e2 / (eps + (float)n * n_scale) * g_scale;
    union {
        float f;
        uint32_t u;
    } c = {g};
    *fine = (uint8_t)(((c.u >> 23) & 0xFFu) < 127u + 7u); /* |g| < 128 */
    return fx_from_float(g, *fine ? 256.0f : 1.0f);
}

float ribtc_step(ctl_ribtc_t *p, const ctl_meas_t *meas)
{
    /* Backstepping errors (eq. 16-20) with x_d = θ_ref, ẋ_d = 0. */
    float e1 = meas->theta_ref - meas->theta;
    float e2 = p->k1 * e1 - meas->theta_dot;
    int16_t x[NI] = {fx_from_float(e1, A_ONE), fx_from_float(e2, A_ONE)};

    int16_t xr[NI][NF], d[NI][NF], b[NF], gb[NI][NF];
    int32_t t[NF]; /* b_k·ψ_k, Q.23 */
    int32_t y = 0; /* Q.20 */
    const int16_t yp = p->y_prev;

    for (uint8_t k = 0; k < NF; ++k) {
        uint32_t s = 0;
        for (uint8_t i = 0; i < NI; ++i) {
            /* x_r = x + r·y(N-1) (eq. 12); r·2^18 × y·2^8 → Q2.13 */
            int16_t rk = (int16_t)(p->r[i][k] >> 16);
            int16_t xi = fx_sat16((int32_t)x[i] + fx_mulsh(rk, yp, 13));
            xr[i][k] = xi;
            int16_t dx = fx_sat16((int32_t)xi - (int16_t)(p->m[i][k] >> 16));
            int16_t di = fx_mulsh(dx, p->w[i][k], 10);
            d[i][k] = di;
            s += (uint32_t)fx_mul(di, di); /* ≤ 2·32767² < 2^31 */
        }
        int16_t bk = fx_exp_neg_q24(s); /* b_k = Π_i φ_ik = exp(-Σ_i …) (eq. 13) */
        b[k] = bk;
        /* Γ = [b, b·x_r1, b·x_r2] (eq. 15); also the q-gradient */
        gb[0][k] = fx_mulsh(bk, xr[0][k], 15);
        gb[1][k] = fx_mulsh(bk, xr[1][k], 15);
        int16_t q0 = (int16_t)(p->q[k][0] >> 16), q1 = (int16_t)(p->q[k][1] >> 16),
                q2 = (int16_t)(p->q[k][2] >> 16);
        /* b·ψ = q0·b + q1·b·x_r1 + q2·b·x_r2 in Q.23; |q| ≤ 28, |x| < 4 → < 2^31 */
        int32_t tk = (fx_mul(q0, bk) >> 2) + fx_mul(q1, gb[0][k]) + fx_mul(q2, gb[1][k]);
        t[k] = tk;
        y += tk >> 3;
    }

    float yf = (float)y * (1.0f / 1048576.0f);
    float ur = p->kr * e2;
    p->y = yf;
    p->u_r = ur;
    p->y_prev = fx_shr_sat(y, 12);

    uint8_t mask = p->adapt;
    if (p->amortise) {
        /* q every step; m and v on even steps, r on odd steps, each with 2·dt so
         * the integrated law is the same over two periods (first-order). */
        mask &= p->phase ? 0x09 : 0x07;
        p->phase ^= 1u;
    }
    if (mask == 0) return -(yf + ur);

    const float mul = p->amortise ? 2.0f * CTL_DT_S : CTL_DT_S;

    /* Gradients (Q6.9): G_m = ∂y/∂m = 2bψ·d/v, G_v = ∂y/∂v = G_m·d,
     * h = ∂y/∂x_r = b·q_i - G_m so that ∂y/∂r = h·y(N-1). */
    int16_t gm[NI][NF], gv[NI][NF], gh[NI][NF];
    uint32_t nq = 0, nm = 0, nv = 0, nh = 0;
    for (uint8_t k = 0; k < NF; ++k) {
        int16_t a = fx_shr_sat(t[k], 13); /* b·ψ, Q5.10 */
        /* Norms from the high words of the squares: components below the kept
         * resolution are negligible against ε. nq in Q.10; nm, nv, nh in Q.10 from a byte shift. */
        nq += (uint16_t)((uint16_t)fx_mulhi(b[k], b[k]) >> 4) + (uint16_t)fx_mulhi(gb[0][k], gb[0][k]) +
              (uint16_t)fx_mulhi(gb[1][k], gb[1][k]);
        for (uint8_t i = 0; i < NI; ++i) {
            int16_t w = p->w[i][k];
            int16_t pp = fx_mulsh(a, d[i][k], 11); /* 2bψd, Q5.10 */
            int16_t g1 = fx_mulsh(pp, w, 10);      /* Q6.9 */
            int16_t pd = fx_mulsh(pp, d[i][k], 12); /* 2bψd², Q5.10 */
            int16_t g2 = fx_mulsh(pd, w, 10);
            int16_t qi = (int16_t)(p->q[k][i + 1] >> 16);
            int16_t g3 = fx_sat16((int32_t)fx_mulhi(b[k], qi) - g1);
            gm[i][k] = g1; gv[i][k] = g2; gh[i][k] = g3;
            nm += (uint32_t)fx_mul(g1, g1) >> 8; /* Q.10 */
            nv += (uint32_t)fx_mul(g2, g2) >> 8;
            nh += (uint32_t)fx_mul(g3, g3) >> 8;
        }
    }

    /* Variable learning rates η_s = μ_s/(ε + ‖Q_s‖²) (regularised eq. 48) and
     * forward-Euler steps Δs = dt·η_s·e2·Q_s (eq. 27-30). */
    if (mask & 1u) {
        /* g in Q.16 (|g| < 0.5): g·b is Q.31 -> >>5, g·b·x_r is Q.29 -> >>3. */
        int16_t g = rate(CTL_DT_S * p->mu[0] * e2, p->eps, nq, 1.0f / 1024.0f, 65536.0f);
        for (uint8_t k = 0; k < NF; ++k) {
            p->q[k][0] = clamp32(add_sat(p->q[k][0], fx_mul(g, b[k]) >> 5), -Q_MAX, Q_MAX);
            p->q[k][1] = clamp32(add_sat(p->q[k][1], fx_mul(g, gb[0][k]) >> 3), -Q_MAX, Q_MAX);
            p->q[k][2] = clamp32(add_sat(p->q[k][2], fx_mul(g, gb[1][k]) >> 3), -Q_MAX, Q_MAX);
        }
    }
    if (mask & 2u) {
        uint8_t fine;
        int16_t g = rate2(mul * p->mu[1] * e2, p->eps, nm, 1.0f / 1024.0f, 262144.0f, &fine);
        for (uint8_t i = 0; i < NI; ++i)
            for (uint8_t k = 0; k < NF; ++k)
                p->m[i][k] = clamp32(add_sat(p->m[i][k], step_x4(g, fine, gm[i][k])), -M_MAX, M_MAX);
    }
    if (mask & 4u) {
        uint8_t fine;
        int16_t g = rate2(mul * p->mu[2] * e2, p->eps, nv, 1.0f / 1024.0f, 262144.0f, &fine);
        const int32_t vmin = (int32_t)(p->v_floor * A_ST);
        for (uint8_t i = 0; i < NI; ++i)
            for (uint8_t k = 0; k < NF; ++k) {
                int32_t vn = clamp32(add_sat(p->v[i][k], step_x4(g, fine, gv[i][k])), vmin, V_MAX);
                p->v[i][k] = vn;
                /* One Newton step w ← w(2 − v·w) keeps w = 1/v to int16 precision
                 * because v moves little per step; v·w from a 32×16 product. */
                uint16_t wv = (uint16_t)p->w[i][k];
                uint32_t vw = (uint32_t)(uint16_t)(vn >> 16) * wv +
                              (((uint32_t)(uint16_t)vn * wv) >> 16); /* Q.22 */
                int32_t tt = (int32_t)(2ul << 22) - (int32_t)vw;
                if (tt < (3l << 20) || tt > (5l << 20)) {
                    p->w[i][k] = recip_w(vn); /* |1 − v·w| > 1/4: exact reciprocal */
                } else {
                    int16_t t14 = (int16_t)(tt >> 8);
                    p->w[i][k] = fx_shr_sat(fx_mul((int16_t)wv, t14) + 8192, 14);
                }
            }
    }
    if (mask & 8u) {
        /* Q_r = y(N-1)·h, so ‖Q_r‖² = y(N-1)²‖h‖² and Δr = dt·η_r·e2·y(N-1)·h. */
        float ypf = (float)yp * (1.0f / 256.0f);
        uint8_t fine;
        int16_t g = rate2(mul * p->mu[3] * e2 * ypf, p->eps, nh, ypf * ypf / 1024.0f, 8388608.0f,
                          &fine);
        for (uint8_t i = 0; i < NI; ++i)
            for (uint8_t k = 0; k < NF; ++k)
                p->r[i][k] = clamp32(add_sat(p->r[i][k], step_x4(g, fine, gh[i][k])), -R_MAX, R_MAX);
    }
    /* τ_F = −u: the derivation assumes ẍ = f + g0·u with g0 > 0, while the wheel
     * torque enters θ̈ with a minus sign (docs/controllers.md, "Sign"). */
    return -(yf + ur);
}

/* ---- host/test access to the network in SI units (docs/controllers.md) ---- */
void ctl_ribtc_get(const ctl_t *c, float *q, float *m, float *v, float *r, float *y_prev)
{
    const ctl_ribtc_t *p = &c->u.ribtc;
    for (uint8_t k = 0; k < NF; ++k)
        for (uint8_t j = 0; j < 3; ++j) q[k * 3 + j] = (float)p->q[k][j] / Q_ST;
    for (uint8_t i = 0; i < NI; ++i)
        for (uint8_t k = 0; k < NF; ++k) {
            m[i * NF + k] = (float)p->m[i][k] / A_ST;
            v[i * NF + k] = (float)p->v[i][k] / A_ST;
            r[i * NF + k] = (float)p->r[i][k] / R_ST;
        }
    *y_prev = (float)p->y_prev / 256.0f;
}

void ctl_ribtc_set(ctl_t *c, const float *q, const float *m, const float *v, const float *r,
                   float y_prev)
{
    ctl_ribtc_t *p = &c->u.ribtc;
    for (uint8_t k = 0; k < NF; ++k)
        for (uint8_t j = 0; j < 3; ++j)
            p->q[k][j] = clamp32((int32_t)(q[k * 3 + j] * Q_ST), -Q_MAX, Q_MAX);
    for (uint8_t i = 0; i < NI; ++i)
        for (uint8_t k = 0; k < NF; ++k) {
            p->m[i][k] = clamp32((int32_t)(m[i * NF + k] * A_ST), -M_MAX, M_MAX);
            p->v[i][k] = clamp32((int32_t)(v[i * NF + k] * A_ST), (int32_t)(p->v_floor * A_ST), V_MAX);
            p->r[i][k] = clamp32((int32_t)(r[i * NF + k] * R_ST), -R_MAX, R_MAX);
            p->w[i][k] = recip_w(p->v[i][k]);
        }
    p->y_prev = fx_from_float(y_prev, 256.0f);
}
