/* Internal interface between controller.c (dispatch) and the per-law sources. */
#ifndef CONTROL_LAWS_H
#define CONTROL_LAWS_H

#include "control/controller.h"

void pid_defaults(ctl_pid_t *p);
void pid_reset(ctl_pid_t *p);
int pid_set_param(ctl_pid_t *p, uint8_t index, float v);
float pid_step(ctl_pid_t *p, const ctl_meas_t *m);

#endif
