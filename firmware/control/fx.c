/* Fixed-point exp(-s) by table: exp(-s) = exp(-n)·exp(-f), f interpolated. */
#include "control/fx.h"

int16_t fx_exp_neg_q24(uint32_t s)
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
    uint32_t p = (uint32_t)ef * en;
    return (int16_t)((p + (1ul << 16)) >> 17);
}

float fx_expf_neg(float x)
{
    if (!(x > 0.0f)) return 1.0f;
    if (x >= 16.0f) return 0.0f;
    uint32_t s = (uint32_t)(x * 16777216.0f);
    return (float)fx_exp_neg_q24(s) * (1.0f / 32768.0f);
}
