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

/* float -> int16 of x·scale, saturated; NaN maps to 0 so a bad sample cannot
 * reach the integer state (conversion of NaN to int is undefined in C). */
static inline int16_t fx_from_float(float x, float scale)
{
    float v = x * scale;
    if (v >= 32767.0f) return 32767;
    if (v > -32768.0f) return (int16_t)(v >= 0.0f ? v + 0.5f : v - 0.5f);
    if (v <= -32768.0f) return -32768;
    return 0;
}

/* exp(-s) for s >= 0 given in Q8.24 (uint32); result in Q1.15, 0..32767.
 * s >= 16 returns 0 (exp(-16) = 1.1e-7 is below one LSB). Error <= 1 LSB + 2e-6. */
int16_t fx_exp_neg_q24(uint32_t s);

/* exp(-x) for float x >= 0 through the same table (x < 0 is treated as 0). */
float fx_expf_neg(float x);

#endif
