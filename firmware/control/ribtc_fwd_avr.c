/* RIBTC output phase on the AVR: ribtc_fwd_avr is ribtc_fwd_c (control/ribtc.c, the
 * definition) in hand-written assembly, the same integer arithmetic bit for bit.
 *
 * Why: avr-gcc 5.4 spends 150-300 cycles an element on the C passes (loop state on the
 * frame, 32-bit shifts as bit loops, branchy saturation). Here one loop over the 8
 * fields does x_r, d, s, b, Γ, b·ψ for both inputs with everything of a field in
 * registers: no x_r scratch, no re-loads of d or b, and every shift is a few
 * single-bit steps on the bytes that matter.
 *
 * Operation by operation (C names from control/fx.h):
 *   fx_mul          MULS16: the AVR201 sequence fx_mul uses (operands in r16..r23)
 *   fx_mulhi        high word of MULS16 (r26:r27)
 *   fx_add_sat16    add/adc; on overflow (V) both addends had the sign of the product
 *                   term, so the limit follows its sign bit (the C tests the other
 *                   addend: same sign whenever V is set)
 *   fx_sub_sat16    sub/sbc; on overflow the limit follows the minuend's sign, as in C
 *   fx_shr_sat(.,10) p >> 2 on bytes 1..3 gives bits 10..25; saturation exactly when
 *                   bits 25..31 are not all equal, i.e. hi16 outside [-512, 511]
 *   fx_shr_sat(.,13) = the same on u = tk >> 3 (u's bits 10..25 are tk's 13..28, and
 *                   u's 25..31 are equal exactly when tk's 28..31 are)
 *   fx_mulsh15      bits 15..30 of MULS16: one left shift of bytes 1..3
 *   d0² + d1²       unsigned squares of |d| (|-32768| = 32768 as unsigned: 2^30)
 *   fx_exp_neg_q24  the same table reads (lpm, as pgm_read_word) and interpolation:
 *                   t = ((lo - hi)·frac + 128) >> 8 on 16 bits as on the AVR's int
 *                   (lo - hi ≤ 255 in fx_exp_frac, so the 16-bit product never wraps
 *                   and t ≤ 255 fits the high byte), then (hi16(ef·en) + 1) >> 1
 *
 * The inputs x1, x2, y(N-1) are parked in a 6-byte static block (one controller on the
 * chip, never run from an ISR: the same assumption as ribtc.c's static scratch), which
 * keeps r16..r23, the only registers MULS/MULSU take, free for the products.
 * Register use: r2 zero, r3 field counter, r4..r7 Σd² then b·ψ terms, r8..r11 y,
 * r12:r13 &w[0][k], r14:r15 &hi16(q[k][0]), Y &hi16(m[0][k]), Z rebased per array and
 * for the table reads. Call-saved registers are pushed (avr-gcc ABI: p r24:r25, x1
 * r22:r23, x2 r20:r21, yp r18:r19, result r22..r25, r1 zero on return). */
#include "control/laws.h"

#ifdef __AVR__
#include <stddef.h>

#include "control/fx.h"

/* Byte offsets the assembly uses (AVR layout: no padding). */
#define RBA_Q 0
#define RBA_M 96
#define RBA_R 224
#define RBA_W 288
#define RBA_CD 370
#define RBA_CBX 402
#define RBA_CB 434
#define RBA_CA 450
_Static_assert(offsetof(ctl_ribtc_t, q) == RBA_Q && offsetof(ctl_ribtc_t, m) == RBA_M &&
                   offsetof(ctl_ribtc_t, r) == RBA_R && offsetof(ctl_ribtc_t, w) == RBA_W &&
                   offsetof(ctl_ribtc_t, c_d) == RBA_CD && offsetof(ctl_ribtc_t, c_bx) == RBA_CBX &&
                   offsetof(ctl_ribtc_t, c_b) == RBA_CB && offsetof(ctl_ribtc_t, c_a) == RBA_CA,
               "ctl_ribtc_t layout differs from the offsets ribtc_fwd_avr uses");
_Static_assert(CTL_RB_NF == 8 && CTL_RB_NI == 2, "ribtc_fwd_avr is written for 2 x 8 fields");
_Static_assert(sizeof(int) == 2, "AVR int");

#define RBA_S_(x) #x
#define RBA_S(x) RBA_S_(x)

__asm__(
    ".section .text.ribtc_fwd_avr,\"ax\",@progbits\n"
    ".global ribtc_fwd_avr\n"
    ".type ribtc_fwd_avr, @function\n"
    ".lcomm rba_in, 6\n" /* x1, x2, yp */
    /* P = r24..r27 = a·b, signed 16x16 (aL, aH, bL, bH in r16..r23); r2 = 0 */
    ".macro RBA_MULS aL, aH, bL, bH\n"
    "  muls  \\aH, \\bH\n"
    "  movw  r26, r0\n"
    "  mul   \\aL, \\bL\n"
    "  movw  r24, r0\n"
    "  mulsu \\aH, \\bL\n"
    "  sbc   r27, r2\n"
    "  add   r25, r0\n"
    "  adc   r26, r1\n"
    "  adc   r27, r2\n"
    "  mulsu \\bH, \\aL\n"
    "  sbc   r27, r2\n"
    "  add   r25, r0\n"
    "  adc   r26, r1\n"
    "  adc   r27, r2\n"
    ".endm\n"
    /* L:H = sat16(L:H + r26:r27) */
    ".macro RBA_ADDSAT L, H\n"
    "  add   \\L, r26\n"
    "  adc   \\H, r27\n"
    "  brvc  1f\n"
    "  ldi   \\L, 0xFF\n"
    "  ldi   \\H, 0x7F\n"
    "  sbrs  r27, 7\n"
    "  rjmp  1f\n"
    "  ldi   \\L, 0x00\n"
    "  ldi   \\H, 0x80\n"
    "1:\n"
    ".endm\n"
    /* L:H = sat16(L:H - bL:bH), the minuend's sign in bit 7 of S */
    ".macro RBA_SUBSAT L, H, bL, bH, S\n"
    "  sub   \\L, \\bL\n"
    "  sbc   \\H, \\bH\n"
    "  brvc  1f\n"
    "  ldi   \\L, 0xFF\n"
    "  ldi   \\H, 0x7F\n"
    "  sbrs  \\S, 7\n"
    "  rjmp  1f\n"
    "  ldi   \\L, 0x00\n"
    "  ldi   \\H, 0x80\n"
    "1:\n"
    ".endm\n"
    /* r25:r26 (low, high) = sat16(P >> 10); clobbers r24, r27 */
    ".macro RBA_SHR10SAT\n"
    "  asr   r27\n"
    "  ror   r26\n"
    "  ror   r25\n"
    "  asr   r27\n"
    "  ror   r26\n"
    "  ror   r25\n"
    "  mov   r24, r26\n"
    "  lsl   r24\n"
    "  sbc   r24, r24\n" /* 0x00 / 0xFF: the sign extension of the result */
    "  cp    r24, r27\n"
    "  breq  1f\n"
    "  ldi   r25, 0xFF\n"
    "  ldi   r26, 0x7F\n"
    "  sbrs  r27, 7\n"
    "  rjmp  1f\n"
    "  ldi   r25, 0x00\n"
    "  ldi   r26, 0x80\n"
    "1:\n"
    ".endm\n"
    /* r25:r26 = |r25:r26| (unsigned) */
    ".macro RBA_ABS\n"
    "  sbrs  r26, 7\n"
    "  rjmp  1f\n"
    "  com   r26\n"
    "  neg   r25\n"
    "  sbci  r26, 0xFF\n"
    "1:\n"
    ".endm\n"
    /* Z = r12:r13 + off (the int16 arrays, indexed 2k) */
    ".macro RBA_Z16 off\n"
    "  movw  r30, r12\n"
    "  subi  r30, lo8(-(\\off))\n"
    "  sbci  r31, hi8(-(\\off))\n"
    ".endm\n"
    "ribtc_fwd_avr:\n"
    "  push  r2\n  push  r3\n  push  r4\n  push  r5\n  push  r6\n  push  r7\n"
    "  push  r8\n  push  r9\n  push  r10\n  push  r11\n  push  r12\n  push  r13\n"
    "  push  r14\n  push  r15\n  push  r16\n  push  r17\n  push  r28\n  push  r29\n"
    "  clr   r2\n"
    "  sts   rba_in+0, r22\n"
    "  sts   rba_in+1, r23\n"
    "  sts   rba_in+2, r20\n"
    "  sts   rba_in+3, r21\n"
    "  sts   rba_in+4, r18\n"
    "  sts   rba_in+5, r19\n"
    "  movw  r28, r24\n"
    "  subi  r28, lo8(-(" RBA_S(RBA_M) "+2))\n" /* Y = &hi16(m[0][0]) */
    "  sbci  r29, hi8(-(" RBA_S(RBA_M) "+2))\n"
    "  movw  r12, r24\n"
    "  ldi   r16, lo8(" RBA_S(RBA_W) ")\n" /* r12:r13 = &w[0][0] */
    "  ldi   r17, hi8(" RBA_S(RBA_W) ")\n"
    "  add   r12, r16\n"
    "  adc   r13, r17\n"
    "  movw  r14, r24\n"
    "  ldi   r16, " RBA_S(RBA_Q) "+2\n" /* r14:r15 = &hi16(q[0][0]) */
    "  add   r14, r16\n"
    "  adc   r15, r2\n"
    "  clr   r8\n  clr   r9\n  movw  r10, r8\n"
    "  ldi   r16, 8\n"
    "  mov   r3, r16\n"
    ".Lrba_field:\n"
    /* x_r0, x_r1 = sat(x_i + hi16(hi16(r[i][k])·yp)) -> r20:r21, r22:r23 */
    "  movw  r30, r28\n"
    "  subi  r30, lo8(-(" RBA_S(RBA_R) "-" RBA_S(RBA_M) "))\n"
    "  sbci  r31, hi8(-(" RBA_S(RBA_R) "-" RBA_S(RBA_M) "))\n"
    "  ldd   r16, Z+0\n"
    "  ldd   r17, Z+1\n"
    "  ldd   r18, Z+32\n"
    "  ldd   r19, Z+33\n"
    "  lds   r22, rba_in+4\n"
    "  lds   r23, rba_in+5\n"
    "  RBA_MULS r16, r17, r22, r23\n"
    "  lds   r20, rba_in+0\n"
    "  lds   r21, rba_in+1\n"
    "  RBA_ADDSAT r20, r21\n"
    "  RBA_MULS r18, r19, r22, r23\n"
    "  lds   r22, rba_in+2\n"
    "  lds   r23, rba_in+3\n"
    "  RBA_ADDSAT r22, r23\n"
    /* d0 = sat((sat(x_r0 - hi16(m[0][k]))·w[0][k]) >> 10) -> c_d[k]; S = d0² */
    "  ldd   r24, Y+0\n"
    "  ldd   r25, Y+1\n"
    "  movw  r16, r20\n"
    "  RBA_SUBSAT r16, r17, r24, r25, r21\n"
    "  movw  r30, r12\n"
    "  ldd   r18, Z+0\n"
    "  ldd   r19, Z+1\n"
    "  RBA_MULS r16, r17, r18, r19\n"
    "  RBA_SHR10SAT\n"
    "  RBA_Z16 " RBA_S(RBA_CD) "-" RBA_S(RBA_W) "\n"
    "  std   Z+0, r25\n"
    "  std   Z+1, r26\n"
    "  RBA_ABS\n"
    "  mul   r25, r25\n"
    "  movw  r4, r0\n"
    "  mul   r26, r26\n"
    "  movw  r6, r0\n"
    "  mul   r25, r26\n"
    "  add   r5, r0\n"
    "  adc   r6, r1\n"
    "  adc   r7, r2\n"
    "  add   r5, r0\n"
    "  adc   r6, r1\n"
    "  adc   r7, r2\n"
    /* d1 the same -> c_d[k + 8]; S += d1² */
    "  ldd   r24, Y+32\n"
    "  ldd   r25, Y+33\n"
    "  movw  r16, r22\n"
    "  RBA_SUBSAT r16, r17, r24, r25, r23\n"
    "  movw  r30, r12\n"
    "  ldd   r18, Z+16\n"
    "  ldd   r19, Z+17\n"
    "  RBA_MULS r16, r17, r18, r19\n"
    "  RBA_SHR10SAT\n"
    "  RBA_Z16 " RBA_S(RBA_CD) "-" RBA_S(RBA_W) "\n"
    "  std   Z+16, r25\n"
    "  std   Z+17, r26\n"
    "  RBA_ABS\n"
    "  mul   r25, r25\n"
    "  movw  r16, r0\n"
    "  mul   r26, r26\n"
    "  movw  r18, r0\n"
    "  mul   r25, r26\n"
    "  add   r17, r0\n"
    "  adc   r18, r1\n"
    "  adc   r19, r2\n"
    "  add   r17, r0\n"
    "  adc   r18, r1\n"
    "  adc   r19, r2\n"
    "  add   r4, r16\n"
    "  adc   r5, r17\n"
    "  adc   r6, r18\n"
    "  adc   r7, r19\n"
    /* b = exp(-S): n = S3, i = S2, frac = S1 -> r16:r17 */
    "  mov   r30, r7\n"
    "  cpi   r30, 16\n"
    "  brlo  2f\n"
    "  clr   r16\n"
    "  clr   r17\n"
    "  rjmp  3f\n"
    "2:\n"
    "  mov   r30, r6\n"
    "  ldi   r31, 0\n"
    "  lsl   r30\n"
    "  rol   r31\n"
    "  subi  r30, lo8(-(fx_exp_frac))\n"
    "  sbci  r31, hi8(-(fx_exp_frac))\n"
    "  lpm   r16, Z+\n"
    "  lpm   r17, Z+\n" /* lo */
    "  lpm   r18, Z+\n"
    "  lpm   r19, Z\n" /* hi */
    "  movw  r24, r16\n"
    "  sub   r24, r18\n"
    "  sbc   r25, r19\n" /* lo - hi */
    "  mul   r24, r5\n"
    "  movw  r26, r0\n"
    "  mul   r25, r5\n"
    "  add   r27, r0\n" /* (lo - hi)·frac mod 2^16 */
    "  sbrc  r26, 7\n"
    "  inc   r27\n" /* t = (· + 128) >> 8 */
    "  sub   r16, r27\n"
    "  sbc   r17, r2\n" /* ef = lo - t */
    "  mov   r30, r7\n"
    "  ldi   r31, 0\n"
    "  lsl   r30\n"
    "  subi  r30, lo8(-(fx_exp_whole))\n"
    "  sbci  r31, hi8(-(fx_exp_whole))\n"
    "  lpm   r18, Z+\n"
    "  lpm   r19, Z\n" /* en */
    "  mul   r16, r18\n"
    "  mov   r25, r1\n"
    "  mul   r17, r19\n"
    "  movw  r26, r0\n"
    "  mul   r17, r18\n"
    "  add   r25, r0\n"
    "  adc   r26, r1\n"
    "  adc   r27, r2\n"
    "  mul   r16, r19\n"
    "  add   r25, r0\n"
    "  adc   r26, r1\n"
    "  adc   r27, r2\n" /* r26:r27 = hi16(ef·en) */
    "  adiw  r26, 1\n"
    "  lsr   r27\n"
    "  ror   r26\n"
    "  movw  r16, r26\n"
    "3:\n"
    /* Γ: b·x_r0 -> r18:r19, b·x_r1 -> r20:r21 (bits 15..30 of the products) */
    "  RBA_MULS r16, r17, r20, r21\n"
    "  lsl   r25\n"
    "  rol   r26\n"
    "  rol   r27\n"
    "  movw  r18, r26\n"
    "  RBA_MULS r16, r17, r22, r23\n"
    "  lsl   r25\n"
    "  rol   r26\n"
    "  rol   r27\n"
    "  movw  r20, r26\n"
    "  RBA_Z16 " RBA_S(RBA_CBX) "-" RBA_S(RBA_W) "\n"
    "  std   Z+0, r18\n"
    "  std   Z+1, r19\n"
    "  std   Z+16, r20\n"
    "  std   Z+17, r21\n"
    /* tk = (q0·b >> 2) + q1·b·x_r0 + q2·b·x_r1 -> P */
    "  movw  r30, r14\n"
    "  ldd   r22, Z+0\n"
    "  ldd   r23, Z+1\n"
    "  RBA_MULS r22, r23, r16, r17\n"
    "  asr   r27\n  ror   r26\n  ror   r25\n  ror   r24\n"
    "  asr   r27\n  ror   r26\n  ror   r25\n  ror   r24\n"
    "  movw  r4, r24\n"
    "  movw  r6, r26\n"
    "  ldd   r22, Z+4\n"
    "  ldd   r23, Z+5\n"
    "  RBA_MULS r22, r23, r18, r19\n"
    "  add   r4, r24\n"
    "  adc   r5, r25\n"
    "  adc   r6, r26\n"
    "  adc   r7, r27\n"
    "  ldd   r22, Z+8\n"
    "  ldd   r23, Z+9\n"
    "  RBA_MULS r22, r23, r20, r21\n"
    "  add   r24, r4\n"
    "  adc   r25, r5\n"
    "  adc   r26, r6\n"
    "  adc   r27, r7\n"
    /* u = tk >> 3; y += u; c_a = sat16(tk >> 13) = sat16(u >> 10) */
    "  asr   r27\n  ror   r26\n  ror   r25\n  ror   r24\n"
    "  asr   r27\n  ror   r26\n  ror   r25\n  ror   r24\n"
    "  asr   r27\n  ror   r26\n  ror   r25\n  ror   r24\n"
    "  add   r8, r24\n"
    "  adc   r9, r25\n"
    "  adc   r10, r26\n"
    "  adc   r11, r27\n"
    "  RBA_SHR10SAT\n"
    "  RBA_Z16 " RBA_S(RBA_CB) "-" RBA_S(RBA_W) "\n"
    "  std   Z+0, r16\n"
    "  std   Z+1, r17\n"
    "  std   Z+16, r25\n"
    "  std   Z+17, r26\n"
    /* next field */
    "  adiw  r28, 4\n"
    "  ldi   r16, 2\n"
    "  add   r12, r16\n"
    "  adc   r13, r2\n"
    "  ldi   r16, 12\n"
    "  add   r14, r16\n"
    "  adc   r15, r2\n"
    "  dec   r3\n"
    "  breq  4f\n"
    "  rjmp  .Lrba_field\n"
    "4:\n"
    "  movw  r22, r8\n"
    "  movw  r24, r10\n"
    "  clr   r1\n"
    "  pop   r29\n  pop   r28\n  pop   r17\n  pop   r16\n  pop   r15\n  pop   r14\n"
    "  pop   r13\n  pop   r12\n  pop   r11\n  pop   r10\n  pop   r9\n  pop   r8\n"
    "  pop   r7\n  pop   r6\n  pop   r5\n  pop   r4\n  pop   r3\n  pop   r2\n"
    "  ret\n"
    ".size ribtc_fwd_avr, .-ribtc_fwd_avr\n"
    ".purgem RBA_MULS\n"
    ".purgem RBA_ADDSAT\n"
    ".purgem RBA_SUBSAT\n"
    ".purgem RBA_SHR10SAT\n"
    ".purgem RBA_ABS\n"
    ".purgem RBA_Z16\n"
    ".previous\n");
#else
/* The host builds ribtc_fwd_c only (control/ribtc.c). */
typedef int ribtc_fwd_avr_host_unused;
#endif
