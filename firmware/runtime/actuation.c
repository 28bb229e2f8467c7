#include "runtime/actuation.h"

#include <math.h>

#include "runtime/runtime.h"

void actuation_init(act_t *a)
{
    ctl_duty_map_default(&a->map);
    ctl_drive_init(&a->drive);
}

void actuation_reset(act_t *a) { ctl_drive_reset(&a->drive); }

int16_t actuation_quantise(float duty)
{
    if (!(duty == duty)) return 0; /* NaN */
    float v = duty * (float)RT_PWM_MAX;
    if (v >= (float)RT_PWM_MAX) return RT_PWM_MAX;
    if (v <= -(float)RT_PWM_MAX) return -RT_PWM_MAX;
    return (int16_t)(v >= 0.0f ? v + 0.5f : v - 0.5f);
}

act_result_t actuation_step(act_t *a, const ctl_t *c, float tau, float wheel_speed, float x,
                            float x_ref)
{
    act_result_t r;
    /* The law's own clamp is the torque limit the map saturates at. */
    a->map.tau_max = c->tau_max;
    float dl = ctl_torque_to_duty(&a->map, tau, wheel_speed);
    float dd = ctl_drive_step(&a->drive, x_ref, x, CTL_DT_S);
    r.duty_lean = actuation_quantise(dl);
    r.duty_drive = actuation_quantise(dd);
    r.sat_lean = (uint8_t)(fabsf(tau) >= c->tau_max || fabsf(dl) >= 1.0f);
    r.sat_drive = (uint8_t)(fabsf(dd) >= a->drive.duty_max);
    return r;
}
