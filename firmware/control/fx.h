/* Fixed-point helpers shared by the control laws (docs/controllers.md, "Fixed point").
 *
 * The ATmega2560 has a hardware 8x8 multiplier, so int16 x int16 -> int32 costs a
 * few dozen cycles where a soft-float multiply costs ~160 and an add ~165. Shifts of
 * int32 by multiples of 8 are byte moves; other shift counts cost a few cycles per bit.
 */
#ifndef CONTROL_FX_H
#define CONTROL_FX_H

#include <stdint.h>

#ifdef __AVR__
#include <avr/pgmspace.h>
#define FX_PROGMEM PROGMEM
#define FX_READ_U16(p) pgm_read_word(p)
#define FX_READ_U32(p) pgm_read_dword(p)
#else
#define FX_PROGMEM
#define FX_READ_U16(p) (*(p))
#define FX_READ_U32(p) (*(p))
#endif

extern const uint16_t fx_exp_frac[257]; /* 65535·exp(-i/256), flash on AVR */
extern const uint16_t fx_exp_whole[16]; /* 65535·exp(-n) */

static inline int16_t fx_sat16(int32_t x)
{
    return x > 32767 ? 32767 : (x < -32768 ? -32768 : (int16_t)x);
}

/* int16 x int16 -> int32, exact. On the AVR four hardware multiplies inline (AVR201
 * application note): ~21 cycles, where the libgcc call __mulhisi3 plus its register
 * shuffling costs ~35. The host (and the C reference in the bench self-test) uses the
 * plain C product; both are the exact product, so the results are bit-identical. */
static inline int32_t fx_mul_c(int16_t a, int16_t b) { return (int32_t)a * b; }
#ifdef __AVR__
static inline int32_t fx_mul(int16_t a, int16_t b)
{
    int32_t r;
    uint8_t z;
    __asm__("clr   %1\n\t"
            "muls  %B2, %B3\n\t" /* aH·bH, signed */
            "movw  %C0, r0\n\t"
            "mul   %A2, %A3\n\t" /* aL·bL, unsigned */
            "movw  %A0, r0\n\t"
            "mulsu %B2, %A3\n\t" /* aH·bL; C = sign of the partial product */
            "sbc   %D0, %1\n\t"  /* sign-extend it into the top byte */
            "add   %B0, r0\n\t"
            "adc   %C0, r1\n\t"
            "adc   %D0, %1\n\t"
            "mulsu %B3, %A2\n\t" /* bH·aL */
            "sbc   %D0, %1\n\t"
            "add   %B0, r0\n\t"
            "adc   %C0, r1\n\t"
            "adc   %D0, %1\n\t"
            "clr   __zero_reg__"
            : "=&r"(r), "=&r"(z)
            : "a"(a), "a"(b));
    return r;
}
#else
static inline int32_t fx_mul(int16_t a, int16_t b) { return fx_mul_c(a, b); }
#endif

/* unsigned 16 x 16 -> 32 (avr-gcc inlines three MULs plus a short call) */
static inline uint32_t fx_umul(uint16_t a, uint16_t b) { return (uint32_t)a * b; }

/* High word of an int32: a byte move, no shift loop. */
static inline int16_t fx_hi16(int32_t x) { return (int16_t)(x >> 16); }

/* Saturating int16 add/subtract: one 16-bit operation and an overflow branch. */
static inline int16_t fx_add_sat16(int16_t a, int16_t b)
{
    int16_t s;
    if (__builtin_add_overflow(a, b, &s)) return a < 0 ? INT16_MIN : INT16_MAX;
    return s;
}
static inline int16_t fx_sub_sat16(int16_t a, int16_t b)
{
    int16_t s;
    if (__builtin_sub_overflow(a, b, &s)) return a < 0 ? INT16_MIN : INT16_MAX;
    return s;
}

/* sat16(p >> n) for 8 <= n <= 16 without a 32-bit shift loop (avr-gcc shifts an
 * int32 one bit per iteration, ~7 cycles a bit): high word shifted left, low word
 * shifted right, saturation decided on the high word alone. */
static inline int16_t fx_shr_sat(int32_t p, uint8_t n)
{
    int16_t hi = (int16_t)(p >> 16);
    uint16_t lo = (uint16_t)p;
    uint8_t k = (uint8_t)(16u - n);
    if (k == 0) return hi;
    if (hi > (int16_t)(32767 >> k)) return 32767;
    if (hi < (int16_t)(-(32768 >> k))) return -32768;
    return (int16_t)(((uint16_t)hi << k) | (lo >> n));
}

/* sat16((a·b) >> n), 8 <= n <= 16 */
static inline int16_t fx_mulsh(int16_t a, int16_t b, uint8_t n) { return fx_shr_sat(fx_mul(a, b), n); }

/* (a·b) >> 16 */
static inline int16_t fx_mulhi(int16_t a, int16_t b) { return (int16_t)(fx_mul(a, b) >> 16); }

/* Biased exponent of a float's bit pattern: a 16-bit shift by 7 of the high word
 * (avr-gcc turns `u >> 23` on an int32 into a 23-iteration loop, ~115 cycles). */
static inline uint8_t fx_f32_exp(uint32_t u) { return (uint8_t)((uint16_t)((uint16_t)(u >> 16) << 1) >> 8); }

/* float -> int16 of x·scale, saturated; NaN maps to 0 so a bad sample cannot
 * reach the integer state (conversion of NaN to int is undefined in C). */
static inline int16_t fx_from_float(float x, float scale)
{
    /* Range and NaN from the exponent bits: one float compare costs ~70 cycles on
     * the AVR, a byte test a few. Rounds to nearest, half away from zero. */
    union {
        float f;
        uint32_t u;
    } c = {x * scale};
    uint8_t e = fx_f32_exp(c.u);
    uint8_t neg = (uint8_t)(c.u >> 31);
    if (e >= 142u) { /* |v| >= 32768, inf or NaN */
        if (e == 255u && (c.u & 0x7FFFFFul)) return 0;
        return neg ? -32768 : 32767;
    }
    c.u += 1ul << 23; /* 2v: exponent + 1, exact */
    int32_t t = (int32_t)c.f; /* trunc(2v) */
    t = neg ? -((1 - t) >> 1) : (t + 1) >> 1; /* nearest, half away from zero */
    return fx_sat16(t);
}

/* (a·b) >> 15 when it cannot overflow (|a| <= 32767 or |b| <= 32767 suffices). */
static inline int16_t fx_mulsh15(int16_t a, int16_t b)
{
    int32_t p = fx_mul(a, b);
    return (int16_t)(((uint16_t)(p >> 16) << 1) | ((uint16_t)p >> 15));
}

/* float -> int16 of x·2^sh, saturated, NaN -> 0: as fx_from_float, but the scaling is
 * an exponent add (a few cycles) instead of a soft-float multiply (~160). */
static inline int16_t fx_from_float_p2(float x, uint8_t sh)
{
    union {
        float f;
        uint32_t u;
    } c = {x};
    uint8_t e = fx_f32_exp(c.u);
    if (e == 0u) return 0; /* zero or denormal: |x·2^sh| < 0.5 for any sh used here */
    if (e == 255u) return (c.u & 0x7FFFFFul) ? 0 : ((c.u >> 31) ? -32768 : 32767);
    if ((uint16_t)e + sh >= 142u) return (c.u >> 31) ? -32768 : 32767;
    c.u += (uint32_t)sh << 23;
    return fx_from_float(c.f, 1.0f);
}

/* fx_from_float_p2 bit for bit from the float's bits, no soft-float conversion (~200
 * cycles -> ~60 on the AVR; host sweep in tests/firmware/test_control_laws.c, on-chip
 * sweep in firmware/bench/cycles.c). With M the 24-bit mantissa (hidden bit set) and
 * E = e + sh the scaled exponent, a = |x·2^sh| = M·2^(E-150) and fx_from_float's
 * rounding (half away from zero) is R = (trunc(2a) + 1) >> 1 with trunc(2a) =
 * M >> (149 - E). Below the saturation E ≤ 141, so the shift is ≥ 8: one byte move
 * (M >> 8 fits 16 bits), then k = 141 - E more (k ≥ 16: trunc(2a) = 0, R = 0).
 * R ≤ 32768: -R always fits, +32768 saturates as fx_sat16 does. */
static inline int16_t fx_from_float_p2_fast(float x, uint8_t sh)
{
    union {
        float f;
        uint32_t u;
    } c = {x};
    uint8_t e = fx_f32_exp(c.u);
    uint8_t neg = (uint8_t)((uint8_t)(c.u >> 24) >> 7);
    if (e == 0u) return 0;
    if (e == 255u) return (c.u & 0x7FFFFFul) ? 0 : (neg ? -32768 : 32767);
    if ((uint16_t)e + sh >= 142u) return neg ? -32768 : 32767;
    uint8_t k = (uint8_t)(141u - sh - e);
    if (k >= 16u) return 0;
    uint16_t m = (uint16_t)(c.u >> 8) | 0x8000u; /* M >> 8: mantissa bits 22..8, hidden bit 15 */
    if (k >= 8u) {
        m >>= 8;
        k = (uint8_t)(k - 8u);
    }
    while (k--) m >>= 1;
    uint16_t r = (uint16_t)((m >> 1) + (m & 1u)); /* (m + 1) >> 1 without the 17th bit */
    if (neg) return (int16_t)(-(int32_t)r);
    return r > 32767u ? 32767 : (int16_t)r;
}

/* int32 -> float of v·2^-sh: int -> float conversion, then an exponent subtract. */
static inline float fx_to_float_p2(int32_t v, uint8_t sh)
{
    union {
        float f;
        uint32_t u;
    } c = {(float)v};
    if (v != 0) c.u -= (uint32_t)sh << 23; /* |v| >= 1, so no underflow for sh < 100 */
    return c.f;
}

/* unsigned 16 x 16 -> 32, exact, four inline MULs on the AVR (~14 cycles; fx_umul's
 * C product becomes a call to __umulhisi3 plus argument moves, ~40). Same result as
 * fx_umul on every input (on-chip check in firmware/bench/cycles.c). */
#ifdef __AVR__
static inline uint32_t fx_umul_hw(uint16_t a, uint16_t b)
{
    uint32_t r;
    uint8_t z;
    __asm__("clr   %1\n\t"
            "mul   %A2, %A3\n\t" /* aL·bL */
            "movw  %A0, r0\n\t"
            "mul   %B2, %B3\n\t" /* aH·bH */
            "movw  %C0, r0\n\t"
            "mul   %B2, %A3\n\t" /* aH·bL */
            "add   %B0, r0\n\t"
            "adc   %C0, r1\n\t"
            "adc   %D0, %1\n\t"
            "mul   %A2, %B3\n\t" /* aL·bH */
            "add   %B0, r0\n\t"
            "adc   %C0, r1\n\t"
            "adc   %D0, %1\n\t"
            "clr   __zero_reg__"
            : "=&r"(r), "=&r"(z)
            : "r"(a), "r"(b));
    return r;
}
#else
static inline uint32_t fx_umul_hw(uint16_t a, uint16_t b) { return fx_umul(a, b); }
#endif

/* exp(-s) for s >= 0 given in Q8.24 (uint32); result in Q1.15, 0..32767.
 * s >= 16 returns 0 (exp(-16) = 1.1e-7 is below one LSB). Error <= 1 LSB + 2e-6.
 * Inline: it runs 8 times per RIBTC step and 6 per fuzzy step. */
static inline int16_t fx_exp_neg_q24(uint32_t s)
{
    uint8_t n = (uint8_t)(s >> 24);
    if (n >= 16) return 0;
    uint8_t i = (uint8_t)(s >> 16);
    uint8_t frac = (uint8_t)(s >> 8);
    uint16_t lo = FX_READ_U16(&fx_exp_frac[i]);
    uint16_t hi = FX_READ_U16(&fx_exp_frac[i + 1]);
    /* Linear interpolation between table points; lo > hi always (decreasing). */
    uint16_t ef = (uint16_t)(lo - (uint16_t)(((uint16_t)(lo - hi) * (uint16_t)frac + 128u) >> 8));
    uint16_t en = FX_READ_U16(&fx_exp_whole[n]);
    /* Q0.16 · Q0.16 = Q0.32 -> Q1.15 with rounding. */
    uint32_t p = fx_umul_hw(ef, en);
    return (int16_t)((uint16_t)((p + (1ul << 16)) >> 16) >> 1);
}

/* The name RIBTC's forward pass uses; one implementation (fx_umul_hw gives fx_umul's
 * product bit for bit). */
static inline int16_t fx_exp_neg_q24_hw(uint32_t s) { return fx_exp_neg_q24(s); }

/* ---- pseudo-float: value = m·2^e, m in [2^15, 2^16) (or m = 0 for zero) ----------
 * Used for the few scalars per step whose range is too wide for a fixed format (the
 * learning rates): a 16-bit mantissa, exact 16x16 products, a table reciprocal,
 * no soft-float. Magnitudes only; callers keep the sign. */
typedef struct {
    uint16_t m;
    int16_t e;
} fx_pf_t;

extern const uint16_t fx_recip_tab[257]; /* 2^30/(32768 + 128 i), flash on AVR */

fx_pf_t fx_pf_from_float(float x); /* |x|; zero, denormals -> 0; inf/NaN -> 0 */
fx_pf_t fx_pf_from_u32(uint32_t n);
fx_pf_t fx_pf_mul(fx_pf_t a, fx_pf_t b);
fx_pf_t fx_pf_add(fx_pf_t a, fx_pf_t b);
fx_pf_t fx_pf_recip(fx_pf_t a); /* a.m must be nonzero; relative error <= 2^-14 */
/* round(a·2^sh) as int32 for a result < 2^31 (saturated above), sh may be negative */
int32_t fx_pf_to_i32(fx_pf_t a, int16_t sh);

/* exp(-x) for float x >= 0 through the same table (x < 0 is treated as 0). */
float fx_expf_neg(float x);

/* int16 x uint16 -> int32, exact (avr-gcc 5.4 calls the 32x32 __mulsi3 for this
 * product written in C, ~70 cycles with its setup). Inline on the AVR like fx_mul. */
static inline int32_t fx_mulsu_c(int16_t a, uint16_t b) { return (int32_t)a * (int32_t)b; }
#ifdef __AVR__
static inline int32_t fx_mulsu(int16_t a, uint16_t b)
{
    int32_t r;
    uint8_t z;
    __asm__("clr   %1\n\t"
            "mulsu %B2, %B3\n\t" /* aH·bH, signed x unsigned */
            "movw  %C0, r0\n\t"
            "mul   %A2, %A3\n\t" /* aL·bL */
            "movw  %A0, r0\n\t"
            "mulsu %B2, %A3\n\t" /* aH·bL; C = sign of the partial product */
            "sbc   %D0, %1\n\t"
            "add   %B0, r0\n\t"
            "adc   %C0, r1\n\t"
            "adc   %D0, %1\n\t"
            "mul   %A2, %B3\n\t" /* aL·bH, unsigned */
            "add   %B0, r0\n\t"
            "adc   %C0, r1\n\t"
            "adc   %D0, %1\n\t"
            "clr   __zero_reg__"
            : "=&r"(r), "=&r"(z)
            : "a"(a), "a"(b));
    return r;
}
#else
static inline int32_t fx_mulsu(int16_t a, uint16_t b) { return fx_mulsu_c(a, b); }
#endif

/* ---- constant coefficients for int32 states (runtime measurement stage, drive loop,
 * duty map). A coefficient k in [0, 1] is c·2^-(16+sh), c < 2^16, 0 <= sh <= 15, chosen
 * on CONFIG by fx_coef_from_float (the only float work); sh = FX_COEF_ONE marks k = 1
 * exactly, so "no filter" settings stay exact. fx_coef_mul(a, k) = round(a·k) from the
 * exact 48-bit product: two 16x16 multiplies, no soft-float, no 64-bit arithmetic. */
#define FX_COEF_ONE 0xFFu
typedef struct {
    uint16_t c;
    uint8_t sh;
} fx_coef_t;

fx_coef_t fx_coef_from_float(float k); /* k clamped to [0, 1]; NaN -> 0 */

static inline int32_t fx_coef_mul(int32_t a, fx_coef_t k)
{
    if (k.sh == FX_COEF_ONE) return a;
    /* a·c = ah·c·2^16 + al·c; floor(a·c / 2^16) = ah·c + floor(al·c / 2^16). The
     * signed·unsigned high product is within int32 for any a, c. */
    int32_t hi = fx_mulsu((int16_t)(a >> 16), k.c);
    uint32_t lo = fx_umul((uint16_t)a, k.c);
    int32_t s = hi + (int32_t)(uint16_t)(lo >> 16);
    uint8_t n = k.sh;
    if (n == 0) return s + (int32_t)((uint16_t)lo >> 15); /* round on the dropped half */
    s += (int32_t)1 << (n - 1u);                              /* round half up */
    if (n >= 8) {
        s >>= 8; /* byte move */
        n -= 8;
    }
    return s >> n;
}

/* Saturating int32 add/subtract (states that integrate an unbounded input). */
static inline int32_t fx_add_sat32(int32_t a, int32_t b)
{
    int32_t s;
    if (__builtin_add_overflow(a, b, &s)) return a < 0 ? INT32_MIN : INT32_MAX;
    return s;
}
static inline int32_t fx_sub_sat32(int32_t a, int32_t b)
{
    int32_t s;
    if (__builtin_sub_overflow(a, b, &s)) return a < 0 ? INT32_MIN : INT32_MAX;
    return s;
}

/* float -> int32 of x·2^sh, rounded to nearest (half away from zero), NaN -> 0;
 * |x·2^sh| >= 2^30 saturates to INT32_MIN/INT32_MAX. The scaling is an exponent add
 * and the rounding an integer step (no soft-float multiply or add). */
int32_t fx_i32_from_float_p2(float x, uint8_t sh);

/* ---- the same coefficients prepared for the per-period hot path ------------------
 * fx_coef_mul spends most of its time on two variable-count int32 shift loops (the
 * rounding term 1 << (sh − 1) and the final >> sh, ~7 cycles a bit). fx_kmul_t keeps
 * the rounding term and the byte/bit split of sh decided on CONFIG; fx_kmul(a, k) is
 * fx_coef_mul(a, coef) bit for bit (tests/firmware/test_runtime.c). */
typedef struct {
    uint16_t c;
    uint16_t rnd;  /* 2^(sh−1) (sh ≥ 1), 0 for sh = 0 */
    uint8_t bytes; /* sh ≥ 8: one byte move */
    uint8_t bits;  /* sh mod 8 when bytes, else sh */
    uint8_t kind;  /* 0 general, 1 k = 1 exactly, 2 sh = 0 (round on bit 15) */
    uint8_t m;     /* 2^(8 − bits) for bits ≥ 1 (the bit shift as a multiply), 0 for bits = 0 */
} fx_kmul_t;

fx_kmul_t fx_kmul_from_coef(fx_coef_t k);

/* floor(a·c / 2^16) of the exact 48-bit product, and its byte 1 (bits 8..15) in *b1.
 * On the AVR eight hardware multiplies inline (~50 cycles; the C form calls
 * __muluhisi3 and spills, ~150). */
static inline int32_t fx_mul32u16_hi_c(int32_t a, uint16_t c, uint8_t *b1)
{
    int64_t p = (int64_t)a * c;
    *b1 = (uint8_t)((uint64_t)p >> 8);
    return (int32_t)(p >> 16);
}
#ifdef __AVR__
static inline int32_t fx_mul32u16_hi(int32_t a, uint16_t c, uint8_t *b1)
{
    int32_t s; /* product bytes 2..5 */
    uint8_t p1, z;
    /* unsigned 32x16 product (any registers: plain MUL only), then the sign of a:
     * a·c = (unsigned a)·c − 2^32·c when a < 0, i.e. subtract c from bytes 4, 5 */
    __asm__("clr   %2\n\t"
            "mul   %A3, %A4\n\t" /* a0·c0 -> bytes 0, 1 */
            "mov   %1, r1\n\t"
            "mul   %B3, %B4\n\t" /* a1·c1 -> 2, 3 */
            "movw  %A0, r0\n\t"
            "mul   %D3, %B4\n\t" /* a3·c1 -> 4, 5 */
            "movw  %C0, r0\n\t"
            "mul   %C3, %B4\n\t" /* a2·c1 -> 3, 4 */
            "add   %B0, r0\n\t"
            "adc   %C0, r1\n\t"
            "adc   %D0, %2\n\t"
            "mul   %D3, %A4\n\t" /* a3·c0 -> 3, 4 */
            "add   %B0, r0\n\t"
            "adc   %C0, r1\n\t"
            "adc   %D0, %2\n\t"
            "mul   %A3, %B4\n\t" /* a0·c1 -> 1, 2 */
            "add   %1, r0\n\t"
            "adc   %A0, r1\n\t"
            "adc   %B0, %2\n\t"
            "adc   %C0, %2\n\t"
            "adc   %D0, %2\n\t"
            "mul   %B3, %A4\n\t" /* a1·c0 -> 1, 2 */
            "add   %1, r0\n\t"
            "adc   %A0, r1\n\t"
            "adc   %B0, %2\n\t"
            "adc   %C0, %2\n\t"
            "adc   %D0, %2\n\t"
            "mul   %C3, %A4\n\t" /* a2·c0 -> 2, 3 */
            "add   %A0, r0\n\t"
            "adc   %B0, r1\n\t"
            "adc   %C0, %2\n\t"
            "adc   %D0, %2\n\t"
            "sbrs  %D3, 7\n\t"
            "rjmp  1f\n\t"
            "sub   %C0, %A4\n\t"
            "sbc   %D0, %B4\n"
            "1:\n\t"
            "clr   __zero_reg__"
            : "=&r"(s), "=&r"(p1), "=&r"(z)
            : "r"(a), "r"(c));
    *b1 = p1;
    return s;
}
#else
static inline int32_t fx_mul32u16_hi(int32_t a, uint16_t c, uint8_t *b1) { return fx_mul32u16_hi_c(a, c, b1); }
#endif

/* s >> (8 − log2 m) (arithmetic) for m = 2^1 .. 2^7, i.e. a right shift by 1..7 bits:
 * floor(s·m / 2^8), bytes 1..4 of the 40-bit product s·m. On the AVR four inline
 * multiplies, 21 cycles whatever the count, where avr-gcc's loop of single int32
 * shifts costs 7 cycles a bit (49 for 7). The host shifts. */
#ifdef __AVR__
static inline int32_t fx_asr_by_mul(int32_t s, uint8_t m, uint8_t bits)
{
    (void)bits;
    int32_t r;
    uint8_t z;
    /* byte k of s times m lands in bytes k, k+1 of the product; byte 0 is dropped
     * (only lo(s0·m) goes there, so no carry is lost); the top byte is signed (plain MUL, any registers, then the sign). */
    __asm__("mul   %D2, %3\n\t" /* s3·m -> bytes 3, 4 (result bytes 2, 3) */
            "movw  %C0, r0\n\t"
            "sbrc  %D2, 7\n\t"  /* s3 signed: s3·m − 2^8·m, i.e. m off result byte 3 */
            "sub   %D0, %3\n\t"
            "mul   %B2, %3\n\t" /* s1·m -> bytes 1, 2 (result 0, 1) */
            "movw  %A0, r0\n\t"
            "mul   %A2, %3\n\t" /* s0·m: high byte -> byte 1 (result 0) */
            "clr   %1\n\t"
            "add   %A0, r1\n\t"
            "adc   %B0, %1\n\t"
            "adc   %C0, %1\n\t"
            "adc   %D0, %1\n\t"
            "mul   %C2, %3\n\t" /* s2·m -> bytes 2, 3 (result 1, 2) */
            "add   %B0, r0\n\t"
            "adc   %C0, r1\n\t"
            "adc   %D0, %1\n\t"
            "clr   __zero_reg__"
            : "=&r"(r), "=&r"(z)
            : "r"(s), "r"(m));
    return r;
}
#else
static inline int32_t fx_asr_by_mul(int32_t s, uint8_t m, uint8_t bits)
{
    (void)m;
    return s >> bits;
}
#endif

static inline int32_t fx_kmul(int32_t a, fx_kmul_t k)
{
    if (k.kind == 1u) return a;
    uint8_t b1;
    int32_t s = fx_mul32u16_hi(a, k.c, &b1);
    if (k.kind == 2u) return s + (int32_t)(b1 >> 7);
    s += (int32_t)k.rnd;
    if (k.bytes) s >>= 8;
    if (k.m) s = fx_asr_by_mul(s, k.m, k.bits);
    return s;
}

/* fx_i32_from_float_p2 bit for bit, from the float's bits: the mantissa shifted by the
 * exponent (byte moves, then at most 7 single shifts) instead of a soft-float
 * conversion (~300 cycles on the AVR). */
int32_t fx_i32_from_float_p2_fast(float x, uint8_t sh);

#endif
