/* ATmega2560 entry point: hardware init, then the main loop. The control step runs
 * here, never in an ISR, so the UART interrupts are never held off by it. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>

#include "hal/sensors.h"
#include "hal/timers.h"
#include "hal/uart.h"
#include "runtime/runtime.h"

/* MCUSR is read and cleared before anything else, and the watchdog disabled: after
 * a watchdog reset it stays enabled with the shortest timeout (avr-libc FAQ). In
 * .init3, i.e. before .data/.bss initialisation; plain asm rather than a naked C
 * function because -fstack-usage rejects naked functions. r1 is already zero. */
uint8_t mcusr_at_boot __attribute__((section(".noinit")));
__asm__(".pushsection .init3,\"ax\",@progbits\n"
        "  in   r24, 0x34\n"         /* MCUSR */
        "  sts  mcusr_at_boot, r24\n"
        "  out  0x34, r1\n"          /* WDRF must be clear before WDE can be */
        "  wdr\n"
        "  ldi  r24, 0x18\n"         /* WDCE | WDE: timed sequence, next write within 4 cycles */
        "  sts  0x60, r24\n"         /* WDTCSR */
        "  sts  0x60, r1\n"
        ".popsection\n");

static rt_t rt;

#ifdef RT_PROFILE
/* Profile build (-DRT_PROFILE): phase boundaries of each period as cycles since its
 * tick, kept in RAM while it runs and published at its end, all at once, to the
 * compare/capture/count registers of the unused Timers 3 and 5 (stopped, pins not
 * driven), where the lockstep harness's register snapshot reads them (the fields
 * are listed in bench/firmware_cycles.py, PROFILE_REGISTERS). ICR5 holds the
 * period's tick (low 15 bits), 0xFFFF while it is being written. */
#define PROF_STAMP(var, start) ((var) = (uint16_t)(cycles_now() - (start)))
static uint32_t prof_start;             /* the period's tick, cycles */
static uint16_t prof_law, prof_law_end; /* ctl_step entered / returned */
static uint32_t prof_d0, prof_d1;       /* the latest drain that completed a frame */
static uint16_t prof_isr, prof_isr_law; /* ISR counts (RX | UDRE << 8): busy, ctl_step */

static void prof_isr_add(uint16_t *sum)
{
    uint16_t n = uart_prof_take();
    prof_isr += n; /* no carry between the bytes: fewer than 256 of either per period */
    if (sum) *sum = n;
}

void rt_prof_mark(uint8_t which)
{
    uint16_t c = (uint16_t)(cycles_now() - prof_start);
    if (which == RT_PROF_LAW) {
        prof_law = c;
        prof_isr_add(0);
    } else {
        prof_law_end = c;
        prof_isr_add(&prof_isr_law);
    }
}
#else
#define PROF_STAMP(var, start) ((void)0)
#endif

static uint8_t emit(void *ctx, const uint8_t *frame, uint8_t len)
{
    (void)ctx;
    return uart_write(frame, len);
}

/* The period's ACTUATOR straight into the transmit ring: one fused CRC + COBS pass,
 * no frame buffer and no copy (uart_write's). */
static uint8_t emit_actuator(void *ctx, const proto_actuator_t *a)
{
    (void)ctx;
    if (uart_tx_free() < PROTO_ACTUATOR_FRAME) return 0;
    uart_tx_commit(proto_encode_actuator_ring(a, (uint8_t *)uart_tx_buf, uart_tx_head));
    return 1;
}

static uint8_t select_source(void *ctx, uint8_t source)
{
    (void)ctx;
    return source == PROTO_SOURCE_REAL ? sensors_init() : 0;
}

int main(void)
{
    pwm_init(); /* motors off first */
    uart_init();
    tick_init();
    encoder_init();
    const rt_io_t io = {emit, select_source, 0, emit_actuator};
    /* A reset can cut a frame mid-transmission (the host opening the port resets the
     * board): a lone delimiter first ends that fragment on the host's side, so the
     * boot HELLO is not glued to it and lost as one bad-CRC frame. */
    static const uint8_t delimiter = 0x00;
    uart_write(&delimiter, 1);
    rt_init(&rt, mcusr_at_boot, &io); /* queues HELLO; it leaves once interrupts run */
    /* 15 ms = 10 periods: a hung loop stops the motors well before the robot falls. */
    wdt_enable(WDTO_15MS);
    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();

    uint32_t handled = tick_count();
    uint32_t busy_prev = 0; /* tick -> end of adaptation of the previous period, cycles */
    uint8_t delims_seen = uart_rx_delims;
    for (;;) {
        wdt_reset();
        if (uart_rx_ready(delims_seen)) {
            delims_seen = uart_rx_delims;
#ifdef RT_PROFILE
            uint16_t frames0 = rt.dec.frames;
            uint32_t d0 = cycles_now();
#endif
            /* Straight from the ring (no copy): at most two runs, split at its end. */
            const uint8_t *run;
            uint8_t n;
            while ((n = uart_peek(&run)) != 0) {
                rt_rx(&rt, run, n);
                uart_consume(n);
            }
#ifdef RT_PROFILE
            if (rt.dec.frames != frames0) {
                prof_d0 = d0;
                prof_d1 = cycles_now();
            }
#endif
        }

        if (tick_count_lo() != (uint8_t)handled) {
            uint32_t now = tick_count();
            uint32_t missed = now - handled - 1u;
            handled = now;
            /* Output phase: sensor read, raw→SI, the measurement stage, the law's
             * command, duty map and drive loop, duties in the registers, ACTUATOR
             * queued (the UART sends it while the adaptation runs). Then the
             * adaptation phase (rt_adapt: the adaptive law's update to k+1). The
             * ACTUATOR's `cycles` is the busy time of the PREVIOUS period, measured
             * from its tick (cycles_now() = ticks·period + TCNT1, so wake-up and any
             * receive handling at the tick count) to the end of its adaptation: the
             * figure the 24 000-cycle budget is about; the command's own latency
             * shows in the round trip (docs/firmware.md). */
#ifdef RT_PROFILE
            uint32_t start = now * HAL_PERIOD_CYCLES;
            uint16_t p_seen, p_step, p_pwm, p_report;
            prof_start = start;
            prof_law = prof_law_end = 0;
            PROF_STAMP(p_seen, start);
            uart_prof_take();
            prof_isr = prof_isr_law = 0;
#endif
            if (uart_take_rx_losses()) rt_note_rx_loss(&rt);
            rt_raw_t raw = {0, 0, 0, 0};
            uint8_t err = 0;
            if (rt_source(&rt) == PROTO_SOURCE_REAL) err = sensors_read(&raw);
            rt_out_t o = rt_step(&rt, &raw, err);
            PROF_STAMP(p_step, start);
            pwm_write(o.duty_lean, o.duty_drive);
            int16_t dl, dd;
            pwm_readback(&dl, &dd);
            PROF_STAMP(p_pwm, start);
            rt_note_out_cycles(&rt, cycles_since(now));
            rt_report(&rt, busy_prev, missed, dl, dd);
            PROF_STAMP(p_report, start);
#ifdef RT_PROFILE
            prof_isr_add(0);
#endif
            rt_adapt(&rt);
            busy_prev = cycles_since(now);
#ifdef RT_PROFILE
            uint16_t isr_adapt;
            prof_isr_add(&isr_adapt);
            ICR5 = 0xFFFFu;
            ICR3 = p_seen;
            TCNT3 = prof_law;
            OCR3A = prof_law_end;
            TCNT5 = p_step;
            OCR3B = p_pwm;
            OCR3C = p_report;
            OCR5A = (uint16_t)busy_prev;
            OCR5C = (uint16_t)(prof_d0 - start); /* negative (int16): before the tick */
            OCR5B = (uint16_t)(prof_d1 - start);
            GPIOR1 = (uint8_t)prof_isr;        /* RX ISRs in the busy period */
            GPIOR2 = (uint8_t)(prof_isr >> 8); /* UDRE ISRs in the busy period */
            OCR0A = (uint8_t)prof_isr_law;     /* ... of them during ctl_step */
            OCR0B = (uint8_t)(prof_isr_law >> 8);
            OCR2A = (uint8_t)isr_adapt;        /* ... during rt_adapt */
            OCR2B = (uint8_t)(isr_adapt >> 8);
            ICR5 = (uint16_t)(now & 0x7FFFu);
#endif
            continue;
        }
        /* Sleep until the next interrupt; sei immediately before sleep guarantees
         * that a wake-up interrupt arriving after the check is not missed. */
        cli();
        if (tick_count_lo() == (uint8_t)handled && !uart_rx_ready(delims_seen)) {
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
