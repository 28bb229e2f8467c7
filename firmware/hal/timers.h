/* Timer1: the 1.5 ms control tick and the cycle counter. Timer4: motor PWM. */
#ifndef HAL_TIMERS_H
#define HAL_TIMERS_H

#include <stdint.h>

#define HAL_PERIOD_CYCLES 24000u /* 1.5 ms at 16 MHz */

void tick_init(void);
/* Ticks since boot (Timer1 compare matches), read atomically. */
uint32_t tick_count(void);
/* Its low byte, one load without cli: enough to see that a tick happened. */
extern volatile uint32_t hal_ticks;
static inline uint8_t tick_count_lo(void) { return *(volatile uint8_t *)&hal_ticks; }
/* CPU cycles since boot, modulo 2^32: ticks · 24000 + TCNT1, consistent even when
 * the compare match is pending but not yet serviced. */
uint32_t cycles_now(void);
/* cycles_now() − tick·24000, i.e. CPU cycles since the Timer1 tick number `tick`, the
 * same value without the 32-bit multiplies when `tick` is recent. */
uint32_t cycles_since(uint32_t tick);

/* Motor PWM: 8-bit phase-correct, clk/64 → 490 Hz; signed duty −255..255. */
void pwm_init(void);
void pwm_write(int16_t duty_lean, int16_t duty_drive);
/* The signed duties as they stand in the compare registers and direction pins. */
void pwm_readback(int16_t *duty_lean, int16_t *duty_drive);

#endif
