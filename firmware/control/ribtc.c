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

#ifdef RB_PROFILE /* firmware/bench only: Timer1 stamps between the phases of a step */
#include <avr/io.h>
volatile uint16_t rb_prof[8];
#define RB_MARK(i) (rb_prof[i] = TCNT1)
#else
#define RB_MARK(i) ((void)0)
#endif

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

/* ---- one step ---------------------------------------------------------------------
 * Cycle budget (docs/controllers.md, "Cycles"): every per-field quantity is an int16
 * in a static scratch block walked by pointer (no frame-pointer arithmetic on a big
 * stack frame), products come from fx_mul (inline MULs on the AVR), the exp is one
 * table read per field (Π_i exp(-d²) = exp(-Σ_i d²)), b_k and b_k·ψ_k are computed
 * once and shared by the output and all four gradients, and the four learning-rate
 * normalisations are pseudo-float (16-bit mantissa, table reciprocal): no soft-float
 * division anywhere in the step. */
typedef struct {
    uint32_t s[NF];      /* Σ_i d_ik², Q8.24 */
    int16_t xr[NI * NF]; /* x_r, Q2.13, i-major like p->m */
    int16_t d[NI * NF];  /* (x_r - m)/v, Q3.12 */
    int16_t bx[NI * NF]; /* b·x_r, Q2.13: ∂y/∂q_k(i+1) */
    int16_t b[NF];       /* Q1.15: ∂y/∂q_k0 */
    int16_t a[NF];       /* b·ψ, Q5.10 */
    int16_t gm[NI * NF]; /* ∂y/∂m, Q6.9 */
    int16_t gv[NI * NF]; /* ∂y/∂v, Q6.9 */
    int16_t gh[NI * NF]; /* ∂y/∂x_r (∂y/∂r = gh·y(N-1)), Q6.9 */
} rb_scratch_t;

#ifdef __AVR__
/* One controller runs on the chip and never from an ISR: static scratch is reached
 * by absolute address. */
static rb_scratch_t rb_scratch;
#define RB_SCRATCH rb_scratch_t *const S = &rb_scratch
#else
/* The host library may run several rigs on several threads: scratch on the stack. */
#define RB_SCRATCH                                                                         \
    rb_scratch_t rb_local;                                                                 \
    rb_scratch_t *const S = &rb_local
#endif

/* A learning rate as applied to one parameter vector: Δ_storage = (M·G) >> sh, with
 * sh in {24, 16, 8, 0} (byte moves), or "coarse" sh = -2: clamp(M·G, ±2^27)·4.
 * M = g·2^(C + sh) keeps 8..15 significant bits; C = F_storage - F_gradient. */
typedef struct {
    int16_t m;
    int8_t sh;
} rb_rate_t;

#define RB_COARSE (-2)

static rb_rate_t rb_rate(fx_pf_t g, uint8_t neg, int16_t c, uint8_t coarse)
{
    rb_rate_t r = {0, 0};
    if (g.m == 0) return r;
    int16_t t = (int16_t)(g.e + c); /* M = g.m·2^(t + sh), needs t + sh <= -1 */
    int8_t sh;
    if (t <= -25) sh = 24;
    else if (t <= -17) sh = 16;
    else if (t <= -9) sh = 8;
    else if (t <= -1 || !coarse) sh = 0;
    else sh = RB_COARSE;
    int16_t k = (int16_t)(-(t + sh)); /* right shift of the mantissa */
    uint16_t m;
    if (k <= 0) {
        m = 32767; /* the rate is clipped: see docs ("clipped learning rate") */
    } else if (k >= 16) {
        m = (uint16_t)(k == 16 ? (g.m >> 15) : 0); /* below one LSB of the finest format */
    } else {
        uint32_t v = ((uint32_t)g.m + (1ul << (k - 1))) >> k;
        m = (uint16_t)(v > 32767u ? 32767u : v);
    }
    r.m = (int16_t)(neg ? -(int16_t)m : (int16_t)m);
    r.sh = sh;
    return r;
}

static inline int32_t rb_delta(rb_rate_t g, int16_t grad)
{
    int32_t p = fx_mul(g.m, grad);
    switch (g.sh) {
    case 24: return (int8_t)(p >> 24);
    case 16: return fx_hi16(p);
    case 8: return p >> 8;
    case 0: return p;
    default:
        /* one learning step moves a parameter by at most 2^29 storage LSB */
        if (p > (1l << 27)) p = 1l << 27;
        if (p < -(1l << 27)) p = -(1l << 27);
        return p * 4;
    }
}

static void rb_apply(int32_t *st, const int16_t *grad, uint8_t n, rb_rate_t g, int32_t lo, int32_t hi)
{
    if (g.m == 0) return;
    for (uint8_t j = 0; j < n; ++j, ++st) *st = clamp32(add_sat(*st, rb_delta(g, *grad++)), lo, hi);
}

/* 1/v in Q6.9 from v in Q2.29 without soft-float: 2^38/v_st by the table reciprocal. */
static int16_t recip_w_fx(int32_t v_st)
{
    int32_t w = fx_pf_to_i32(fx_pf_recip(fx_pf_from_u32((uint32_t)v_st)), 38);
    return (int16_t)(w > 32767 ? 32767 : w);
}

/* dt = 0.0015 s as a pseudo-float: 50332·2^-25 */
#define RB_DT_M ((uint16_t)(CTL_DT_S * 33554432.0f + 0.5f))
#define RB_DT_E (-25)
_Static_assert(CTL_DT_S * 33554432.0f >= 32768.0f && CTL_DT_S * 33554432.0f < 65535.0f,
               "RB_DT_E must be re-chosen for this CTL_DT_S");

/* g = num/(ε + n·2^nsh), all magnitudes */
static fx_pf_t rb_g(fx_pf_t num, fx_pf_t eps, uint32_t n, int8_t nsh)
{
    fx_pf_t pn = fx_pf_from_u32(n);
    pn.e = (int16_t)(pn.e + nsh);
    return fx_pf_mul(num, fx_pf_recip(fx_pf_add(eps, pn)));
}

float ribtc_step(ctl_ribtc_t *p, const ctl_meas_t *meas)
{
    RB_SCRATCH;
    RB_MARK(0);
    /* Backstepping errors (eq. 16-20) with x_d = θ_ref, ẋ_d = 0. */
    float e1 = meas->theta_ref - meas->theta;
    float e2 = p->k1 * e1 - meas->theta_dot;
    const int16_t yp = p->y_prev;

    /* Pass 1, per input i and field k: x_r = x_i + r_ik·y(N-1) (eq. 12),
     * d = (x_r - m)/v, s_k = Σ_i d². */
    {
        const int32_t *rp = &p->r[0][0], *mp = &p->m[0][0];
        const int16_t *wp = &p->w[0][0];
        int16_t *xrp = S->xr, *dp = S->d;
        for (uint8_t i = 0; i < NI; ++i) {
            const int16_t xi = fx_from_float_p2(i ? e2 : e1, 13);
            uint32_t *sp = S->s;
            for (uint8_t k = 0; k < NF; ++k) {
                /* r·2^18 × y·2^8 → Q2.13 */
                int16_t xv = fx_add_sat16(xi, fx_mulsh(fx_hi16(*rp++), yp, 13));
                *xrp++ = xv;
                int16_t di = fx_mulsh(fx_sub_sat16(xv, fx_hi16(*mp++)), *wp++, 10);
                *dp++ = di;
                uint32_t sq = (uint32_t)fx_mul(di, di); /* ≤ 2·32767² < 2^31 summed */
                if (i == 0) *sp++ = sq;
                else *sp++ += sq;
            }
        }
    }

    RB_MARK(1);
    /* Pass 2, per field: b_k = Π_i φ_ik = exp(-s_k) (eq. 13), Γ = b·[1, x_r1, x_r2]
     * (eq. 15, also ∂y/∂q), b·ψ_k, y = Σ_k b·ψ_k (Q.20). */
    int32_t y = 0;
    {
        const int32_t *qp = &p->q[0][0];
        const uint32_t *sp = S->s;
        const int16_t *x0 = S->xr, *x1 = S->xr + NF;
        int16_t *bp = S->b, *b0 = S->bx, *b1 = S->bx + NF, *ap = S->a;
        for (uint8_t k = 0; k < NF; ++k) {
            int16_t bk = fx_exp_neg_q24(*sp++);
            *bp++ = bk;
            int16_t g0 = fx_mulsh15(bk, *x0++), g1 = fx_mulsh15(bk, *x1++);
            *b0++ = g0;
            *b1++ = g1;
            /* b·ψ = q0·b + q1·b·x_r1 + q2·b·x_r2 in Q.23; |q| ≤ 28, |x| < 4 → < 2^31 */
            int32_t tk = (fx_mul(fx_hi16(qp[0]), bk) >> 2) + fx_mul(fx_hi16(qp[1]), g0) +
                         fx_mul(fx_hi16(qp[2]), g1);
            qp += 3;
            *ap++ = fx_shr_sat(tk, 13);
            y += tk >> 3;
        }
    }

    RB_MARK(2);
    float yf = fx_to_float_p2(y, 20);
    float ur = p->kr * e2;
    p->y = yf;
    p->u_r = ur;
    p->y_prev = fx_shr_sat(y, 12);

    uint8_t mask = p->adapt;
    uint8_t amort = p->amortise;
    if (amort) {
        /* q every step; m and v on even steps, r on odd steps, each with 2·dt so
         * the integrated law is the same over two periods (first-order). */
        mask &= p->phase ? 0x09 : 0x07;
        p->phase ^= 1u;
    }
    if (mask == 0) return -(yf + ur);

    /* Gradients (Q6.9): G_m = ∂y/∂m = 2bψ·d/v, G_v = ∂y/∂v = G_m·d,
     * h = ∂y/∂x_r = b·q_i - G_m so that ∂y/∂r = h·y(N-1). Norms in Q.10. */
    RB_MARK(3);
    uint32_t nm = 0, nv = 0, nh = 0;
    if (mask & 0x0E) {
        const int16_t *dp = S->d, *wp = &p->w[0][0];
        int16_t *gmp = S->gm, *gvp = S->gv, *ghp = S->gh;
        for (uint8_t i = 0; i < NI; ++i) {
            const int16_t *ap = S->a, *bp = S->b;
            const int32_t *qp = &p->q[0][1 + i];
            for (uint8_t k = 0; k < NF; ++k) {
                int16_t dd = *dp++, w = *wp++;
                int16_t pp = fx_mulsh(*ap++, dd, 11); /* 2bψd, Q5.10 */
                int16_t g1 = fx_mulsh(pp, w, 10);    /* Q6.9 */
                *gmp++ = g1;
                nm += (uint32_t)fx_mul(g1, g1) >> 8;
                if (mask & 4u) {
                    int16_t g2 = fx_mulsh(fx_mulsh(pp, dd, 12), w, 10); /* 2bψd²/v */
                    *gvp++ = g2;
                    nv += (uint32_t)fx_mul(g2, g2) >> 8;
                }
                if (mask & 8u) {
                    int16_t g3 = fx_sub_sat16(fx_mulhi(*bp, fx_hi16(*qp)), g1);
                    *ghp++ = g3;
                    nh += (uint32_t)fx_mul(g3, g3) >> 8;
                }
                ++bp;
                qp += 3;
            }
        }
    }

    /* Variable learning rates η_s = μ_s/(ε + ‖Q_s‖²) (regularised eq. 48) and
     * forward-Euler steps Δs = dt·η_s·e2·Q_s (eq. 27-30), g = dt·μ_s·e2/(ε + ‖Q_s‖²). */
    RB_MARK(4);
    const uint8_t neg = e2 < 0.0f;
    const fx_pf_t eps = fx_pf_from_float(p->eps);
    fx_pf_t dte2 = fx_pf_mul((fx_pf_t){RB_DT_M, RB_DT_E}, fx_pf_from_float(e2));
    if (mask & 1u) {
        uint32_t nq = 0;
        const int16_t *bp = S->b, *b0 = S->bx, *b1 = S->bx + NF;
        for (uint8_t k = 0; k < NF; ++k) {
            int16_t bk = *bp++, g0 = *b0++, g1 = *b1++;
            nq += (uint16_t)((uint16_t)fx_mulhi(bk, bk) >> 4) + (uint16_t)fx_mulhi(g0, g0) +
                  (uint16_t)fx_mulhi(g1, g1);
        }
        fx_pf_t g = rb_g(fx_pf_mul(dte2, fx_pf_from_float(p->mu[0])), eps, nq, -10);
        if (g.m != 0 && g.e >= -16) g = (fx_pf_t){32768u, -16}; /* q-rate ≤ 0.5 */
        rb_rate_t gb = rb_rate(g, neg, 11, 0), gx = rb_rate(g, neg, 13, 0);
        if (gb.m != 0 || gx.m != 0) {
            int32_t *qp = &p->q[0][0];
            const int16_t *b0p = S->bx, *b1p = S->bx + NF;
            bp = S->b;
            for (uint8_t k = 0; k < NF; ++k) {
                qp[0] = clamp32(add_sat(qp[0], rb_delta(gb, *bp++)), -Q_MAX, Q_MAX);
                qp[1] = clamp32(add_sat(qp[1], rb_delta(gx, *b0p++)), -Q_MAX, Q_MAX);
                qp[2] = clamp32(add_sat(qp[2], rb_delta(gx, *b1p++)), -Q_MAX, Q_MAX);
                qp += 3;
            }
        }
    }
    RB_MARK(5);
    if (amort) dte2.e++; /* m, v, r: 2·dt on their alternate steps */
    if (mask & 2u) {
        fx_pf_t g = rb_g(fx_pf_mul(dte2, fx_pf_from_float(p->mu[1])), eps, nm, -10);
        rb_apply(&p->m[0][0], S->gm, NI * NF, rb_rate(g, neg, 20, 1), -M_MAX, M_MAX);
    }
    if (mask & 4u) {
        fx_pf_t g = rb_g(fx_pf_mul(dte2, fx_pf_from_float(p->mu[2])), eps, nv, -10);
        rb_rate_t gr = rb_rate(g, neg, 20, 1);
        if (gr.m != 0) {
            const int32_t vmin = (int32_t)(p->v_floor * A_ST);
            int32_t *vp = &p->v[0][0];
            int16_t *wp = &p->w[0][0];
            const int16_t *gvp = S->gv;
            for (uint8_t j = 0; j < NI * NF; ++j, ++vp, ++wp) {
                int32_t vn = clamp32(add_sat(*vp, rb_delta(gr, *gvp++)), vmin, V_MAX);
                if (vn == *vp) continue; /* v and hence w unchanged */
                *vp = vn;
                /* w = 1/v from the table reciprocal (≤ 1 LSB of Q6.9, ~130 cycles):
                 * exact after every change, so an unchanged v needs no work. */
                *wp = recip_w_fx(vn);
            }
        }
    }
    RB_MARK(6);
    if ((mask & 8u) && yp != 0) {
        /* Q_r = y(N-1)·h, so ‖Q_r‖² = y(N-1)²‖h‖² and Δr = dt·η_r·e2·y(N-1)·h. */
        uint16_t ay = (uint16_t)(yp < 0 ? -(int32_t)yp : yp);
        fx_pf_t py = fx_pf_from_u32(ay);
        py.e = (int16_t)(py.e - 8); /* Q7.8 */
        fx_pf_t nr = fx_pf_from_u32(nh);
        nr.e = (int16_t)(nr.e - 10);
        fx_pf_t den = fx_pf_add(eps, fx_pf_mul(nr, fx_pf_mul(py, py)));
        fx_pf_t num = fx_pf_mul(fx_pf_mul(dte2, fx_pf_from_float(p->mu[3])), py);
        fx_pf_t g = fx_pf_mul(num, fx_pf_recip(den));
        rb_apply(&p->r[0][0], S->gh, NI * NF, rb_rate(g, (uint8_t)(neg ^ (yp < 0)), 25, 1), -R_MAX,
                 R_MAX);
    }
    /* τ_F = −u: the derivation assumes ẍ = f + g0·u with g0 > 0, while the wheel
     * torque enters θ̈ with a minus sign (docs/controllers.md, "Sign"). */
    RB_MARK(7);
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
