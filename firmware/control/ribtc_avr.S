/* RIBTC adaptation kernels, AVR implementation (ATmega2560, avr-gcc ABI).
 *
 * The C functions in ribtc.c are the definition (and the host implementation); these
 * are the same computations, bit for bit, written so that the 32-bit states and the
 * product live in registers instead of the frame:
 *   rb_apply_avr    = rb_apply     (Δ = (M·G) >> sh or the coarse clamp·4, st += Δ,
 *                                   high-word clamp to ±lim)
 *   rb_apply_v_avr  = rb_apply_v   (the same on v with [lo, V_HI] and, where v changed,
 *                                   w = rb_recip_update(v, w): Newton step or the table
 *                                   reciprocal recip_w_fx)
 * Checked on the chip against the C path by firmware/bench/cycles.c ("rb_adapt_mismatch",
 * tests/firmware/test_ribtc_adapt_avr.py). Only the AVR build assembles this file.
 *
 * Register use: r0/r1 hold products (r1 cleared before returning); a private zero
 * register (r2) serves the carry chains because MUL overwrites r1.
 */

#define V_HI_B3 0x60 /* V_HI = 3·8192 = 0x6000: h ≥ V_HI ⟺ byte 3 ≥ 0x60 (signed) */

/* p = a·b, signed 16x16 -> 32 (AVR201): aH, aL, bH, bL in r16..r23, result p0..p3
 * (p0:p1 and p2:p3 even pairs), z = a zero register */
.macro MULS16 aH, aL, bH, bL, p0, p1, p2, p3, z
    muls  \aH, \bH
    movw  \p2, r0
    mul   \aL, \bL
    movw  \p0, r0
    mulsu \aH, \bL
    sbc   \p3, \z
    add   \p1, r0
    adc   \p2, r1
    adc   \p3, \z
    mulsu \bH, \aL
    sbc   \p3, \z
    add   \p1, r0
    adc   \p2, r1
    adc   \p3, \z
.endm

/* s0..s3 += Δ(p0..p3) for one shift kind (24, 16, 8, 0, or 2 = coarse:
 * clamp(p, ±2^26)·4). p0..p3 are clobbered by the coarse kind; p2, p3 must be
 * r16 or above (LDI). */
.macro ADD_DELTA kind, s0, s1, s2, s3, p0, p1, p2, p3
  .if \kind == 24
    mov   r0, \p3
    lsl   r0
    sbc   r0, r0
    add   \s0, \p3
    adc   \s1, r0
    adc   \s2, r0
    adc   \s3, r0
  .elseif \kind == 16
    mov   r0, \p3
    lsl   r0
    sbc   r0, r0
    add   \s0, \p2
    adc   \s1, \p3
    adc   \s2, r0
    adc   \s3, r0
  .elseif \kind == 8
    mov   r0, \p3
    lsl   r0
    sbc   r0, r0
    add   \s0, \p1
    adc   \s1, \p2
    adc   \s2, \p3
    adc   \s3, r0
  .elseif \kind == 0
    add   \s0, \p0
    adc   \s1, \p1
    adc   \s2, \p2
    adc   \s3, \p3
  .else
    /* p ≥ 2^26 ⟺ p3 ≥ 4; p < -2^26 ⟺ p3 < -4 (p3 = -4 is ≥ -2^26) */
    cpi   \p3, 4
    brlt  .Lcl\@
    ldi   \p3, 4
    ldi   \p2, 0
    clr   \p1
    clr   \p0
    rjmp  .Lcx\@
.Lcl\@:
    cpi   \p3, 0xFC
    brge  .Lcx\@
    ldi   \p3, 0xFC
    ldi   \p2, 0
    clr   \p1
    clr   \p0
.Lcx\@:
    lsl   \p0
    rol   \p1
    rol   \p2
    rol   \p3
    lsl   \p0
    rol   \p1
    rol   \p2
    rol   \p3
    add   \s0, \p0
    adc   \s1, \p1
    adc   \s2, \p2
    adc   \s3, \p3
  .endif
.endm

/* ---------------------------------------------------------------------------------
 * void rb_apply_avr(int32_t *st, const int16_t *grad, uint8_t n, uint8_t stride,
 *                   int16_t m, int8_t sh, int16_t lim)
 *   st r25:24, grad r23:22, n r20 (≥ 1), stride r18 (int32 elements), m r17:16,
 *   sh r14, lim r13:12.
 * Loop registers: Y st, Z grad, r20 count, r21 stride in bytes, g r23:22 then s2:s3,
 * product r18 r19 r24 r25, s0 s1 r26 r27, -lim r11:r10, zero r2.
 */
.macro APPLY_LOOP kind
.La\@:
    ld    r22, Z+
    ld    r23, Z+
    MULS16 r17, r16, r23, r22, r18, r19, r24, r25, r2
    ldd   r26, Y+0
    ldd   r27, Y+1
    ldd   r22, Y+2
    ldd   r23, Y+3
    ADD_DELTA \kind, r26, r27, r22, r23, r18, r19, r24, r25
    cp    r22, r12
    cpc   r23, r13
    brge  .Lhi\@
    cp    r22, r10
    cpc   r23, r11
    brlt  .Llo\@
.Lst\@:
    std   Y+0, r26
    std   Y+1, r27
    std   Y+2, r22
    std   Y+3, r23
    add   r28, r21
    adc   r29, r2
    dec   r20
    brne  .La\@
    rjmp  .Lapply_done
.Lhi\@:
    movw  r22, r12
    clr   r26
    clr   r27
    rjmp  .Lst\@
.Llo\@:
    movw  r22, r10
    clr   r26
    clr   r27
    rjmp  .Lst\@
.endm

    .section .text.rb_apply_avr,"ax",@progbits
    .global rb_apply_avr
    .type rb_apply_avr, @function
rb_apply_avr:
    push  r2
    push  r10
    push  r11
    push  r28
    push  r29
    clr   r2
    movw  r28, r24
    movw  r30, r22
    mov   r21, r18
    lsl   r21
    lsl   r21
    clr   r10
    clr   r11
    sub   r10, r12
    sbc   r11, r13       /* -lim */
    mov   r24, r14
    cpi   r24, 24
    brne  1f
    rjmp  .Lapply24
1:  cpi   r24, 16
    brne  2f
    rjmp  .Lapply16
2:  cpi   r24, 8
    brne  3f
    rjmp  .Lapply8
3:  cpi   r24, 0
    brne  4f
    rjmp  .Lapply0
4:  rjmp  .Lapplyc
.Lapply24:
    APPLY_LOOP 24
.Lapply16:
    APPLY_LOOP 16
.Lapply8:
    APPLY_LOOP 8
.Lapply0:
    APPLY_LOOP 0
.Lapplyc:
    APPLY_LOOP 2
.Lapply_done:
    clr   r1
    pop   r29
    pop   r28
    pop   r11
    pop   r10
    pop   r2
    ret
    .size rb_apply_avr, .-rb_apply_avr

/* ---------------------------------------------------------------------------------
 * void rb_apply_v_avr(int32_t *v, int16_t *w, const int16_t *grad, int16_t m,
 *                     int8_t sh, int16_t lo)
 *   v r25:24, w r23:22, grad r21:20, m r19:18, sh r16, lo r15:14; NI·NF = 16 elements.
 * Loop registers: Y v, X w, Z grad, r3 count, m copy r7:r6, old v r8..r11,
 * new v (s) r20..r23, product r24 r25 r16 r17, zero r2.
 */
.macro APPLY_V_LOOP kind
.Lv\@:
    movw  r18, r6
    ld    r22, Z+
    ld    r23, Z+
    MULS16 r19, r18, r23, r22, r24, r25, r16, r17, r2
    ldd   r20, Y+0
    ldd   r21, Y+1
    ldd   r22, Y+2
    ldd   r23, Y+3
    movw  r8, r20
    movw  r10, r22
    ADD_DELTA \kind, r20, r21, r22, r23, r24, r25, r16, r17
    cpi   r23, V_HI_B3
    brge  .Lvhi\@
    cp    r22, r14
    cpc   r23, r15
    brlt  .Lvlo\@
.Lvcmp\@:
    cp    r20, r8
    cpc   r21, r9
    cpc   r22, r10
    cpc   r23, r11
    breq  .Lvskip\@
    std   Y+0, r20
    std   Y+1, r21
    std   Y+2, r22
    std   Y+3, r23
    ld    r18, X+
    ld    r19, X+
    rcall rb_recip_update_core
    st    -X, r25
    st    -X, r24
    adiw  r26, 2
    rjmp  .Lvnext\@
.Lvhi\@:
    ldi   r23, V_HI_B3
    ldi   r22, 0
    ldi   r21, 0
    ldi   r20, 0
    rjmp  .Lvcmp\@
.Lvlo\@:
    movw  r22, r14
    ldi   r21, 0
    ldi   r20, 0
    rjmp  .Lvcmp\@
.Lvskip\@:
    adiw  r26, 2
.Lvnext\@:
    adiw  r28, 4
    dec   r3
    breq  .Lvend\@
    rjmp  .Lv\@
.Lvend\@:
    rjmp  .Lapply_v_done
.endm

    .section .text.rb_apply_v_avr,"ax",@progbits
    .global rb_apply_v_avr
    .type rb_apply_v_avr, @function
rb_apply_v_avr:
    push  r2
    push  r3
    push  r4
    push  r5
    push  r6
    push  r7
    push  r8
    push  r9
    push  r10
    push  r11
    push  r12
    push  r13
    push  r16
    push  r17
    push  r28
    push  r29
    clr   r2
    movw  r28, r24
    movw  r26, r22
    movw  r30, r20
    movw  r6, r18
    ldi   r17, 16
    mov   r3, r17
    cpi   r16, 24
    brne  1f
    rjmp  .Lapv24
1:  cpi   r16, 16
    brne  2f
    rjmp  .Lapv16
2:  cpi   r16, 8
    brne  3f
    rjmp  .Lapv8
3:  cpi   r16, 0
    brne  4f
    rjmp  .Lapv0
4:  rjmp  .Lapvc
.Lapv24:
    APPLY_V_LOOP 24
.Lapv16:
    APPLY_V_LOOP 16
.Lapv8:
    APPLY_V_LOOP 8
.Lapv0:
    APPLY_V_LOOP 0
.Lapvc:
    APPLY_V_LOOP 2
.Lapply_v_done:
    clr   r1
    pop   r29
    pop   r28
    pop   r17
    pop   r16
    pop   r13
    pop   r12
    pop   r11
    pop   r10
    pop   r9
    pop   r8
    pop   r7
    pop   r6
    pop   r5
    pop   r4
    pop   r3
    pop   r2
    ret
    .size rb_apply_v_avr, .-rb_apply_v_avr

/* rb_recip_update(v = r23..r20, w = r19:r18) -> r25:r24 (local, rcall).
 * vw = hi16(v)·w + ((unsigned)(w ·su lo16(v)) >> 16); e = 2^23 - vw; e14 = bits 8..23
 * of e (int16). 16320 ≤ e14 ≤ 16448: sat16((w·e14 + 2^13) >> 14), else recip_w_fx(v).
 * Clobbers r0 r1 r4 r5 r8..r13 r16..r19 r24 r25; keeps r20..r23, X, Y, Z, r2 (0), r3. */
    .section .text.rb_apply_v_avr,"ax",@progbits
rb_recip_update_core:
    movw  r12, r18                           /* w */
    MULS16 r23, r22, r19, r18, r16, r17, r24, r25, r2   /* A = hi16(v)·w */
    /* B = w (signed) · lo16(v) (unsigned): bytes 1..3 in r8, r4, r5 */
    mulsu r19, r21
    movw  r4, r0
    mul   r18, r20
    mov   r8, r1
    mulsu r19, r20
    sbc   r5, r2
    add   r8, r0
    adc   r4, r1
    adc   r5, r2
    mul   r18, r21
    add   r8, r0
    adc   r4, r1
    adc   r5, r2
    /* vw = A + (B >> 16, zero-extended) */
    add   r16, r4
    adc   r17, r5
    adc   r24, r2
    adc   r25, r2
    /* e = 0x00800000 - vw: e1 -> r19, e2 -> r16 */
    ldi   r18, 0
    sub   r18, r16
    ldi   r19, 0
    sbc   r19, r17
    ldi   r16, 0x80
    sbc   r16, r24
    /* e14 = r16:r19; table unless 16320 (0x3FC0) ≤ e14 ≤ 16448 (0x4040) */
    cpi   r19, 0xC0
    ldi   r17, 0x3F
    cpc   r16, r17
    brlt  .Lrtable
    cpi   r19, 0x41
    ldi   r17, 0x40
    cpc   r16, r17
    brge  .Lrtable
    /* Newton: x = w·e14 (signed) + 2^13; sat16(x >> 14) */
    mov   r18, r19
    mov   r19, r16                           /* e14 = r19:r18 */
    movw  r16, r12                           /* w = r17:r16 */
    MULS16 r17, r16, r19, r18, r8, r9, r10, r11, r2
    ldi   r18, 0x20
    add   r9, r18
    adc   r10, r2
    adc   r11, r2
    cp    r10, r2
    ldi   r18, 0x20
    cpc   r11, r18
    brge  .Lrpos                             /* hi ≥ 8192 */
    cp    r10, r2
    ldi   r18, 0xE0
    cpc   r11, r18
    brlt  .Lrneg                             /* hi < -8192 */
    lsl   r9
    rol   r10
    rol   r11
    lsl   r9
    rol   r10
    rol   r11
    movw  r24, r10
    ret
.Lrpos:
    ldi   r24, 0xFF
    ldi   r25, 0x7F
    ret
.Lrneg:
    ldi   r24, 0
    ldi   r25, 0x80
    ret
.Lrtable:
    /* recip_w_fx(v): normalise v to m16 (top bit set) with shift s, 1 ≤ s ≤ 8 */
    movw  r4, r30                            /* Z is the caller's gradient pointer */
    tst   r23
    brne  .Lrnorm
    mov   r17, r22
    mov   r16, r21
    ldi   r24, 8
    rjmp  .Lrhave
.Lrnorm:
    mov   r17, r23
    mov   r16, r22
    mov   r25, r21
    ldi   r24, 0
.Lrnl:
    sbrc  r17, 7
    rjmp  .Lrhave
    lsl   r25
    rol   r16
    rol   r17
    inc   r24
    rjmp  .Lrnl
.Lrhave:
    /* f = m & 0x7F, i = (m >> 7) & 0xFF; Z = fx_recip_tab + 2i */
    mov   r18, r16
    andi  r18, 0x7F
    lsl   r16
    rol   r17
    ldi   r30, lo8(fx_recip_tab)
    ldi   r31, hi8(fx_recip_tab)
    add   r30, r17
    adc   r31, r2
    add   r30, r17
    adc   r31, r2
    lpm   r8, Z+
    lpm   r9, Z+
    lpm   r10, Z+
    lpm   r11, Z
    /* rr = lo - ((uint16)((lo - hi)·f + 64) >> 7) */
    movw  r12, r8
    sub   r12, r10
    sbc   r13, r11
    mul   r12, r18
    movw  r10, r0
    mul   r13, r18
    add   r11, r0
    ldi   r19, 64
    add   r10, r19
    adc   r11, r2
    lsl   r10
    rol   r11
    ldi   r19, 0
    rol   r19                                /* t >> 7 = r19:r11 */
    sub   r8, r11
    sbc   r9, r19
    movw  r16, r8                            /* rr */
    ldi   r19, 9
    sub   r19, r24                           /* k = 9 - s */
    sbrs  r17, 7
    rjmp  .Lrshl
    ldi   r16, 0
    ldi   r17, 0x80                          /* rr ≥ 32768: rr = 32768, k = 8 - s */
    dec   r19
    rjmp  .Lrk
.Lrshl:
    lsl   r16
    rol   r17
.Lrk:
    tst   r19
    breq  .Lrmin                             /* k = 0: min(rr, 32767) */
    dec   r19
.Lrsr:
    breq  .Lrround                           /* h = rr >> (k - 1) */
    lsr   r17
    ror   r16
    dec   r19
    rjmp  .Lrsr
.Lrround:
    lsr   r17
    ror   r16
    adc   r16, r2
    adc   r17, r2                            /* (h >> 1) + (h & 1) */
.Lrmin:
    sbrs  r17, 7
    rjmp  .Lrret
    ldi   r16, 0xFF
    ldi   r17, 0x7F
.Lrret:
    movw  r24, r16
    movw  r30, r4
    ret

/* ---------------------------------------------------------------------------------
 * Gradients (rb_grad_m / rb_grad_v bit for bit):
 *   uint32_t rb_grad_m_avr(const int16_t *c_a, const int16_t *c_d, const int16_t *w,
 *                          int16_t *gm)   gm[j] = sat((sat((a·d) >> 11)·w) >> 10)
 *   uint32_t rb_grad_v_avr(...same..., int16_t *gv)
 *                          gv[j] = sat((sat((sat((a·d) >> 11)·d) >> 12)·w) >> 10)
 * with a = c_a[j mod 8], d = c_d[j]; returns Σ (g·g) >> 8. Field-major here (k outer,
 * both inputs i inside, a loaded once), the same elements and the same sum.
 * Registers: Y c_d[k], Z w[k] (displacement 16 for i = 1), X c_a then the output
 * (pointers kept in r5:r4 and r7:r6), count r3, sum r11..r8, products r20..r23 and
 * r12..r15, a r17:r16, zero r2.
 */

/* h:m:l >>= cnt (arithmetic), then m:l = sat16(h:m:l) */
.macro SAT_SHR h, m, l, cnt
  .rept \cnt
    asr   \h
    ror   \m
    ror   \l
  .endr
    mov   r0, \m
    lsl   r0
    sbc   r0, r0
    cp    r0, \h
    breq  .Lsok\@
    mov   r0, \h
    lsl   r0
    sbc   r0, r0              /* 0xFF when negative */
    mov   \l, r0
    com   \l
    mov   \m, \l
    bst   r0, 7
    bld   \m, 7               /* 0x8000 or 0x7FFF */
.Lsok\@:
.endm

.macro GRAD_ELEM off, isv
    ldd   r18, Y+\off
    ldd   r19, Y+\off+1                                  /* d */
    MULS16 r17, r16, r19, r18, r20, r21, r22, r23, r2   /* a·d */
    SAT_SHR r23, r22, r21, 3                             /* pp = r22:r21 */
  .if \isv
    MULS16 r22, r21, r19, r18, r12, r13, r14, r15, r2   /* pp·d */
    SAT_SHR r15, r14, r13, 4
    mov   r21, r13
    mov   r22, r14                                       /* t = r22:r21 */
  .endif
    ldd   r18, Z+\off
    ldd   r19, Z+\off+1                                  /* w */
    MULS16 r22, r21, r19, r18, r12, r13, r14, r15, r2
    SAT_SHR r15, r14, r13, 2                             /* g = r14:r13 */
    mov   r18, r13
    mov   r19, r14
    st    X+, r18
    st    X+, r19
    MULS16 r19, r18, r19, r18, r20, r21, r22, r23, r2   /* g·g ≥ 0 */
    add   r8, r21
    adc   r9, r22
    adc   r10, r23
    adc   r11, r2
.endm

.macro GRAD_FN name, isv
    .section .text.\name,"ax",@progbits
    .global \name
    .type \name, @function
\name:
    push  r2
    push  r3
    push  r4
    push  r5
    push  r6
    push  r7
    push  r8
    push  r9
    push  r10
    push  r11
    push  r12
    push  r13
    push  r14
    push  r15
    push  r16
    push  r17
    push  r28
    push  r29
    clr   r2
    movw  r4, r24
    movw  r28, r22
    movw  r30, r20
    movw  r6, r18
    clr   r8
    clr   r9
    movw  r10, r8
    ldi   r16, 8
    mov   r3, r16
.Lgk\@:
    movw  r26, r4
    ld    r16, X+
    ld    r17, X+
    movw  r4, r26
    movw  r26, r6
    GRAD_ELEM 0, \isv
    adiw  r26, 14
    GRAD_ELEM 16, \isv
    sbiw  r26, 16
    movw  r6, r26
    adiw  r28, 2
    adiw  r30, 2
    dec   r3
    breq  .Lgend\@
    rjmp  .Lgk\@
.Lgend\@:
    movw  r22, r8
    movw  r24, r10
    clr   r1
    pop   r29
    pop   r28
    pop   r17
    pop   r16
    pop   r15
    pop   r14
    pop   r13
    pop   r12
    pop   r11
    pop   r10
    pop   r9
    pop   r8
    pop   r7
    pop   r6
    pop   r5
    pop   r4
    pop   r3
    pop   r2
    ret
    .size \name, .-\name
.endm

GRAD_FN rb_grad_m_avr, 0
GRAD_FN rb_grad_v_avr, 1

/* ---------------------------------------------------------------------------------
 * uint32_t rb_grad_h_avr(const int16_t *c_b, const int32_t *q, const int16_t *gm,
 *                        int16_t *gh)          (rb_grad_h bit for bit)
 *   gh[i·8 + k] = sat16(hi16(b_k · hi16(q[k][1 + i])) - gm[i·8 + k]); returns
 *   Σ (g·g) >> 8. Field-major (k outer, i = 0, 1 inside, b loaded once).
 * Registers: Z q[k] (12-byte rows: hi16(q[k][1]) at +6, hi16(q[k][2]) at +10), Y gm[k]
 * (displacement 16 for i = 1), X c_b then the output (kept in r5:r4 and r7:r6), count
 * r3, sum r11..r8, products r20..r23 and r12..r15, b r17:r16, zero r2.
 */
.macro GRAD_H_ELEM offq, offg
    ldd   r18, Z+\offq
    ldd   r19, Z+\offq+1                                 /* hi16(q) */
    MULS16 r17, r16, r19, r18, r20, r21, r22, r23, r2   /* b·q, high word r23:r22 */
    ldd   r18, Y+\offg
    ldd   r19, Y+\offg+1                                 /* gm */
    sub   r22, r18
    sbc   r23, r19
    brvc  .Lhok\@
    sbrc  r23, 7              /* overflow: the wrapped sign is the opposite of the true one */
    rjmp  .Lhmax\@
    ldi   r22, 0x00
    ldi   r23, 0x80
    rjmp  .Lhok\@
.Lhmax\@:
    ldi   r22, 0xFF
    ldi   r23, 0x7F
.Lhok\@:
    st    X+, r22
    st    X+, r23
    MULS16 r23, r22, r23, r22, r12, r13, r14, r15, r2   /* g·g ≥ 0 */
    add   r8, r13
    adc   r9, r14
    adc   r10, r15
    adc   r11, r2
.endm

    .section .text.rb_grad_h_avr,"ax",@progbits
    .global rb_grad_h_avr
    .type rb_grad_h_avr, @function
rb_grad_h_avr:
    push  r2
    push  r3
    push  r4
    push  r5
    push  r6
    push  r7
    push  r8
    push  r9
    push  r10
    push  r11
    push  r12
    push  r13
    push  r14
    push  r15
    push  r16
    push  r17
    push  r28
    push  r29
    clr   r2
    movw  r4, r24
    movw  r30, r22
    movw  r28, r20
    movw  r6, r18
    clr   r8
    clr   r9
    movw  r10, r8
    ldi   r16, 8
    mov   r3, r16
.Lhk:
    movw  r26, r4
    ld    r16, X+
    ld    r17, X+
    movw  r4, r26
    movw  r26, r6
    GRAD_H_ELEM 6, 0
    adiw  r26, 14
    GRAD_H_ELEM 10, 16
    sbiw  r26, 16
    movw  r6, r26
    adiw  r28, 2
    adiw  r30, 12
    dec   r3
    breq  .Lhend
    rjmp  .Lhk
.Lhend:
    movw  r22, r8
    movw  r24, r10
    clr   r1
    pop   r29
    pop   r28
    pop   r17
    pop   r16
    pop   r15
    pop   r14
    pop   r13
    pop   r12
    pop   r11
    pop   r10
    pop   r9
    pop   r8
    pop   r7
    pop   r6
    pop   r5
    pop   r4
    pop   r3
    pop   r2
    ret
    .size rb_grad_h_avr, .-rb_grad_h_avr
