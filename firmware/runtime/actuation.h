/* From the balance law's torque and the drive position to the two signed compare
 * values, through the control room's τ→duty map and drive position loop
 * (control/controller.h); this adds only the quantisation to the 8-bit registers. */
#ifndef RUNTIME_ACTUATION_H
#define RUNTIME_ACTUATION_H

#include <stdint.h>

#include "control/controller.h"

typedef struct {
    ctl_duty_map_t map;
    ctl_drive_t drive;
} act_t;

typedef struct {
    int16_t duty_lean, duty_drive; /* −255..255 */
    uint8_t sat_lean, sat_drive;
} act_result_t;

void actuation_init(act_t *a);
/* Forget the drive loop's state (on ARM). */
void actuation_reset(act_t *a);
/* `tau` from ctl_step; `wheel_speed` (rad/s, flywheel relative to the body, from the
 * motor encoder, runtime/estimator.h) feeds the map's back-EMF term; x, x_ref in m. */
act_result_t actuation_step(act_t *a, const ctl_t *c, float tau, float wheel_speed, float x,
                            float x_ref);
/* Duty in [−1, 1] → signed compare value, rounded half away from zero. */
int16_t actuation_quantise(float duty);

#endif
