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
 *   y_prev (int16)                   Q4.11    b·ψ, y (int32)           Q.23 / Q.20
 *   gradients G_m, G_v, h (int16)    Q6.9
 */
#include "control/fx.h"
#include "control/laws.h"

#include <stddef.h>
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
/* Ranges as high-word limits (|storage| ≤ LIM·2^16). |q| ≤ 28 keeps Σ b·ψ inside
 * int32 and a q step is < 2 (rate cap 0.5, |Γ| < 4), so q + Δq < 32 never wraps;
 * m, v ≤ 3 and r ≤ 0.1 leave room for one step of ≤ 2^28 LSB (0.5, resp. 2^-6). */
#define Q_HI ((int16_t)(28 * 1024))
#define M_HI ((int16_t)(3 * 8192))
#define V_HI ((int16_t)(3 * 8192))
#define R_HI ((int16_t)(0.1f * 262144.0f))
#define Q_MAX ((int32_t)Q_HI << 16)
#define M_MAX ((int32_t)M_HI << 16)
#define V_MAX ((int32_t)V_HI << 16)
#define R_MAX ((int32_t)R_HI << 16)
#define DEG (0.017453292519943295f)

/* Paper's initial values (section IV): simulation set in rad, experimental set in
 * degrees, converted to SI so the network runs in one unit system. Stored as the
 * fixed-point values themselves, folded by the compiler from the same float expressions
 * (single precision, as at run time on the host), so a reset — ARM resets the law —
 * is a table copy instead of ~40 soft-float multiplies and conversions (~10 k cycles,
 * which overran the period ARM arrived in). In flash on the AVR. */
#define RB_A(x) ((int32_t)((x) * A_ST))
#define RB_Q(x) ((int32_t)((x) * Q_ST))
#define RB_MDEG(x) RB_A((x) * DEG)
static const int32_t rb_init_m[2][NF] FX_PROGMEM = {
    {RB_A(-0.21f), RB_A(-0.15f), RB_A(-0.09f), RB_A(-0.03f), RB_A(0.03f), RB_A(0.09f),
     RB_A(0.15f), RB_A(0.21f)},
    {RB_MDEG(-3.0f), RB_MDEG(-2.0f), RB_MDEG(-1.0f), RB_MDEG(-0.5f), RB_MDEG(0.5f),
     RB_MDEG(1.0f), RB_MDEG(2.0f), RB_MDEG(3.0f)},
};
static const int32_t rb_init_q0[2][NF] FX_PROGMEM = {
    {RB_Q(-10.0f), RB_Q(-7.5f), RB_Q(-5.0f), RB_Q(-2.5f), RB_Q(2.5f), RB_Q(5.0f), RB_Q(7.5f),
     RB_Q(10.0f)},
    {RB_Q(-1.5f), RB_Q(-1.125f), RB_Q(-0.75f), RB_Q(-0.375f), RB_Q(0.375f), RB_Q(0.75f),
     RB_Q(1.125f), RB_Q(1.5f)},
};
/* per set: v, r (the same for every field), q_k1 = q_k2 */
static const int32_t rb_init_v[2] = {RB_A(0.5f), RB_A(1.9f * DEG)};
static const int32_t rb_init_r[2] = {(int32_t)(0.005f * R_ST), (int32_t)((0.1f * DEG) * R_ST)};
static const int32_t rb_init_q1[2] = {RB_Q(5.0f), RB_Q(0.15f / DEG)};
#undef RB_MDEG
#undef RB_Q
#undef RB_A

static int32_t clamp32(int32_t x, int32_t lo, int32_t hi) { return x < lo ? lo : (x > hi ? hi : x); }

static int16_t recip_w(int32_t v_st)
{
    /* 1/v in Q6.9 from v in Q2.29 (init and the rare large-jump path only). */
    float v = (float)v_st * (1.0f / A_ST);
    return fx_from_float(1.0f / v, 512.0f);
}

/* v_floor as a high word, rounded up so that v ≥ v_floor holds exactly. The reference
 * form (two soft-float multiplies, a conversion and a compare: ~450 cycles on the AVR,
 * once per v update); kept for the host self-check of rb_v_lo. */
int16_t ribtc_v_lo_ref(float v_floor)
{
    int16_t lo = fx_from_float(v_floor, 8192.0f);
    return (float)lo < v_floor * 8192.0f ? (int16_t)(lo + 1) : lo;
}

/* ribtc_v_lo_ref from the float's bits. For a positive normal x < 4 (biased exponent
 * 1..128), x·8192 = M·2^-k exactly with M the 24-bit mantissa and k = 137 - E ≥ 9, and
 * the reference is ceil(x·8192): the nearest integer when x·8192 is one, else rounding
 * to nearest then +1 when that fell below (x·8192 < 32767.5: no saturation). Every
 * other pattern (≤ 0, NaN, inf, denormal, ≥ 4) takes the reference. */
int16_t ribtc_v_lo(float v_floor)
{
    union {
        float f;
        uint32_t u;
    } c = {v_floor};
    const uint8_t e = fx_f32_exp(c.u);
    if ((c.u >> 31) || e == 0u || e > 128u) return ribtc_v_lo_ref(v_floor);
    uint8_t k = (uint8_t)(137u - e); /* 9 .. 136 */
    if (k >= 24u) return 1;          /* 0 < x·8192 < 1 */
    const uint32_t mant = (c.u & 0x7FFFFFul) | 0x800000ul;
    /* M >> k with the bits shifted out OR-ed into rem: one byte step (k ≥ 9, so M >> 8
     * or M >> 16 fits 16 bits), then ≤ 7 single steps on 16 bits */
    uint16_t h;
    uint8_t rem;
    if (k >= 16u) {
        rem = (uint8_t)((uint16_t)mant != 0u);
        h = (uint16_t)(mant >> 16);
        k = (uint8_t)(k - 16u);
    } else {
        rem = (uint8_t)((uint8_t)mant != 0u);
        h = (uint16_t)(mant >> 8);
        k = (uint8_t)(k - 8u);
    }
    while (k--) {
        rem |= (uint8_t)(h & 1u);
        h >>= 1;
    }
    return (int16_t)(h + rem);
}

static int16_t rb_v_lo(const ctl_ribtc_t *p) { return ribtc_v_lo(p->v_floor); }

static float unit_scale(const ctl_ribtc_t *p) { return p->set ? 1.0f / DEG : 1.0f; }

static void update_kr(ctl_ribtc_t *p)
{
    /* u_R = (δ²+1)/(2δ²)·e2 with e2 in the set's unit (rad/s or deg/s), N·m out. */
    float d2 = p->delta * p->delta;
    p->kr = unit_scale(p) * (d2 + 1.0f) / (2.0f * d2);
}

void ribtc_load_network(ctl_ribtc_t *p)
{
    const uint8_t set = p->set ? 1u : 0u;
    const int32_t v = rb_init_v[set], r = rb_init_r[set], q1 = rb_init_q1[set];
    const int16_t w = recip_w(v); /* one soft-float divide: v is the same for every field */
    for (uint8_t k = 0; k < NF; ++k) {
        const int32_t m = (int32_t)FX_READ_U32(&rb_init_m[set][k]);
        p->q[k][0] = (int32_t)FX_READ_U32(&rb_init_q0[set][k]);
        p->q[k][1] = p->q[k][2] = q1;
        for (uint8_t i = 0; i < NI; ++i) {
            p->m[i][k] = m;
            p->v[i][k] = v;
            p->r[i][k] = r;
            p->w[i][k] = w;
        }
    }
    p->y_prev = 0;
    p->phase = 0;
    /* the carried forward pass (c_d .. pending, the struct's tail): a reset network
     * is a fresh one, byte for byte */
    memset(p->c_d, 0, sizeof *p - offsetof(ctl_ribtc_t, c_d));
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
    p->set = 1;
    p->adapt = 0x0F;
    p->amortise = 3; /* 6 slots, v and r split (docs/controllers.md, "Amortise") */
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
        if (!(v == 0.0f || v == 1.0f || v == 2.0f || v == 3.0f)) return -2;
        p->amortise = (uint8_t)v;
        p->phase = 0; /* the slot counts differ between the modes */
        p->s_ok = 0;  /* a stored first half belongs to the old schedule */
        return 0;
    default:
        return -1;
    }
}

/* ---- one step ---------------------------------------------------------------------
 * Cycle budget (docs/controllers.md, "Cycles"). The previous fused loops kept six or
 * more pointers live and spilled them to the frame on every element (the AVR has
 * three pointer registers); here every loop does one job over at most three arrays
 * of a static scratch block, the shift in the recurrent product is a byte move
 * (y(N-1) in Q4.11), the learning-rate shift is chosen once per vector instead of per
 * element, and with `amortise` (the default) only one of m, v, r adapts per period.
 * Products come from fx_mul (inline MULs on the AVR), the exp is one table read per
 * field (Π_i exp(-d²) = exp(-Σ_i d²)), and the learning-rate normalisations are
 * pseudo-float (16-bit mantissa, table reciprocal): no soft-float division. */
/* Scratch of one call (the forward pass's x_r; the adaptation's gradients). What the
 * adaptation needs from the forward pass lives in the state (c_d, c_b, c_bx, c_a) so
 * ctl_adapt may run later in the period. */
typedef struct {
    int16_t xr[NI * NF]; /* x_r, Q2.13, i-major like p->m */
} rb_fwd_t;
typedef struct {
    int16_t gm[NI * NF]; /* ∂y/∂m, Q6.9 */
    int16_t gv[NI * NF]; /* ∂y/∂v, Q6.9 */
    int16_t gh[NI * NF]; /* ∂y/∂x_r (∂y/∂r = gh·y(N-1)), Q6.9 */
} rb_grad_t;

#ifdef __AVR__
/* One controller runs on the chip and never from an ISR: static scratch is reached
 * by absolute address. */
static rb_fwd_t rb_fwd;
static rb_grad_t rb_grad;
#define RB_FWD rb_fwd_t *const F = &rb_fwd
#define RB_GRAD rb_grad_t *const G = &rb_grad
#else
/* The host library may run several rigs on several threads: scratch on the stack. */
#define RB_FWD                                                                             \
    rb_fwd_t rb_fwd_l;                                                                     \
    rb_fwd_t *const F = &rb_fwd_l
#define RB_GRAD                                                                            \
    rb_grad_t rb_grad_l;                                                                   \
    rb_grad_t *const G = &rb_grad_l
#endif

/* A learning rate as applied to one parameter vector: Δ_storage = (M·G) >> sh, with
 * sh in {24, 16, 8, 0} (byte moves), or "coarse" sh = -2: clamp(M·G, ±2^26)·4.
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
    else if (t <= -3 || !coarse) sh = 0; /* M < 2^13 (q: bounded by its rate cap) */
    else sh = RB_COARSE;
    int16_t k = (int16_t)(-(t + sh)); /* right shift of the mantissa */
    uint16_t m;
    if (k <= 0) {
        m = 32767; /* the rate is clipped: see docs ("clipped learning rate") */
    } else if (k >= 16) {
        m = (uint16_t)(k == 16 ? (g.m >> 15) : 0); /* below one LSB of the finest format */
    } else {
        /* round(g.m / 2^k) half up = ((g.m >> (k-1)) + 1) >> 1, in 16 bits: the 32-bit
         * form (g.m + 2^(k-1)) >> k was a variable-count loop over 4 bytes */
        uint16_t h = g.m;
        uint8_t j = (uint8_t)(k - 1);
        if (j >= 8) {
            h >>= 8;
            j = (uint8_t)(j - 8);
        }
        while (j--) h >>= 1;
        h = (uint16_t)((h >> 1) + (h & 1u));
        m = (uint16_t)(h > 32767u ? 32767u : h);
    }
    r.m = (int16_t)(neg ? -(int16_t)m : (int16_t)m);
    r.sh = sh;
    return r;
}

/* Δ = (M·G) >> sh with sh a compile-time constant after inlining (one loop per shift,
 * no per-element dispatch). |Δ| ≤ 2^28 storage LSB in every case (rb_rate), which is
 * what lets the updates below add without an overflow check. */
static inline __attribute__((always_inline)) int32_t rb_delta_sh(int16_t m, int16_t grad,
                                                                 int8_t sh)
{
    int32_t p = fx_mul(m, grad);
    if (sh == 24) return (int8_t)(p >> 24);
    if (sh == 16) return fx_hi16(p);
    if (sh == 8) return p >> 8;
    if (sh == 0) return p; /* |M| < 2^13 here, so |p| < 2^28 */
    if (p > (1l << 26)) p = 1l << 26;
    if (p < -(1l << 26)) p = -(1l << 26);
    return p * 4;
}

/* st += Δ, then |st| ≤ lim·2^16, decided on the high word (two byte compares): the
 * limits are whole high-word values and |st| + |Δ| < 2^31 by the ranges above. */
static inline __attribute__((always_inline)) int32_t rb_clamp_hi(int32_t s, int16_t lim)
{
    int16_t h = fx_hi16(s);
    if (h >= lim) return (int32_t)lim << 16;
    if (h < -lim) return -((int32_t)lim << 16);
    return s;
}

static inline __attribute__((always_inline)) void
rb_apply_sh(int32_t *st, const int16_t *grad, uint8_t n, uint8_t stride, int16_t m, int8_t sh,
            int16_t lim)
{
    do {
        *st = rb_clamp_hi(*st + rb_delta_sh(m, *grad++, sh), lim);
        st += stride;
    } while (--n);
}

static void rb_apply(int32_t *st, const int16_t *grad, uint8_t n, uint8_t stride, rb_rate_t g,
                     int16_t lim)
{
    switch (g.sh) {
    case 24: rb_apply_sh(st, grad, n, stride, g.m, 24, lim); break;
    case 16: rb_apply_sh(st, grad, n, stride, g.m, 16, lim); break;
    case 8: rb_apply_sh(st, grad, n, stride, g.m, 8, lim); break;
    case 0: rb_apply_sh(st, grad, n, stride, g.m, 0, lim); break;
    default: rb_apply_sh(st, grad, n, stride, g.m, RB_COARSE, lim); break;
    }
}

/* Reference form of recip_w_fx (the generic pseudo-float path, ~600 cycles: variable
 * 32-bit shifts); kept for the host self-check in tests/firmware/test_control_laws.c. */
int16_t ribtc_recip_w_ref(int32_t v_st)
{
    int32_t w = fx_pf_to_i32(fx_pf_recip(fx_pf_from_u32((uint32_t)v_st)), 38);
    return (int16_t)(w > 32767 ? 32767 : w);
}

/* 1/v in Q6.9 from v in Q2.29 without soft-float: 2^38/v_st by the table reciprocal,
 * bit-identical to ribtc_recip_w_ref for v_floor·2^29 ≤ v_st < 2^31 (v ≥ 0.02 puts
 * v_st ≥ 2^23), specialised to that range: the normalising shift s is 1..8, so the
 * pseudo-float's exponent arithmetic folds into one 16-bit right shift by 8 - s or
 * 9 - s (≤ 8 steps) with round-half-up taken from the last bit shifted out. */
static int16_t recip_w_fx(int32_t v_st)
{
    uint32_t n = (uint32_t)v_st;
    uint8_t s = 0;
    if ((n >> 24) == 0) { /* 2^23 ≤ v_st < 2^24: one byte move normalises it */
        n <<= 8;
        s = 8;
    } else {
        while (!(n & 0x80000000ul)) {
            n <<= 1;
            s++;
        }
    }
    uint16_t m = (uint16_t)(n >> 16);
    uint8_t i = (uint8_t)((m - 32768u) >> 7);
    uint8_t f = (uint8_t)(m & 0x7Fu);
    uint16_t lo = FX_READ_U16(&fx_recip_tab[i]);
    uint16_t hi = FX_READ_U16(&fx_recip_tab[i + 1]);
    uint16_t rr = (uint16_t)(lo - (uint16_t)(((uint16_t)(lo - hi) * f + 64u) >> 7));
    uint8_t k;
    if (rr >= 32768u) {
        rr = 32768u;
        k = (uint8_t)(8u - s);
    } else {
        rr = (uint16_t)(rr << 1);
        k = (uint8_t)(9u - s);
    }
    if (k == 0) return (int16_t)(rr > 32767u ? 32767u : rr);
    uint16_t h = rr;
    uint8_t j = (uint8_t)(k - 1u);
    while (j--) h >>= 1;                   /* rr >> (k - 1) */
    h = (uint16_t)((h >> 1) + (h & 1u)); /* + half, rounded up */
    return (int16_t)(h > 32767u ? 32767u : h);
}

int16_t ribtc_recip_w(int32_t v_st) { return recip_w_fx(v_st); }

/* w = 1/v after v changed, from the previous w: one Newton step w(2 - v·w) when the
 * change is small (|1 - v·w| < 2^-8, so the step leaves a relative error < 2^-16,
 * below one LSB of Q6.9), the table reciprocal (~600 cycles) otherwise. v·w keeps all
 * of v's bits: high word × w plus (low word × w) >> 16, in Q.22. */
static int16_t rb_recip_update(int32_t v_st, int16_t w)
{
    /* w > 0 (1/v ≤ 50 in Q6.9), so the signed·unsigned inline product is the exact
     * unsigned one (avr-gcc calls __umulhisi3 for fx_umul) */
    int32_t vw = fx_mul(fx_hi16(v_st), w) + (int32_t)((uint32_t)fx_mulsu(w, (uint16_t)v_st) >> 16);
    int32_t e = (1l << 23) - vw; /* 2 - v·w, Q.22 */
    int16_t e14 = (int16_t)(e >> 8);
    if (e14 < 16384 - 64 || e14 > 16384 + 64) return recip_w_fx(v_st);
    int32_t wn = fx_mul(w, e14);                       /* Q.23 */
    return fx_shr_sat(wn + (1l << 13), 14);
}

/* v += Δ within [lo·2^16, V_HI·2^16]; w = 1/v recomputed only where v changed. */
static inline __attribute__((always_inline)) void
rb_apply_v_sh(int32_t *v, int16_t *w, const int16_t *grad, int16_t m, int8_t sh, int16_t lo)
{
    for (uint8_t j = 0; j < NI * NF; ++j) {
        int32_t vn = v[j] + rb_delta_sh(m, grad[j], sh);
        int16_t h = fx_hi16(vn);
        if (h >= V_HI) vn = (int32_t)V_HI << 16;
        else if (h < lo) vn = (int32_t)lo << 16;
        if (vn == v[j]) continue;
        v[j] = vn;
        w[j] = rb_recip_update(vn, w[j]);
    }
}

static void rb_apply_v(int32_t *v, int16_t *w, const int16_t *grad, rb_rate_t g, int16_t lo)
{
    switch (g.sh) {
    case 24: rb_apply_v_sh(v, w, grad, g.m, 24, lo); break;
    case 16: rb_apply_v_sh(v, w, grad, g.m, 16, lo); break;
    case 8: rb_apply_v_sh(v, w, grad, g.m, 8, lo); break;
    case 0: rb_apply_v_sh(v, w, grad, g.m, 0, lo); break;
    default: rb_apply_v_sh(v, w, grad, g.m, RB_COARSE, lo); break;
    }
}

/* dt = 0.0015 s as a pseudo-float: 50332·2^-25 */
#define RB_DT_M ((uint16_t)(CTL_DT_S * 33554432.0f + 0.5f))
#define RB_DT_E (-25)
_Static_assert(CTL_DT_S * 33554432.0f >= 32768.0f && CTL_DT_S * 33554432.0f < 65535.0f,
               "RB_DT_E must be re-chosen for this CTL_DT_S");
/* Amortised slots: amortise 1, m, v, r each every 3rd period with 3·dt (q every period
 * with dt); amortise 2, q, m, v, r each every 4th period with 4·dt. */
static const fx_pf_t rb_slots_pf = {49152u, -14};  /* 3 = 49152·2^-14 */
static const fx_pf_t rb_slots4_pf = {32768u, -13}; /* 4 = 32768·2^-13 */
static const fx_pf_t rb_slots6_pf = {49152u, -13}; /* 6 = 49152·2^-13 (amortise 3) */

/* g = num/(ε + n·2^nsh), all magnitudes */
static fx_pf_t rb_g(fx_pf_t num, fx_pf_t eps, uint32_t n, int8_t nsh)
{
    fx_pf_t pn = fx_pf_from_u32(n);
    pn.e = (int16_t)(pn.e + nsh);
    return fx_pf_mul(num, fx_pf_recip(fx_pf_add(eps, pn)));
}

/* ∂y/∂m = 2bψ·d/v (Q6.9) into G->gm; returns ‖·‖² in Q.10. */
static __attribute__((noinline)) uint32_t rb_grad_m(const ctl_ribtc_t *p, rb_grad_t *G)
{
    const int16_t *w = &p->w[0][0];
    uint32_t n = 0;
    for (uint8_t j = 0; j < NI * NF; ++j) {
        int16_t pp = fx_mulsh(p->c_a[j & (NF - 1)], p->c_d[j], 11); /* 2bψd, Q5.10 */
        int16_t g = fx_mulsh(pp, w[j], 10);
        G->gm[j] = g;
        n += (uint32_t)fx_mul(g, g) >> 8;
    }
    return n;
}

/* ∂y/∂v = 2bψ·d²/v (Q6.9) into gv; returns ‖·‖² in Q.10. */
static __attribute__((noinline)) uint32_t rb_grad_v(const ctl_ribtc_t *p, int16_t *gv)
{
    const int16_t *w = &p->w[0][0];
    uint32_t n = 0;
    for (uint8_t j = 0; j < NI * NF; ++j) {
        int16_t dd = p->c_d[j];
        int16_t pp = fx_mulsh(p->c_a[j & (NF - 1)], dd, 11);
        int16_t g = fx_mulsh(fx_mulsh(pp, dd, 12), w[j], 10);
        gv[j] = g;
        n += (uint32_t)fx_mul(g, g) >> 8;
    }
    return n;
}

/* h = ∂y/∂x_r = b·q_i - ∂y/∂m (Q6.9, from G->gm) into gh_out; returns ‖h‖² in Q.10. */
static __attribute__((noinline)) uint32_t rb_grad_h(const ctl_ribtc_t *p, const rb_grad_t *G,
                                                    int16_t *gh_out)
{
    uint32_t n = 0;
    for (uint8_t i = 0; i < NI; ++i) {
        const int16_t *gm = G->gm + i * NF;
        int16_t *gh = gh_out + i * NF;
        for (uint8_t k = 0; k < NF; ++k) {
            int16_t g = fx_sub_sat16(fx_mulhi(p->c_b[k], fx_hi16(p->q[k][1 + i])), gm[k]);
            gh[k] = g;
            n += (uint32_t)fx_mul(g, g) >> 8;
        }
    }
    return n;
}

/* The integer forward pass of the output phase (eq. 12-15): x_r, d, b, Γ, b·ψ from the
 * inputs x1, x2 (Q2.13) and y(N-1) (Q4.11); leaves d, b, b·x_r, b·ψ in the state
 * (c_d, c_b, c_bx, c_a) and returns y = Σ_k b·ψ_k in Q.20. This C is the definition
 * and the host path; on the AVR the step runs ribtc_fwd_avr (control/ribtc_fwd_avr.c),
 * the same arithmetic in hand-written assembly, checked against this function on the
 * chip (firmware/bench/cycles.c, tests/firmware/test_ribtc_fwd_avr.py). */
int32_t ribtc_fwd_c(ctl_ribtc_t *p, int16_t x1, int16_t x2, int16_t yp)
{
    RB_FWD;
    /* Pass 1: x_r = x_i + r_ik·y(N-1) (eq. 12); r·2^18 × y·2^11 → Q2.13 is the high
     * word, and |r·y| ≤ 0.124·16 < 2 needs no saturation before the add. */
    {
        const int32_t *r = &p->r[0][0];
        for (uint8_t k = 0; k < NF; ++k) F->xr[k] = fx_add_sat16(x1, fx_mulhi(fx_hi16(r[k]), yp));
        for (uint8_t k = NF; k < NI * NF; ++k)
            F->xr[k] = fx_add_sat16(x2, fx_mulhi(fx_hi16(r[k]), yp));
    }
    /* d = (x_r - m)/v */
    {
        const int32_t *m = &p->m[0][0];
        const int16_t *w = &p->w[0][0];
        int16_t *d = p->c_d;
        for (uint8_t j = 0; j < NI * NF; ++j)
            d[j] = fx_mulsh(fx_sub_sat16(F->xr[j], fx_hi16(m[j])), w[j], 10);
    }
    /* s_k = Σ_i d² (≤ 2·32768² = 2^31, as uint32), b_k = Π_i φ_ik = exp(-s_k) (eq. 13) */
    for (uint8_t k = 0; k < NF; ++k) {
        int16_t d0 = p->c_d[k], d1 = p->c_d[k + NF];
        p->c_b[k] = fx_exp_neg_q24_hw((uint32_t)fx_mul(d0, d0) + (uint32_t)fx_mul(d1, d1));
    }
    /* Γ = b·[1, x_r1, x_r2] (eq. 15, also ∂y/∂q) */
    for (uint8_t k = 0; k < NF; ++k) {
        int16_t bk = p->c_b[k];
        p->c_bx[k] = fx_mulsh15(bk, F->xr[k]);
        p->c_bx[k + NF] = fx_mulsh15(bk, F->xr[k + NF]);
    }
    /* b·ψ_k and y = Σ_k b·ψ_k: q0·b + q1·b·x_r1 + q2·b·x_r2 in Q.23; |q| ≤ 28,
     * |x| < 4 → < 2^31 */
    int32_t y = 0;
    {
        const int32_t(*q)[3] = p->q;
        for (uint8_t k = 0; k < NF; ++k) {
            int32_t tk = (fx_mul(fx_hi16(q[k][0]), p->c_b[k]) >> 2) +
                         fx_mul(fx_hi16(q[k][1]), p->c_bx[k]) +
                         fx_mul(fx_hi16(q[k][2]), p->c_bx[k + NF]);
            p->c_a[k] = fx_shr_sat(tk, 13);
            y += tk >> 3; /* Q.20 */
        }
    }
    return y;
}

typedef int32_t (*rb_fwd_fn)(ctl_ribtc_t *p, int16_t x1, int16_t x2, int16_t yp);

/* Output phase: u(k) from the parameters at k (eq. 12-15, 20-21). Leaves in the state
 * what the adaptation of this period needs; ribtc_adapt applies it (the paper's
 * order: the command first, then the update to k+1). `fwd` is the integer forward
 * pass (a constant after inlining: ribtc_fwd_avr on the chip, ribtc_fwd_c elsewhere). */
static inline __attribute__((always_inline)) float rb_step(ctl_ribtc_t *p, const ctl_meas_t *meas,
                                                           rb_fwd_fn fwd)
{
    /* A caller that never calls ctl_adapt still gets the combined law: the previous
     * period's adaptation is applied before this period reads the parameters. */
    if (p->pending) ribtc_adapt(p);
    RB_MARK(0);
    /* Backstepping errors (eq. 16-20) with x_d = θ_ref, ẋ_d = 0. Each float goes to the
     * state (or its fixed-point input) as soon as it exists, so that little stays live
     * across the soft-float calls (fewer saved registers on the AVR). */
    float e1 = meas->theta_ref - meas->theta;
    const int16_t x1 = fx_from_float_p2_fast(e1, 13);
    float e2 = p->k1 * e1 - meas->theta_dot;
    const int16_t x2 = fx_from_float_p2_fast(e2, 13);
    p->c_e2 = e2;
    p->u_r = p->kr * e2;
    const int16_t yp = p->y_prev;
    p->c_yp = yp;
    RB_MARK(1);
    int32_t y = fwd(p, x1, x2, yp);
    RB_MARK(2);
    p->y_prev = fx_shr_sat(y, 9); /* Q4.11: the recurrent input saturates at ±16 N·m */
    float yf = fx_to_float_p2(y, 20);
    p->y = yf;

    uint8_t mask = p->adapt;
    if (p->amortise == 3u) {
        /* 3: q, m, v, v', r, r', each law with 6·dt; v and r split over two periods
         * (first half 0x10: gradients, for v also the rate; second half 0x20: the rest,
         * from what the first half stored in s_*). docs/controllers.md, "Amortise". */
        static const uint8_t slot6[6] = {0x01, 0x02, 0x14, 0x24, 0x18, 0x28};
        const uint8_t sl = slot6[p->phase];
        mask &= sl;
        if (mask) mask |= (uint8_t)(sl & 0x30u);
        p->phase = (uint8_t)(p->phase + 1u == 6u ? 0u : p->phase + 1u);
    } else if (p->amortise) {
        /* 1: q every period; m, v, r round-robin, one per period, each with 3·dt.
         * 2: q, m, v, r round-robin, each with 4·dt. The same adaptive ODEs sampled at
         * 1/slots the rate (docs/controllers.md, "Amortise"). */
        static const uint8_t slot_mask[2][4] = {{0x03, 0x05, 0x09, 0}, {0x01, 0x02, 0x04, 0x08}};
        const uint8_t slots = (uint8_t)(p->amortise + 2u);
        mask &= slot_mask[p->amortise - 1u][p->phase];
        p->phase = (uint8_t)(p->phase + 1u == slots ? 0u : p->phase + 1u);
    }
    p->pending = mask;
    RB_MARK(3);
    /* τ_F = −u: the derivation assumes ẍ = f + g0·u with g0 > 0, while the wheel
     * torque enters θ̈ with a minus sign (docs/controllers.md, "Sign"). */
    return -(yf + p->u_r);
}

#ifdef __AVR__
float ribtc_step(ctl_ribtc_t *p, const ctl_meas_t *meas) { return rb_step(p, meas, ribtc_fwd_avr); }
/* The whole step on the C forward pass: the bench's on-chip reference (unused by the
 * image, dropped by --gc-sections). */
float ribtc_step_c(ctl_ribtc_t *p, const ctl_meas_t *meas) { return rb_step(p, meas, ribtc_fwd_c); }
#else
float ribtc_step(ctl_ribtc_t *p, const ctl_meas_t *meas) { return rb_step(p, meas, ribtc_fwd_c); }
#endif

/* The AVR implementation of the update loops (ribtc_avr.S): rb_apply and rb_apply_v
 * bit for bit, with the 32-bit state and the product in registers (~50 cycles an
 * element instead of ~150; v: the Newton check and the table 1/v as well). The C
 * functions above stay the definition and the host implementation;
 * ribtc_adapt_c runs the adaptation on them on the chip for the bench's check. */
#if defined(__AVR__) && !defined(RB_C_KERNELS)
#define RB_ASM 1
void rb_apply_avr(int32_t *st, const int16_t *grad, uint8_t n, uint8_t stride, int16_t m,
                  int8_t sh, int16_t lim);
void rb_apply_v_avr(int32_t *v, int16_t *w, const int16_t *grad, int16_t m, int8_t sh,
                    int16_t lo);
uint32_t rb_grad_m_avr(const int16_t *c_a, const int16_t *c_d, const int16_t *w, int16_t *gm);
uint32_t rb_grad_v_avr(const int16_t *c_a, const int16_t *c_d, const int16_t *w, int16_t *gv);
uint32_t rb_grad_h_avr(const int16_t *c_b, const int32_t *q, const int16_t *gm, int16_t *gh);
#else
#define RB_ASM 0
#endif

static inline __attribute__((always_inline)) void
rb_apply_k(uint8_t hw, int32_t *st, const int16_t *grad, uint8_t n, uint8_t stride,
           rb_rate_t g, int16_t lim)
{
#if RB_ASM
    if (hw) {
        rb_apply_avr(st, grad, n, stride, g.m, g.sh, lim);
        return;
    }
#endif
    (void)hw;
    rb_apply(st, grad, n, stride, g, lim);
}

static inline __attribute__((always_inline)) uint32_t
rb_grad_h_k(uint8_t hw, const ctl_ribtc_t *p, const rb_grad_t *G, int16_t *gh)
{
#if RB_ASM
    if (hw) return rb_grad_h_avr(p->c_b, &p->q[0][0], G->gm, gh);
#endif
    (void)hw;
    return rb_grad_h(p, G, gh);
}

static inline __attribute__((always_inline)) void
rb_apply_v_k(uint8_t hw, int32_t *v, int16_t *w, const int16_t *grad, rb_rate_t g, int16_t lo)
{
#if RB_ASM
    if (hw) {
        rb_apply_v_avr(v, w, grad, g.m, g.sh, lo);
        return;
    }
#endif
    (void)hw;
    rb_apply_v(v, w, grad, g, lo);
}

/* r's learning rate: Q_r = y(N-1)·h, so ‖Q_r‖² = y(N-1)²‖h‖² and
 * Δr = dt·η_r·e2·y(N-1)·h; yp ≠ 0. */
static inline __attribute__((always_inline)) rb_rate_t
rb_rate_r(const ctl_ribtc_t *p, fx_pf_t dte2, fx_pf_t eps, uint32_t nh, int16_t yp, uint8_t neg)
{
    uint16_t ay = (uint16_t)(yp < 0 ? -(int32_t)yp : yp);
    fx_pf_t py = fx_pf_from_u32(ay);
    py.e = (int16_t)(py.e - 11); /* Q4.11 */
    fx_pf_t nr = fx_pf_from_u32(nh);
    nr.e = (int16_t)(nr.e - 10);
    fx_pf_t den = fx_pf_add(eps, fx_pf_mul(nr, fx_pf_mul(py, py)));
    fx_pf_t num = fx_pf_mul(fx_pf_mul(dte2, fx_pf_from_float(p->mu[3])), py);
    fx_pf_t g = fx_pf_mul(num, fx_pf_recip(den));
    return rb_rate(g, (uint8_t)(neg ^ (yp < 0)), 25, 1);
}

/* amortise 3, a split slot (v or r; pend has 0x10 or 0x20). First half: this period's
 * gradient into s_g (v: and its learning rate, r: ‖h‖², e2, y(N-1)); second half, the
 * next period: the rest of the law from the stored values, exactly as the unsplit slot
 * would have computed it in the first period (the parameters have not moved since:
 * only this slot touches v resp. r, and a network set or reset clears s_ok). */
static inline __attribute__((always_inline)) void rb_adapt_split(ctl_ribtc_t *p, uint8_t pend,
                                                                 const uint8_t hw)
{
    RB_GRAD;
    RB_MARK(4);
    const uint8_t isv = (pend & 0x04u) != 0;
    if (pend & 0x10u) {
        const float e2 = p->c_e2;
        uint32_t n;
        if (isv) {
#if RB_ASM
            if (hw) n = rb_grad_v_avr(p->c_a, p->c_d, &p->w[0][0], p->s_g);
            else
#endif
                n = rb_grad_v(p, p->s_g);
        } else {
#if RB_ASM
            if (hw) (void)rb_grad_m_avr(p->c_a, p->c_d, &p->w[0][0], G->gm);
            else
#endif
                (void)rb_grad_m(p, G);
            n = rb_grad_h_k(hw, p, G, p->s_g);
        }
        RB_MARK(5);
        if (isv) {
            const fx_pf_t eps = fx_pf_from_float(p->eps);
            fx_pf_t dte2 = fx_pf_mul((fx_pf_t){RB_DT_M, RB_DT_E}, fx_pf_from_float(e2));
            dte2 = fx_pf_mul(dte2, rb_slots6_pf);
            fx_pf_t g = rb_g(fx_pf_mul(dte2, fx_pf_from_float(p->mu[2])), eps, n, -10);
            rb_rate_t gr = rb_rate(g, e2 < 0.0f, 20, 1);
            p->s_rm = gr.m;
            p->s_rsh = gr.sh;
        } else {
            p->s_n = n;
            p->s_e2 = e2;
            p->s_yp = p->c_yp;
        }
        p->s_ok = (uint8_t)(pend & 0x0Cu);
        RB_MARK(6);
        RB_MARK(7);
        return;
    }
    /* second half */
    const uint8_t ok = p->s_ok;
    p->s_ok = 0;
    RB_MARK(5);
    if (!(ok & pend & 0x0Cu)) return; /* nothing stored (set or reset in between) */
    if (isv) {
        rb_rate_t gr = {p->s_rm, p->s_rsh};
        RB_MARK(6);
        if (gr.m != 0) rb_apply_v_k(hw, &p->v[0][0], &p->w[0][0], p->s_g, gr, rb_v_lo(p));
    } else {
        const int16_t yp = p->s_yp;
        if (yp != 0) {
            const float e2 = p->s_e2;
            const fx_pf_t eps = fx_pf_from_float(p->eps);
            fx_pf_t dte2 = fx_pf_mul((fx_pf_t){RB_DT_M, RB_DT_E}, fx_pf_from_float(e2));
            dte2 = fx_pf_mul(dte2, rb_slots6_pf);
            rb_rate_t gr = rb_rate_r(p, dte2, eps, p->s_n, yp, e2 < 0.0f);
            RB_MARK(6);
            if (gr.m != 0) rb_apply_k(hw, &p->r[0][0], p->s_g, NI * NF, 1, gr, R_HI);
        }
    }
    RB_MARK(7);
}

/* Adaptation phase: laws (27)-(30) for this period's slot, from what ribtc_step left.
 * hw: the AVR kernels (a constant after inlining). */
static inline __attribute__((always_inline)) void rb_adapt_body(ctl_ribtc_t *p, const uint8_t hw)
{
    const uint8_t mask = p->pending;
    if (mask == 0) return;
    p->pending = 0;
    if (mask & 0x30u) {
        rb_adapt_split(p, mask, hw);
        return;
    }
    RB_GRAD;
    RB_MARK(4);
    const float e2 = p->c_e2;
    const int16_t yp = p->c_yp;
    /* Variable learning rates η_s = μ_s/(ε + ‖Q_s‖²) (regularised eq. 48) and
     * forward-Euler steps Δs = dt·η_s·e2·Q_s (eq. 27-30), g = dt·μ_s·e2/(ε + ‖Q_s‖²).
     * Gradients (Q6.9) from this period's forward pass, before any parameter moves. */
    uint32_t nm = 0, nv = 0, nh = 0;
#if RB_ASM
    if (hw) {
        if (mask & 0x0Au) nm = rb_grad_m_avr(p->c_a, p->c_d, &p->w[0][0], G->gm);
        if (mask & 0x04u) nv = rb_grad_v_avr(p->c_a, p->c_d, &p->w[0][0], G->gv);
    } else
#endif
    {
        if (mask & 0x0Au) nm = rb_grad_m(p, G);
        if (mask & 0x04u) nv = rb_grad_v(p, G->gv);
    }
    if (mask & 0x08u) nh = rb_grad_h_k(hw, p, G, G->gh);
    RB_MARK(5);
    const uint8_t neg = e2 < 0.0f;
    const fx_pf_t eps = fx_pf_from_float(p->eps);
    fx_pf_t dte2 = fx_pf_mul((fx_pf_t){RB_DT_M, RB_DT_E}, fx_pf_from_float(e2));
    if (p->amortise == 2u) {
        dte2 = fx_pf_mul(dte2, rb_slots4_pf);
    } else if (p->amortise == 3u) {
        dte2 = fx_pf_mul(dte2, rb_slots6_pf);
    }
    if (mask & 1u) {
        uint32_t nq = 0;
        for (uint8_t k = 0; k < NF; ++k) {
            int16_t bk = p->c_b[k], g0 = p->c_bx[k], g1 = p->c_bx[k + NF];
            nq += (uint16_t)((uint16_t)fx_mulhi(bk, bk) >> 4) + (uint16_t)fx_mulhi(g0, g0) +
                  (uint16_t)fx_mulhi(g1, g1);
        }
        fx_pf_t g = rb_g(fx_pf_mul(dte2, fx_pf_from_float(p->mu[0])), eps, nq, -10);
        if (g.m != 0 && g.e >= -16) g = (fx_pf_t){32768u, -16}; /* q-rate ≤ 0.5 */
        rb_rate_t gb = rb_rate(g, neg, 11, 0), gx = rb_rate(g, neg, 13, 0);
        if (gb.m != 0) rb_apply_k(hw, &p->q[0][0], p->c_b, NF, 3, gb, Q_HI);
        if (gx.m != 0) {
            rb_apply_k(hw, &p->q[0][1], p->c_bx, NF, 3, gx, Q_HI);
            rb_apply_k(hw, &p->q[0][2], p->c_bx + NF, NF, 3, gx, Q_HI);
        }
    }
    RB_MARK(6);
    if (p->amortise == 1u) dte2 = fx_pf_mul(dte2, rb_slots_pf);
    if (mask & 2u) {
        fx_pf_t g = rb_g(fx_pf_mul(dte2, fx_pf_from_float(p->mu[1])), eps, nm, -10);
        rb_rate_t gr = rb_rate(g, neg, 20, 1);
        if (gr.m != 0) rb_apply_k(hw, &p->m[0][0], G->gm, NI * NF, 1, gr, M_HI);
    }
    if (mask & 4u) {
        fx_pf_t g = rb_g(fx_pf_mul(dte2, fx_pf_from_float(p->mu[2])), eps, nv, -10);
        rb_rate_t gr = rb_rate(g, neg, 20, 1);
        if (gr.m != 0) rb_apply_v_k(hw, &p->v[0][0], &p->w[0][0], G->gv, gr, rb_v_lo(p));
    }
    if ((mask & 8u) && yp != 0) {
        rb_rate_t gr = rb_rate_r(p, dte2, eps, nh, yp, neg);
        if (gr.m != 0) rb_apply_k(hw, &p->r[0][0], G->gh, NI * NF, 1, gr, R_HI);
    }
    RB_MARK(7);
}

void ribtc_adapt(ctl_ribtc_t *p) { rb_adapt_body(p, RB_ASM); }

#if RB_ASM
/* The same adaptation on the C kernels (firmware/bench/cycles.c compares the two). */
void ribtc_adapt_c(ctl_ribtc_t *p) { rb_adapt_body(p, 0); }
#endif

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
    *y_prev = (float)p->y_prev / 2048.0f;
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
            p->v[i][k] = clamp32((int32_t)(v[i * NF + k] * A_ST), (int32_t)rb_v_lo(p) << 16, V_MAX);
            p->r[i][k] = clamp32((int32_t)(r[i * NF + k] * R_ST), -R_MAX, R_MAX);
            p->w[i][k] = recip_w(p->v[i][k]);
        }
    p->y_prev = fx_from_float(y_prev, 2048.0f);
    p->pending = 0; /* a pending step was computed for the old network */
    p->s_ok = 0;    /* and so was a stored first half */
}
