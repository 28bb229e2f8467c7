/* INTERIM until control/ supplies the τ→duty mapping and the drive position loop:
 * a linear, saturated map of τ_F over the law's own clamp (|τ_F| = tau_max gives
 * full duty) and no drive loop (drive duty 0). Replace the bodies, not the calls. */
#include "runtime/actuation.h"

#include "runtime/runtime.h"

void actuation_reset(void) {}

act_result_t actuation_step(const ctl_t *c, float tau, float x, float x_ref)
{
    act_result_t r = {0, 0, 0, 0};
    float d = c->tau_max > 0.0f ? tau / c->tau_max : 0.0f;
    float v = d * (float)RT_PWM_MAX;
    v = v >= 0.0f ? v + 0.5f : v - 0.5f; /* round half away from zero */
    if (v >= (float)RT_PWM_MAX) {
        r.duty_lean = RT_PWM_MAX;
        r.sat_lean = 1;
    } else if (v <= -(float)RT_PWM_MAX) {
        r.duty_lean = -RT_PWM_MAX;
        r.sat_lean = 1;
    } else if (v == v) { /* NaN torque gives 0 */
        r.duty_lean = (int16_t)v;
    }
    (void)x;
    (void)x_ref;
    return r;
}
