/* Table exp for float callers, and the pseudo-float helpers (fx.h). */
#include "control/fx.h"

float fx_expf_neg(float x)
{
    if (!(x > 0.0f)) return 1.0f;
    if (x >= 16.0f) return 0.0f;
    uint32_t s = (uint32_t)(x * 16777216.0f);
    return (float)fx_exp_neg_q24(s) * (1.0f / 32768.0f);
}

fx_pf_t fx_pf_from_float(float x)
{
    /* The float's own mantissa and exponent: value = (1.f)·2^(E-127) = m·2^(E-142). */
    union {
        float f;
        uint32_t u;
    } c = {x};
    uint8_t e = fx_f32_exp(c.u);
    fx_pf_t r = {0, 0};
    if (e == 0u || e == 255u) return r;
    r.m = (uint16_t)(c.u >> 8) | 0x8000u;
    r.e = (int16_t)e - 142;
    return r;
}

fx_pf_t fx_pf_from_u32(uint32_t n)
{
    fx_pf_t r = {0, 0};
    if (n == 0) return r;
    int16_t e = 0;
    /* byte steps first (moves), then at most 7 single-bit shifts */
    if ((n >> 16) == 0) {
        n <<= 16;
        e -= 16;
    }
    if ((n >> 24) == 0) {
        n <<= 8;
        e -= 8;
    }
    while (!(n & 0x80000000ul)) {
        n <<= 1;
        e--;
    }
    r.m = (uint16_t)(n >> 16);
    r.e = (int16_t)(e + 16);
    return r;
}

fx_pf_t fx_pf_mul(fx_pf_t a, fx_pf_t b)
{
    fx_pf_t r = {0, 0};
    if (a.m == 0 || b.m == 0) return r;
    uint32_t p = fx_umul_hw(a.m, b.m); /* [2^30, 2^32); inline MULs, = fx_umul */
    if (p & 0x80000000ul) {
        r.m = (uint16_t)(p >> 16);
        r.e = (int16_t)(a.e + b.e + 16);
    } else {
        r.m = (uint16_t)((p << 1) >> 16);
        r.e = (int16_t)(a.e + b.e + 15);
    }
    return r;
}

fx_pf_t fx_pf_add(fx_pf_t a, fx_pf_t b)
{
    if (b.m == 0) return a;
    if (a.m == 0) return b;
    if (a.e < b.e) {
        fx_pf_t t = a;
        a = b;
        b = t;
    }
    int16_t d = (int16_t)(a.e - b.e);
    if (d >= 16) return a;
    uint16_t bm = b.m;
    if (d >= 8) {
        bm >>= 8;
        d -= 8;
    }
    bm >>= (uint8_t)d;
    uint32_t s = (uint32_t)a.m + bm;
    if (s & 0x10000ul) {
        a.m = (uint16_t)(s >> 1);
        a.e++;
    } else {
        a.m = (uint16_t)s;
    }
    return a;
}

fx_pf_t fx_pf_recip(fx_pf_t a)
{
    /* 1/(m·2^e) = (2^30/m)·2^(-30-e), 2^30/m from the table with 7-bit interpolation */
    uint8_t i = (uint8_t)((a.m - 32768u) >> 7);
    uint8_t f = (uint8_t)(a.m & 0x7Fu);
    uint16_t lo = FX_READ_U16(&fx_recip_tab[i]);
    uint16_t hi = FX_READ_U16(&fx_recip_tab[i + 1]);
    uint16_t rr = (uint16_t)(lo - (uint16_t)(((uint16_t)(lo - hi) * f + 64u) >> 7)); /* (2^14, 2^15] */
    fx_pf_t r;
    if (rr >= 32768u) {
        r.m = 32768u;
        r.e = (int16_t)(-30 - a.e);
    } else {
        r.m = (uint16_t)(rr << 1);
        r.e = (int16_t)(-31 - a.e);
    }
    return r;
}

int32_t fx_pf_to_i32(fx_pf_t a, int16_t sh)
{
    int16_t e = (int16_t)(a.e + sh); /* value = m·2^e */
    if (a.m == 0 || e < -17) return 0;
    if (e >= 16) return INT32_MAX;
    uint32_t v = a.m;
    if (e >= 0) return (int32_t)(v << e);
    uint8_t k = (uint8_t)(-e);
    return (int32_t)((v + (1ul << (k - 1))) >> k);
}

fx_coef_t fx_coef_from_float(float k)
{
    fx_coef_t r = {0, 15};
    if (!(k > 0.0f)) return r; /* 0 and NaN */
    if (k >= 1.0f) {
        r.sh = FX_COEF_ONE;
        return r;
    }
    /* the largest shift whose mantissa still fits 16 bits: c in [2^15, 2^16) */
    uint8_t sh = 0;
    float v = k * 65536.0f;
    while (sh < 15u && v < 32768.0f) {
        v *= 2.0f;
        sh++;
    }
    uint32_t c = (uint32_t)(v + 0.5f);
    if (c > 65535u) {
        if (sh == 0) {
            r.sh = FX_COEF_ONE; /* rounds to 1 */
            return r;
        }
        c = (c + 1u) >> 1; /* v rounded up to 2^16: one shift less */
        sh--;
    }
    r.c = (uint16_t)c;
    r.sh = sh;
    return r;
}

int32_t fx_i32_from_float_p2(float x, uint8_t sh)
{
    union {
        float f;
        uint32_t u;
    } c = {x};
    uint8_t e = fx_f32_exp(c.u);
    uint8_t neg = (uint8_t)(c.u >> 31);
    if (e == 255u && (c.u & 0x7FFFFFul)) return 0; /* NaN */
    if (e == 0u) return 0;                          /* zero, denormal: far below one LSB */
    if ((uint16_t)e + sh >= 157u) return neg ? INT32_MIN : INT32_MAX; /* |x·2^sh| >= 2^30 */
    /* 2v by one more exponent step, truncated, then halved with rounding: nearest,
     * half away from zero, without a soft-float add */
    c.u += (uint32_t)(sh + 1u) << 23;
    int32_t t = (int32_t)c.f;
    return neg ? -((1 - t) >> 1) : (t + 1) >> 1;
}

fx_kmul_t fx_kmul_from_coef(fx_coef_t k)
{
    fx_kmul_t r = {k.c, 0, 0, 0, 0, 0};
    if (k.sh == FX_COEF_ONE) {
        r.kind = 1;
        return r;
    }
    if (k.sh == 0) {
        r.kind = 2;
        return r;
    }
    r.rnd = (uint16_t)(1u << (k.sh - 1u));
    r.bytes = k.sh >= 8u;
    r.bits = (uint8_t)(k.sh & 7u);
    if (!r.bytes) r.bits = k.sh;
    r.m = r.bits ? (uint8_t)(1u << (8u - r.bits)) : 0u;
    return r;
}

int32_t fx_i32_from_float_p2_fast(float x, uint8_t sh)
{
    union {
        float f;
        uint32_t u;
    } c = {x};
    uint8_t e = fx_f32_exp(c.u);
    uint8_t neg = (uint8_t)(c.u >> 31);
    if (e == 255u && (c.u & 0x7FFFFFul)) return 0; /* NaN */
    if (e == 0u) return 0;                          /* zero, denormal */
    uint16_t es = (uint16_t)e + sh;
    if (es >= 157u) return neg ? INT32_MIN : INT32_MAX; /* |x·2^sh| >= 2^30 */
    /* |x|·2^sh = m·2^(es − 150), m = 1.f·2^23; 2v = m·2^(es − 149): the truncated 2v
     * (as the soft-float conversion of the exponent-stepped float), then halved with
     * rounding, half away from zero. es − 149 <= 7. */
    uint32_t m = (c.u & 0x7FFFFFul) | 0x800000ul;
    uint32_t t;
    if (es >= 149u) {
        t = m;
        for (uint8_t n = (uint8_t)(es - 149u); n; --n) t <<= 1;
    } else {
        uint8_t n = (uint8_t)(149u - es);
        if (n >= 25u) return 0; /* 2v < 1: rounds to 0 */
        t = m;
        if (n >= 16u) {
            t >>= 16;
            n -= 16u;
        }
        if (n >= 8u) {
            t >>= 8;
            n -= 8u;
        }
        for (; n; --n) t >>= 1;
    }
    int32_t v = (int32_t)((t + 1u) >> 1);
    return neg ? -v : v;
}
