/* Saturating int32 add/subtract for the per-period stage (estimator, actuation):
 * fx_add_sat32 / fx_sub_sat32 (control/fx.h, the definition) bit for bit. avr-gcc 5.4
 * lowers __builtin_add_overflow to compares of the operands and the sum (~20–30
 * cycles); here the overflow is the V flag of the 32-bit add itself: 6 cycles when it
 * does not overflow. On overflow both give a < 0 ? INT32_MIN : INT32_MAX, and the
 * wrapped result then has the opposite sign of a, so the limit is (r >> 31) ^ 2^31.
 * Host: the fx.h functions. */
#ifndef RUNTIME_SAT_H
#define RUNTIME_SAT_H

#include <stdint.h>

#include "control/fx.h"

#ifdef __AVR__
#define RT_SAT_FIX                                                                             \
    "   brvc 1f\n"                                                                             \
    "   lsl  %D0\n"      /* C = sign of the wrapped result */                                  \
    "   sbc  %A0, %A0\n" /* 0xFF if it is negative, i.e. a >= 0 overflowed up */               \
    "   mov  %B0, %A0\n"                                                                       \
    "   mov  %C0, %A0\n"                                                                       \
    "   mov  %D0, %A0\n"                                                                       \
    "   subi %D0, 0x80\n" /* ^ 0x80: INT32_MAX or INT32_MIN */                                 \
    "1:\n"
static inline int32_t rt_add_sat32(int32_t a, int32_t b)
{
    __asm__("   add  %A0, %A1\n"
            "   adc  %B0, %B1\n"
            "   adc  %C0, %C1\n"
            "   adc  %D0, %D1\n" RT_SAT_FIX
            : "+d"(a)
            : "r"(b));
    return a;
}
static inline int32_t rt_sub_sat32(int32_t a, int32_t b)
{
    __asm__("   sub  %A0, %A1\n"
            "   sbc  %B0, %B1\n"
            "   sbc  %C0, %C1\n"
            "   sbc  %D0, %D1\n" RT_SAT_FIX
            : "+d"(a)
            : "r"(b));
    return a;
}
#else
static inline int32_t rt_add_sat32(int32_t a, int32_t b) { return fx_add_sat32(a, b); }
static inline int32_t rt_sub_sat32(int32_t a, int32_t b) { return fx_sub_sat32(a, b); }
#endif

#endif
