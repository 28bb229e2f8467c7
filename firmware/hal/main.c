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

static uint8_t emit(void *ctx, const uint8_t *frame, uint8_t len)
{
    (void)ctx;
    return uart_write(frame, len);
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
    const rt_io_t io = {emit, select_source, 0};
    rt_init(&rt, mcusr_at_boot, &io); /* queues HELLO; it leaves once interrupts run */
    /* 15 ms = 10 periods: a hung loop stops the motors well before the robot falls. */
    wdt_enable(WDTO_15MS);
    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();

    uint32_t handled = tick_count();
    uint32_t busy_prev = 0; /* tick -> end of adaptation of the previous period, cycles */
    for (;;) {
        wdt_reset();
        uint8_t chunk[16];
        uint8_t n;
        while ((n = uart_read(chunk, sizeof chunk)) != 0) rt_rx(&rt, chunk, n);
        if (uart_take_rx_losses()) rt_note_rx_loss(&rt);

        uint32_t now = tick_count();
        if (now != handled) {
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
            uint32_t start = now * HAL_PERIOD_CYCLES;
            rt_raw_t raw = {0, 0, 0, 0};
            uint8_t err = 0;
            if (rt_source(&rt) == PROTO_SOURCE_REAL) err = sensors_read(&raw);
            rt_out_t o = rt_step(&rt, &raw, err);
            pwm_write(o.duty_lean, o.duty_drive);
            int16_t dl, dd;
            pwm_readback(&dl, &dd);
            rt_report(&rt, busy_prev, missed, dl, dd);
            rt_adapt(&rt);
            busy_prev = cycles_now() - start;
            continue;
        }
        /* Sleep until the next interrupt; sei immediately before sleep guarantees
         * that a wake-up interrupt arriving after the check is not missed. */
        cli();
        if (tick_count() == handled && !uart_rx_pending()) {
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
