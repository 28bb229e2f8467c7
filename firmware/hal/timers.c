/* Timer1 in CTC mode with prescaler 1 and OCR1A = 23999: TCNT1 counts CPU cycles
 * within the period, so a step's cost is a difference of two cycles_now().
 *
 * Motor outputs (Arduino Mega pin names):
 *   flywheel PWM  OC4A  PH3  D6      flywheel DIR  PA0  D22
 *   drive PWM     OC4B  PH4  D7      drive DIR     PA1  D23
 * Timer4 because Timer1 is the tick and Timer0/Timer2 are 8-bit timers an
 * Arduino-style sketch would also use; Timer4 A/B are adjacent header pins. */
#include "hal/timers.h"

#include <avr/interrupt.h>
#include <avr/io.h>

volatile uint32_t hal_ticks;
#define ticks hal_ticks

ISR(TIMER1_COMPA_vect) { ticks++; }

void tick_init(void)
{
    TCCR1A = 0;
    TCCR1B = _BV(WGM12) | _BV(CS10); /* CTC on OCR1A, clk/1 */
    OCR1A = HAL_PERIOD_CYCLES - 1u;
    TCNT1 = 0;
    TIFR1 = _BV(OCF1A);
    TIMSK1 = _BV(OCIE1A);
}

uint32_t tick_count(void)
{
    uint8_t sreg = SREG;
    cli();
    uint32_t n = ticks;
    SREG = sreg;
    return n;
}

uint32_t cycles_now(void)
{
    uint8_t sreg = SREG;
    cli();
    uint16_t t = TCNT1;
    uint32_t n = ticks;
    /* A match that happened after cli() is pending: TCNT1 has wrapped but ticks
     * has not moved yet. A small t tells the wrap came before the read. */
    if ((TIFR1 & _BV(OCF1A)) && t < HAL_PERIOD_CYCLES / 2u) n++;
    SREG = sreg;
    return n * HAL_PERIOD_CYCLES + t;
}

uint32_t cycles_since(uint32_t tick)
{
    uint8_t sreg = SREG;
    cli();
    uint16_t t = TCNT1;
    uint32_t n = ticks;
    if ((TIFR1 & _BV(OCF1A)) && t < HAL_PERIOD_CYCLES / 2u) n++; /* as cycles_now() */
    SREG = sreg;
    /* (n − tick)·24000 + t = cycles_now() − tick·24000 (mod 2^32): within the tick's
     * own period or a few after it, adds instead of __mulsi3 (~55 cycles a call). */
    uint32_t d = n - tick, r = t;
    if (d < 8u) {
        for (uint8_t i = (uint8_t)d; i; --i) r += HAL_PERIOD_CYCLES;
        return r;
    }
    return d * HAL_PERIOD_CYCLES + r;
}

void pwm_init(void)
{
    OCR4A = 0;
    OCR4B = 0;
    PORTA &= (uint8_t)~(_BV(PA0) | _BV(PA1));
    DDRA |= _BV(PA0) | _BV(PA1);
    DDRH |= _BV(PH3) | _BV(PH4);
    TCCR4A = _BV(COM4A1) | _BV(COM4B1) | _BV(WGM40); /* phase-correct 8-bit, non-inverting */
    TCCR4B = _BV(CS41) | _BV(CS40);                 /* clk/64: 16e6/64/510 = 490 Hz */
}

static uint8_t mag(int16_t d) { return (uint8_t)(d < 0 ? -d : d); }

void pwm_write(int16_t duty_lean, int16_t duty_drive)
{
    /* Direction first, then magnitude: a sign change passes through the new
     * direction at the old magnitude for at most one PWM cycle. */
    uint8_t dir = PORTA & (uint8_t)~(_BV(PA0) | _BV(PA1));
    if (duty_lean < 0) dir |= _BV(PA0);
    if (duty_drive < 0) dir |= _BV(PA1);
    PORTA = dir;
    OCR4A = mag(duty_lean);
    OCR4B = mag(duty_drive);
}

void pwm_readback(int16_t *duty_lean, int16_t *duty_drive)
{
    /* OCR4x reads back the double-buffer, i.e. exactly what was last written. */
    int16_t a = (int16_t)OCR4A, b = (int16_t)OCR4B;
    *duty_lean = (PORTA & _BV(PA0)) ? (int16_t)-a : a;
    *duty_drive = (PORTA & _BV(PA1)) ? (int16_t)-b : b;
}
