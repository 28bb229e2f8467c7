/* From the balance law's torque and the drive position to the two signed compare
 * values. The mapping and the drive position loop belong to control/; this is
 * the one place the runtime calls them (see docs/firmware.md, "Actuation"). */
#ifndef RUNTIME_ACTUATION_H
#define RUNTIME_ACTUATION_H

#include <stdint.h>

#include "control/controller.h"

typedef struct {
    int16_t duty_lean, duty_drive; /* −255..255 */
    uint8_t sat_lean, sat_drive;
} act_result_t;

/* Forget the drive loop's state (on ARM). */
void actuation_reset(void);
act_result_t actuation_step(const ctl_t *c, float tau, float x, float x_ref);

#endif
