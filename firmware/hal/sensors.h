/* Real sensor drivers (used when the sensor source is REAL): MPU-6050 gyroscope
 * over I²C, Murata SCL3300 inclinometer over SPI, quadrature drive encoder on
 * INT4/INT5. Written to the datasheets; untested without hardware. */
#ifndef HAL_SENSORS_H
#define HAL_SENSORS_H

#include <stdint.h>

#include "runtime/runtime.h"

#define SENSORS_ERR_GYRO 1
#define SENSORS_ERR_INCL 2

/* Configure the buses and both parts; 0 on success, else SENSORS_ERR_*. Takes
 * ~110 ms (the SCL3300 start-up), resetting the watchdog as it waits. */
uint8_t sensors_init(void);
/* Read one sample; 0 on success, else SENSORS_ERR_* (each bus wait is bounded). */
uint8_t sensors_read(rt_raw_t *out);
/* The encoder runs from boot in both modes so REAL can be selected at any time. */
void encoder_init(void);

#endif
