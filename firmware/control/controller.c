/* Dispatch of the common control-law interface to the active law. */
#include "control/laws.h"

#include <string.h>

static float clampf(float x, float lo, float hi) { return x < lo ? lo : (x > hi ? hi : x); }

void ctl_init(ctl_t *c, ctl_id_t id)
{
    memset(c, 0, sizeof *c);
    c->id = (uint8_t)id;
    c->tau_max = CTL_TAU_MAX_DEFAULT;
    switch (id) {
    case CTL_PID: pid_defaults(&c->u.pid); break;
    default: c->id = CTL_COUNT; break; /* unknown id: ctl_step returns 0 */
    }
}

void ctl_reset(ctl_t *c)
{
    switch (c->id) {
    case CTL_PID: pid_reset(&c->u.pid); break;
    default: break;
    }
}

float ctl_step(ctl_t *c, const ctl_meas_t *m)
{
    float tau;
    switch (c->id) {
    case CTL_PID: tau = pid_step(&c->u.pid, m); break;
    default: return 0.0f;
    }
    return clampf(tau, -c->tau_max, c->tau_max);
}

int ctl_set_param(ctl_t *c, uint8_t index, float value)
{
    if (index == CTL_PARAM_TAU_MAX) {
        if (!(value > 0.0f && value <= 100.0f)) return -2;
        c->tau_max = value;
        return 0;
    }
    switch (c->id) {
    case CTL_PID: return pid_set_param(&c->u.pid, index, value);
    default: return -1;
    }
}

const char *ctl_name(ctl_id_t id)
{
    switch (id) {
    case CTL_PID: return "pid";
    case CTL_FUZZY: return "fuzzy";
    case CTL_TSFUZZY: return "tsfuzzy";
    case CTL_ELMAN: return "elman";
    case CTL_RIBTC: return "ribtc";
    default: return "?";
    }
}

uint16_t ctl_sizeof(void) { return (uint16_t)sizeof(ctl_t); }
