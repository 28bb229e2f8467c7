/* Cycle bench for the control laws, run under simavr (bench/firmware_cycles.py).
 *
 * Each law's ctl_step runs over the same input sequence: a decaying lean oscillation
 * with seeded noise, then a block of large errors that drive every saturation. Timer1
 * runs at prescaler 8 (one count = 8 CPU cycles, so a step may take up to 524 k
 * cycles before the 16-bit counter wraps; resolution 8 cycles). Results leave through simavr's
 * console register, one line per step: "<name> <cycles>", then "end".
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <stdint.h>
#include <string.h>

#include "control/controller.h"
#include "control/fx.h"
#include "control/laws.h"
#include "runtime/actuation.h"
#include "runtime/convert.h"
#include "runtime/estimator.h"
#include <avr/avr_mcu_section.h> /* simavr, via -idirafter */

AVR_MCU(F_CPU, "atmega2560");
AVR_MCU_SIMAVR_CONSOLE(&GPIOR0);

#define STEPS 600u

static void put_c(char ch) { GPIOR0 = (uint8_t)ch; }
static void put_s(const char *s) { while (*s) put_c(*s++); }
static void put_u(uint16_t v)
{
    char b[6];
    uint8_t n = 0;
    do { b[n++] = (char)('0' + v % 10u); v /= 10u; } while (v);
    while (n) put_c(b[--n]);
}

static uint32_t lcg = 12345u; /* fixed seed: the bench is deterministic */
static float noise(float amp)
{
    lcg = lcg * 1664525u + 1013904223u;
    return amp * ((float)(int16_t)(lcg >> 16) * (1.0f / 32768.0f));
}

static void input(uint16_t n, ctl_meas_t *m)
{
    /* n < 450: θ = A·e^{−t/τ}·sin(ωt) (A 0.1 rad ≈ 5.7°, ω 12 rad/s, τ 0.3 s) + noise;
     * then alternating extremes: ±0.6 rad, ±6 rad/s (beyond every input format). */
    if (n < 450u) {
        float t = (float)n * CTL_DT_S * 2.0f; /* 0..1.35 s */
        float a = 0.1f * (1.0f - t / 1.5f);   /* linear stand-in for the decay */
        float w = 12.0f;
        float s = t * w;
        /* sin/cos by a short series on a wrapped argument: no libm call in the loop */
        while (s > 3.14159265f) s -= 6.2831853f;
        float s2 = s * s;
        float sn = s * (1.0f - s2 / 6.0f * (1.0f - s2 / 20.0f * (1.0f - s2 / 42.0f)));
        float cs = 1.0f - s2 / 2.0f * (1.0f - s2 / 12.0f * (1.0f - s2 / 30.0f));
        m->theta = a * sn + noise(0.002f);
        m->theta_dot = a * w * cs + noise(0.05f);
        m->theta_ref = 0.0f;
    } else {
        int8_t sg = (n & 1u) ? 1 : -1;
        m->theta = (float)sg * (n & 2u ? 0.6f : 0.05f);
        m->theta_dot = (float)sg * (n & 4u ? 6.0f : -0.5f);
        m->theta_ref = (n & 8u) ? 0.02f : 0.0f;
    }
}

static ctl_t ctl;
static volatile float sink; /* keeps the result alive */

#ifdef RB_PROFILE
/* Timer1 stamps left by ribtc.c between the phases of a step (-DRB_PROFILE build). */
extern volatile uint16_t rb_prof[8];
#endif

/* Adaptation slot of a pending mask: q m v r, n (none), and for amortise 3 the first
 * halves v r (gradients) and the second halves V R (the update) of the split slots. */
#define RB_SLOTS 7
static const char slot_name[RB_SLOTS] = {'q', 'm', 'v', 'r', 'n', 'V', 'R'};
static uint8_t rb_slot(uint8_t pend)
{
    if (pend & 0x20u) return pend & 4u ? 5 : 6;
    return (uint8_t)(pend & 1u ? 0 : pend & 2u ? 1 : pend & 4u ? 2 : pend & 8u ? 3 : 4);
}

static void run(const char *name, ctl_id_t id, int8_t set_index, float set_value,
                int8_t set_index2, float set_value2)
{
    ctl_init(&ctl, id);
    if (set_index >= 0) ctl_set_param(&ctl, (uint8_t)set_index, set_value);
    if (set_index2 >= 0) ctl_set_param(&ctl, (uint8_t)set_index2, set_value2);
    lcg = 12345u;
#ifdef RB_PROFILE
    /* per adaptation slot (the pending mask's lowest bit: q, m, v, r) */
    uint16_t pmax[RB_SLOTS][7] = {{0}};
#endif
    for (uint16_t n = 0; n < STEPS; ++n) {
        ctl_meas_t m;
        input(n, &m);
#ifdef RB_PROFILE
        for (uint8_t i = 0; i < 8; ++i) rb_prof[i] = 0;
#endif
        /* the output phase (the command's latency in the image), then the adaptation
         * phase the runtime runs after the ACTUATOR frame is queued */
        uint16_t t0 = TCNT1;
        float tau = ctl_step(&ctl, &m);
        uint16_t t1 = TCNT1;
#ifdef RB_PROFILE
        uint8_t slot = rb_slot(ctl.u.ribtc.pending);
#endif
        ctl_adapt(&ctl);
        uint16_t t2 = TCNT1;
        sink = tau;
        put_s(name); /* the whole law: step + adapt (counts of 8 cycles) */
        put_c(' ');
        put_u((uint16_t)(t2 - t0));
        put_c('\r');
        put_s(name);
        put_s("_out ");
        put_u((uint16_t)(t1 - t0));
        put_c('\r');
        if (id == CTL_RIBTC) {
            put_s(name);
            put_s("_adapt ");
            put_u((uint16_t)(t2 - t1));
            put_c('\r');
        }
#ifdef RB_PROFILE
        /* stamps were zeroed before the step: a phase the step skipped counts nothing;
         * 3 -> 4 spans the return from ctl_step to the ctl_adapt call (not the law's) */
        if (id == CTL_RIBTC)
            for (uint8_t i = 0; i < 7; ++i) {
                if (i == 3) continue;
                uint16_t dt = (uint16_t)(rb_prof[i + 1] - rb_prof[i]);
                if (rb_prof[i] && rb_prof[i + 1] && dt > pmax[slot][i]) pmax[slot][i] = dt;
            }
#endif
    }
#ifdef RB_PROFILE
    /* "<run>_phase<i>" over all slots, "<run>_<slot>_phase<i>" per slot (q m v r,
     * "none" when the mask had no bit) */
    if (id == CTL_RIBTC)
        for (uint8_t i = 0; i < 7; ++i) {
            uint16_t all = 0;
            for (uint8_t s = 0; s < RB_SLOTS; ++s) {
                if (s >= 5 && ctl.u.ribtc.amortise != 3u) continue;
                if (pmax[s][i] > all) all = pmax[s][i];
                put_s(name);
                put_c('_');
                put_c(slot_name[s]);
                put_s("_phase");
                put_c((char)('0' + i));
                put_c(' ');
                put_u(pmax[s][i]);
                put_c('\r');
            }
            put_s(name);
            put_s("_phase");
            put_c((char)('0' + i));
            put_c(' ');
            put_u(all);
            put_c('\r');
        }
#endif
}

/* The per-period work outside the law, as rt_step does it while armed: raw counts
 * to SI, the measurement stage, then the duty map, drive loop and quantisation. The
 * raw counts follow the same input sequence; the flywheel encoder and the drive
 * encoder move by a varying amount each step so every branch of the filters runs. */
static est_t est;
static act_t act;
static volatile int16_t isink;

static void run_overhead(void)
{
    est_init(&est);
    actuation_init(&act);
    ctl_init(&ctl, CTL_PID);
    lcg = 12345u;
    uint16_t fly = 65000u;
    int32_t enc = -5;
    for (uint16_t n = 0; n < STEPS; ++n) {
        ctl_meas_t m;
        input(n, &m);
        int16_t incl = (int16_t)(m.theta * (32768.0f / RT_PI));
        int16_t gyro = (int16_t)(m.theta_dot * (1.0f / RT_GYRO_RADS_PER_LSB));
        fly = (uint16_t)(fly + (uint16_t)(n & 31u) * 7u);
        enc += (int32_t)(n & 7u) - 3;
        float tau = m.theta * 100.0f;
        uint16_t t0 = TCNT1;
        est_out_t e = est_step_raw(&est, incl, gyro, fly, 0.0f);
        uint16_t tm = TCNT1;
        act_result_t a =
            actuation_step(&act, &ctl, tau, e.wheel_speed_q16, enc, n > 300u ? 0.5f : 0.0f);
        uint16_t t1 = TCNT1;
        isink = (int16_t)(a.duty_lean + a.duty_drive);
        sink = e.meas.theta + e.meas.theta_dot + e.meas.theta_ref;
        put_s("overhead_est_act ");
        put_u((uint16_t)(t1 - t0));
        put_c('\r');
        put_s("overhead_est ");
        put_u((uint16_t)(tm - t0));
        put_c('\r');
    }
}


/* ---- RIBTC adaptation: AVR kernels (ribtc_avr.S) against the C path ------------------
 * ribtc_adapt (asm update loops) and ribtc_adapt_c (the C definition) from the same
 * state must leave the same bytes: over the bench's input sequence in every mode and
 * set (each period's pending slot, the network as it learns), then over seeded random
 * networks and forward-pass leftovers (any slot mask, rate and saturation). */
#include <string.h>

static ctl_t rb_chk_a, rb_chk_b;

static uint16_t rb_chk_pair(void)
{
    rb_chk_b = rb_chk_a;
    ribtc_adapt(&rb_chk_a.u.ribtc);
    ribtc_adapt_c(&rb_chk_b.u.ribtc);
    return memcmp(&rb_chk_a, &rb_chk_b, sizeof rb_chk_a) != 0;
}

static uint32_t rb_rnd_s = 4242u;
static uint16_t rb_rnd(void)
{
    rb_rnd_s = rb_rnd_s * 1664525u + 1013904223u;
    return (uint16_t)(rb_rnd_s >> 16);
}
/* uniform in [lo, hi] (int32, hi - lo < 2^31) */
static int32_t rb_rnd_in(int32_t lo, int32_t hi)
{
    uint32_t span = (uint32_t)(hi - lo) + 1u;
    uint32_t r = ((uint32_t)rb_rnd() << 16) | rb_rnd();
    return lo + (int32_t)(span ? r % span : r);
}

static uint16_t check_rb_adapt_asm(void)
{
    uint16_t bad = 0;
    /* 1. the bench's sequence: default (6-slot), simulation set, every period, 3-slot,
     * 4-slot */
    static const int8_t cfg[5][2] = {{-1, 0}, {8, 0}, {10, 0}, {10, 1}, {10, 2}};
    for (uint8_t c = 0; c < 5; ++c) {
        ctl_init(&rb_chk_a, CTL_RIBTC);
        if (cfg[c][0] >= 0) ctl_set_param(&rb_chk_a, (uint8_t)cfg[c][0], (float)cfg[c][1]);
        lcg = 12345u;
        for (uint16_t n = 0; n < STEPS; ++n) {
            ctl_meas_t m;
            input(n, &m);
            (void)ctl_step(&rb_chk_a, &m);
            bad += rb_chk_pair();
        }
    }
    /* 2. random states: parameters anywhere in their ranges (w = 1/v as the state
     * keeps it), any forward-pass leftovers, any mask, e2 and learning rates over
     * decades (every shift kind, the coarse clamp, the clamps of the ranges) */
    for (uint16_t t = 0; t < 1600u; ++t) {
        ctl_init(&rb_chk_a, CTL_RIBTC);
        ctl_ribtc_t *p = &rb_chk_a.u.ribtc;
        p->amortise = (uint8_t)(rb_rnd() % 3u);
        if (rb_rnd() & 1u) p->v_floor = 0.02f + (float)(rb_rnd() & 1023u) * (0.98f / 1024.0f);
        for (uint8_t i = 0; i < 4; ++i) p->mu[i] = (float)(1u << (rb_rnd() % 17u)) * 0.01f;
        p->eps = (float)(1u << (rb_rnd() % 12u)) * 0.01f;
        int32_t vlo = (int32_t)(p->v_floor * 8192.0f + 1.0f) << 16;
        for (uint8_t k = 0; k < CTL_RB_NF; ++k)
            for (uint8_t j = 0; j < 3; ++j)
                p->q[k][j] = rb_rnd_in(-(28l * 1024) << 16, (28l * 1024) << 16);
        for (uint8_t j = 0; j < CTL_RB_NI * CTL_RB_NF; ++j) {
            int32_t *m = &p->m[0][0], *v = &p->v[0][0], *r = &p->r[0][0];
            m[j] = rb_rnd_in(-(3l * 8192) << 16, (3l * 8192) << 16);
            /* v near the floor or the ceiling in a third of the cases */
            uint16_t sel = rb_rnd() % 3u;
            v[j] = sel == 0 ? vlo + (int32_t)rb_rnd() : sel == 1 ? (3l * 8192 << 16) - (int32_t)rb_rnd()
                                                              : rb_rnd_in(vlo, 3l * 8192 << 16);
            r[j] = rb_rnd_in(-(int32_t)26214 << 16, (int32_t)26214 << 16);
            (&p->w[0][0])[j] = ribtc_recip_w(v[j]);
            p->c_d[j] = (int16_t)rb_rnd();
            p->c_bx[j] = (int16_t)rb_rnd();
        }
        for (uint8_t k = 0; k < CTL_RB_NF; ++k) {
            p->c_b[k] = (int16_t)(rb_rnd() & 0x7FFFu);
            p->c_a[k] = (int16_t)rb_rnd();
        }
        /* scale of the gradients: small leftovers too, not only full-range ones */
        uint8_t sh = (uint8_t)(rb_rnd() % 12u);
        for (uint8_t j = 0; j < CTL_RB_NI * CTL_RB_NF; ++j) p->c_d[j] >>= sh;
        for (uint8_t k = 0; k < CTL_RB_NF; ++k) p->c_a[k] >>= (sh >> 1);
        int16_t e = (int16_t)rb_rnd();
        p->c_e2 = (float)e * (float)(1ul << (rb_rnd() % 12u)) * (1.0f / 65536.0f);
        p->c_yp = (int16_t)((int16_t)rb_rnd() >> (rb_rnd() % 12u));
        p->pending = (uint8_t)(1u + rb_rnd() % 15u);
        if (t >= 1000u) {
            /* amortise 3: a split slot's first or second half, with any stored first
             * half (rate of every shift kind, |M| < 2^13 unshifted as rb_rate makes it) */
            static const uint8_t half[4] = {0x14, 0x24, 0x18, 0x28};
            static const int8_t shk[5] = {24, 16, 8, 0, -2};
            p->amortise = 3;
            p->pending = half[rb_rnd() & 3u];
            p->s_ok = (uint8_t)((rb_rnd() % 3u) << 2);
            for (uint8_t j = 0; j < CTL_RB_NI * CTL_RB_NF; ++j)
                p->s_g[j] = (int16_t)((int16_t)rb_rnd() >> sh);
            p->s_rsh = shk[rb_rnd() % 5u];
            p->s_rm = (int16_t)rb_rnd();
            if (p->s_rsh == 0) p->s_rm = (int16_t)(p->s_rm >> 3);
            p->s_n = ((uint32_t)rb_rnd() << 16 | rb_rnd()) >> (rb_rnd() % 24u);
            p->s_e2 = p->c_e2;
            p->s_yp = p->c_yp;
        }
        bad += rb_chk_pair();
    }
    return bad;
}

/* ---- RIBTC on replayed real-image measurements (replay_balance.h) ------------------
 * The bench's synthetic sequence against what the law sees in a balance run: the
 * adaptation's cost depends on e2 (rate shift kind) and on the network state (v, w).
 * Rows "ribtc_replay", "_out", "_adapt" as run() prints them, plus "_adapt_<slot>"
 * (q m v r) so the worst case of each slot is visible without the profile build. */
#include "replay_balance.h"

static void run_replay(const char *name, float amortise)
{
    ctl_init(&ctl, CTL_RIBTC);
    ctl_set_param(&ctl, 10, amortise);
    for (uint16_t n = 0; n < RB_REPLAY_N; ++n) {
        ctl_meas_t m;
        m.theta = (float)(int16_t)pgm_read_word(&rb_replay[n][0]) * (1.0f / 524288.0f);
        m.theta_dot = (float)(int16_t)pgm_read_word(&rb_replay[n][1]) * (1.0f / 131072.0f);
        m.theta_ref = 0.0f;
        uint16_t t0 = TCNT1;
        float tau = ctl_step(&ctl, &m);
        uint16_t t1 = TCNT1;
        uint8_t pend = ctl.u.ribtc.pending;
        ctl_adapt(&ctl);
        uint16_t t2 = TCNT1;
        sink = tau;
        uint8_t slot = rb_slot(pend);
        put_s(name);
        put_c(' ');
        put_u((uint16_t)(t2 - t0));
        put_c('\r');
        put_s(name);
        put_s("_out ");
        put_u((uint16_t)(t1 - t0));
        put_c('\r');
        put_s(name);
        put_s("_adapt ");
        put_u((uint16_t)(t2 - t1));
        put_c('\r');
        put_s(name);
        put_s("_adapt_");
        put_c(slot_name[slot]);
        put_c(' ');
        put_u((uint16_t)(t2 - t1));
        put_c('\r');
    }
}

int main(void)
{
    TCCR1A = 0;
    TCCR1B = _BV(CS11); /* prescaler 8: 8 cycles per count, steps up to 524 k cycles */
    {
        uint16_t t0 = TCNT1;
        uint16_t t1 = TCNT1;
        put_s("overhead ");
        put_u((uint16_t)(t1 - t0)); /* counts of 8 cycles */
        put_c('\r');
    }
    {
        /* The inline-asm fx_mul against the plain C product on the chip itself:
         * edge values and 20 000 seeded random pairs; the count must be 0. */
        static const int16_t edge[] = {0, 1, -1, 2, -2, 127, 128, -128, -129, 255, 256,
                                       -256, 32767, -32767, -32768, 12345, -12345};
        uint16_t bad = 0;
        for (uint8_t i = 0; i < sizeof edge / sizeof edge[0]; ++i)
            for (uint8_t j = 0; j < sizeof edge / sizeof edge[0]; ++j)
                bad += fx_mul(edge[i], edge[j]) != fx_mul_c(edge[i], edge[j]);
        uint32_t s = 777u;
        for (uint16_t n = 0; n < 20000u; ++n) {
            s = s * 1664525u + 1013904223u;
            int16_t a = (int16_t)(s >> 16), b = (int16_t)s;
            bad += fx_mul(a, b) != fx_mul_c(a, b);
            /* RIBTC's unsigned inline product, same pairs read unsigned */
            bad += fx_umul_hw((uint16_t)a, (uint16_t)b) != fx_umul((uint16_t)a, (uint16_t)b);
        }
        for (uint8_t i = 0; i < sizeof edge / sizeof edge[0]; ++i)
            for (uint8_t j = 0; j < sizeof edge / sizeof edge[0]; ++j)
                bad += fx_umul_hw((uint16_t)edge[i], (uint16_t)edge[j]) !=
                       fx_umul((uint16_t)edge[i], (uint16_t)edge[j]);
        put_s("fx_mul_mismatch ");
        put_u(bad);
        put_c('\r');
    }
    {
        /* RIBTC's specialised 1/v (byte products in place of variable shifts) against
         * the generic pseudo-float path on the chip, where int is 16 bits: the same
         * sweep as the host test (every normalising shift, both branches). */
        uint16_t bad = 0;
        for (int32_t v = (int32_t)(0.02 * 536870912.0); v <= 3L * 536870912L; v += 199999)
            bad += ribtc_recip_w(v) != ribtc_recip_w_ref(v);
        for (uint8_t s = 23; s <= 30; ++s)
            for (int32_t v = (1L << s) - (s > 23 ? 40 : 0); v <= (1L << s) + 40; ++v)
                bad += ribtc_recip_w(v) != ribtc_recip_w_ref(v);
        /* and v_floor's high-word floor from the float's bits against its soft-float
         * reference: strided floats of [2^-14, 4) plus each binade's edges (and the
         * patterns the reference keeps: ≤ 0, ≥ 4, NaN, inf, denormals) */
        for (uint16_t se = 0; se < 512u; ++se)
            for (uint32_t mant = 0; mant < (1ul << 23);
                 mant += (mant < 8u || mant >= (1ul << 23) - 8u) ? 1u : 8191u) {
                union {
                    uint32_t u;
                    float f;
                } x = {((uint32_t)se << 23) | mant};
                bad += ribtc_v_lo(x.f) != ribtc_v_lo_ref(x.f);
            }
        put_s("rb_recip_mismatch ");
        put_u(bad);
        put_c('\r');
    }
    put_s("rb_adapt_mismatch ");
    put_u(check_rb_adapt_asm());
    put_c('\r');
    {
        /* RIBTC's assembly forward pass (ribtc_fwd_avr) against its C definition
         * (ribtc_fwd_c), on the chip. (1) The whole step both ways over the bench's
         * input sequence for every initial set and amortise mode: two controllers, one
         * stepped by ribtc_step (assembly), one by ribtc_step_c (C), each followed by its
         * adaptation; τ and every byte of the state (c_d, c_b, c_bx, c_a, y, y_prev, the
         * adapted network) must agree after each step. (2) The pass alone on seeded
         * random states and inputs: full int16 ranges (every saturation), then small
         * ones (d near 0, so the exp interpolation runs), |q| within its clamp. */
        static ctl_t ca, cc;
        uint16_t bad = 0;
        for (uint8_t mode = 0; mode < 4; ++mode) {
            ctl_init(&ca, CTL_RIBTC);
            if (mode & 1u) ctl_set_param(&ca, 8, 0.0f);  /* simulation set */
            if (mode & 2u) ctl_set_param(&ca, 10, 0.0f); /* every period */
            cc = ca;
            lcg = 12345u;
            for (uint16_t n = 0; n < STEPS; ++n) {
                ctl_meas_t m;
                input(n, &m);
                float ta = ribtc_step(&ca.u.ribtc, &m);
                float tc = ribtc_step_c(&cc.u.ribtc, &m);
                bad += memcmp(&ta, &tc, sizeof ta) != 0;
                bad += memcmp(&ca, &cc, sizeof ca) != 0;
                ribtc_adapt(&ca.u.ribtc);
                ribtc_adapt(&cc.u.ribtc);
                bad += memcmp(&ca, &cc, sizeof ca) != 0;
            }
        }
        uint32_t s = 4242u;
        ctl_init(&ca, CTL_RIBTC);
        for (uint16_t n = 0; n < 3000u; ++n) {
            /* n < 1000: full range; then values >> 4..7 (small d, b > 0) */
            uint8_t sh = n < 1000u ? 0 : (uint8_t)(4u + (n & 3u));
#define RB_RND() (s = s * 1664525u + 1013904223u, (int16_t)(s >> 16))
            ctl_ribtc_t *p = &ca.u.ribtc;
            for (uint8_t k = 0; k < CTL_RB_NF; ++k)
                for (uint8_t j = 0; j < 3; ++j) {
                    int32_t h = RB_RND() % 28673; /* |q| ≤ 28 (Q_HI) */
                    p->q[k][j] = (int32_t)((uint32_t)h << 16) | (uint16_t)RB_RND();
                }
            for (uint8_t i = 0; i < CTL_RB_NI; ++i)
                for (uint8_t k = 0; k < CTL_RB_NF; ++k) {
                    p->m[i][k] = (int32_t)((uint32_t)(RB_RND() >> sh) << 16) | (uint16_t)RB_RND();
                    p->r[i][k] = (int32_t)((uint32_t)(RB_RND() >> sh) << 16) | (uint16_t)RB_RND();
                    p->w[i][k] = sh ? (int16_t)(RB_RND() & 0x1FFF) : RB_RND();
                }
            int16_t x1 = (int16_t)(RB_RND() >> sh), x2 = (int16_t)(RB_RND() >> sh);
            int16_t yp = (int16_t)(RB_RND() >> sh);
#undef RB_RND
            cc = ca;
            int32_t ya = ribtc_fwd_avr(&ca.u.ribtc, x1, x2, yp);
            int32_t yc = ribtc_fwd_c(&cc.u.ribtc, x1, x2, yp);
            bad += ya != yc;
            bad += memcmp(&ca, &cc, sizeof ca) != 0;
        }
        /* the step's input conversion (fx_from_float_p2_fast, bits only) against the
         * soft-float fx_from_float_p2 on the chip: every exponent and sign, strided
         * mantissas plus the first and last 16 of each binade */
        for (uint16_t se = 0; se < 512u; ++se)
            for (uint32_t mant = 0; mant < (1ul << 23);
                 mant += (mant < 16u || mant >= (1ul << 23) - 16u) ? 1u : 65521u) {
                union {
                    uint32_t u;
                    float f;
                } x = {((uint32_t)se << 23) | mant};
                bad += fx_from_float_p2_fast(x.f, 13) != fx_from_float_p2(x.f, 13);
            }
        put_s("rb_fwd_mismatch ");
        put_u(bad);
        put_c('\r');
    }
    put_s("sizeof_ctl ");
    put_u(ctl_sizeof());
    put_c('\r');
    run_overhead();
    run("pid", CTL_PID, -1, 0, -1, 0);
    run("fuzzy", CTL_FUZZY, -1, 0, -1, 0);
    run("tsfuzzy", CTL_TSFUZZY, -1, 0, -1, 0);
    run("elman", CTL_ELMAN, -1, 0, -1, 0);
    /* defaults: experimental set, 6-slot amortised adaptation (docs/controllers.md) */
    run("ribtc", CTL_RIBTC, -1, 0, -1, 0);
    run("ribtc_sim_set", CTL_RIBTC, 8, 0.0f, -1, 0);
    run("ribtc_every_period", CTL_RIBTC, 10, 0.0f, -1, 0);
    run("ribtc_sim_every_period", CTL_RIBTC, 8, 0.0f, 10, 0.0f);
    run("ribtc_3slot", CTL_RIBTC, 10, 1.0f, -1, 0);
    run("ribtc_sim_3slot", CTL_RIBTC, 8, 0.0f, 10, 1.0f);
    run("ribtc_no_adapt", CTL_RIBTC, 9, 0.0f, -1, 0);
    run("ribtc_4slot", CTL_RIBTC, 10, 2.0f, -1, 0);
    run("ribtc_sim_4slot", CTL_RIBTC, 8, 0.0f, 10, 2.0f);
    run_replay("ribtc_replay", 3.0f);
    run_replay("ribtc_4slot_replay", 2.0f);
    put_s("end\r");
    cli();
    sleep_cpu(); /* simavr ends the run on sleep with interrupts off */
    for (;;) {
    }
}
