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
#else
#define FX_PROGMEM
#define FX_READ_U16(p) (*(p))
#endif

extern const uint16_t fx_exp_frac[257]; /* 65535·exp(-i/256), flash on AVR */
extern const uint16_t fx_exp_whole[16]; /* 65535·exp(-n) */

static inline int16_t fx_sat16(int32_t x)
{
    return x > 32767 ? 32767 : (x < -32768 ? -32768 : (int16_t)x);
}

static inline int32_t fx_mul(int16_t a, int16_t b) { return (int32_t)a * b; }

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
    uint8_t e = (uint8_t)(c.u >> 23);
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

/* exp(-s) for s >= 0 given in Q8.24 (uint32); result in Q1.15, 0..32767.
 * s >= 16 returns 0 (exp(-16) = 1.1e-7 is below one LSB). Error <= 1 LSB + 2e-6. */
int16_t fx_exp_neg_q24(uint32_t s);

/* exp(-x) for float x >= 0 through the same table (x < 0 is treated as 0). */
float fx_expf_neg(float x);

#endif
