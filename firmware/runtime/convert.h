/* Raw sensor counts → SI, exactly as the parts define them. */
#ifndef RUNTIME_CONVERT_H
#define RUNTIME_CONVERT_H

#include <stdint.h>

#define RT_PI 3.14159265358979f
/* SCL3300 angle output: deg = raw · 90 / 16384, i.e. rad = raw · π / 32768. */
#define RT_INCL_RAD_PER_LSB (RT_PI / 32768.0f)
/* MPU-6050 at ±250 °/s: 131 LSB per °/s. */
#define RT_GYRO_RADS_PER_LSB (RT_PI / 180.0f / 131.0f)
/* Drive encoder: 2048 counts per wheel revolution, wheel radius 0.2032 m. */
#define RT_WHEEL_RADIUS_M 0.2032f
#define RT_ENC_COUNTS_PER_REV 2048.0f
#define RT_ENC_M_PER_COUNT (2.0f * RT_PI * RT_WHEEL_RADIUS_M / RT_ENC_COUNTS_PER_REV)

static inline float rt_incl_rad(int16_t raw) { return (float)raw * RT_INCL_RAD_PER_LSB; }
static inline float rt_gyro_rad_s(int16_t raw) { return (float)raw * RT_GYRO_RADS_PER_LSB; }
static inline float rt_enc_m(int32_t raw) { return (float)raw * RT_ENC_M_PER_COUNT; }

#endif
