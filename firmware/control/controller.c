/* Dispatch of the common control-law interface to the active law. */
#include "control/fx.h"
#include "control/laws.h"

#include <string.h>

static float clampf(float x, float lo, float hi) { return x < lo ? lo : (x > hi ? hi : x); }

static int finite_f(float x) { return x == x && x < 3e38f && x > -3e38f; }

/* clampf(x, -t, t) for t > 0 (tau_max: set only within (0, 100]) from the bits, without
 * the two soft-float compares (~50 cycles each on the AVR): for non-negative floats the
 * bit patterns order as the values, so |x| > t is an unsigned compare of |x|'s bits
 * with t's; a NaN (|x|'s bits above +inf's) compares false both ways and passes, as in
 * clampf, and |x| = t returns x itself (±t). */
static float clamp_sym(float x, float t)
{
    union {
        float f;
        uint32_t u;
    } a = {x}, b = {t};
    uint32_t m = a.u & 0x7FFFFFFFul;
    if (m <= b.u || m > 0x7F800000ul) return x;
    return (a.u & 0x80000000ul) ? -t : t;
}

/* finite_f from the exponent bits: an exponent below 254 is |x| < 2^127 < 3e38, so the
 * float compares (~50 cycles each on the AVR) run only for the top binade. */
static int finite_fast(float x)
{
    union {
        float f;
        uint32_t u;
    } c = {x};
    uint8_t e = fx_f32_exp(c.u);
    return e < 254u || (e == 254u && finite_f(x));
}

void ctl_init(ctl_t *c, ctl_id_t id)
{
    memset(c, 0, sizeof *c);
    c->id = (uint8_t)id;
    c->tau_max = CTL_TAU_MAX_DEFAULT;
    switch (id) {
    case CTL_PID: pid_defaults(&c->u.pid); break;
    case CTL_FUZZY: fuzzy_defaults(&c->u.fuzzy); break;
    case CTL_TSFUZZY: tsfuzzy_defaults(&c->u.tsfuzzy); break;
    case CTL_ELMAN: elman_defaults(&c->u.elman); break;
    case CTL_RIBTC: ribtc_defaults(&c->u.ribtc); break;
    default: c->id = CTL_COUNT; break; /* unknown id: ctl_step returns 0 */
    }
}

void ctl_reset(ctl_t *c)
{
    switch (c->id) {
    case CTL_PID: pid_reset(&c->u.pid); break;
    case CTL_ELMAN: elman_reset(&c->u.elman); break;
    case CTL_RIBTC: ribtc_reset(&c->u.ribtc); break;
    default: break; /* the fuzzy laws are memoryless */
    }
}

void ctl_adapt(ctl_t *c)
{
    if (c->id == CTL_RIBTC) ribtc_adapt(&c->u.ribtc);
}

float ctl_step(ctl_t *c, const ctl_meas_t *m)
{
    /* A non-finite sample must not reach any law's state: hold zero torque. The
     * previous period's update still applies (it came from a finite sample). */
    if (!finite_fast(m->theta) || !finite_fast(m->theta_dot) || !finite_fast(m->theta_ref)) {
        ctl_adapt(c);
        return 0.0f;
    }
    float tau;
    switch (c->id) {
    case CTL_PID: tau = pid_step(&c->u.pid, m); break;
    case CTL_FUZZY: tau = fuzzy_step(&c->u.fuzzy, m); break;
    case CTL_TSFUZZY: tau = tsfuzzy_step(&c->u.tsfuzzy, m); break;
    case CTL_ELMAN: tau = elman_step(&c->u.elman, m); break;
    case CTL_RIBTC: tau = ribtc_step(&c->u.ribtc, m); break;
    default: return 0.0f;
    }
    return clamp_sym(tau, c->tau_max);
}

int ctl_set_param(ctl_t *c, uint8_t index, float value)
{
    if (!finite_f(value)) return -2;
    if (index == CTL_PARAM_TAU_MAX) {
        if (!(value > 0.0f && value <= 100.0f)) return -2;
        c->tau_max = value;
        return 0;
    }
    ctl_adapt(c); /* a pending update belongs to the parameters it was computed with */
    switch (c->id) {
    case CTL_PID: return pid_set_param(&c->u.pid, index, value);
    case CTL_FUZZY: return fuzzy_set_param(&c->u.fuzzy, index, value);
    case CTL_TSFUZZY: return tsfuzzy_set_param(&c->u.tsfuzzy, index, value);
    case CTL_ELMAN: return elman_set_param(&c->u.elman, index, value);
    case CTL_RIBTC: return ribtc_set_param(&c->u.ribtc, index, value);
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

/* ---- torque -> duty ---- */
void ctl_duty_map_default(ctl_duty_map_t *d)
{
    const float n = 4.0f, kt = 0.14f, r = 0.9f, vbus = 48.0f;
    d->tau_max = CTL_TAU_MAX_DEFAULT;
    d->duty_per_nm = r / (n * kt * vbus);
    d->bemf_duty = kt * n / vbus;
}

float ctl_torque_to_duty(const ctl_duty_map_t *d, float tau_F, float wheel_speed)
{
    if (!finite_f(tau_F)) return 0.0f;
    if (!finite_f(wheel_speed)) wheel_speed = 0.0f;
    float t = clampf(tau_F, -d->tau_max, d->tau_max);
    return clampf(t * d->duty_per_nm + d->bemf_duty * wheel_speed, -1.0f, 1.0f);
}

/* ---- drive position loop ---- */
void ctl_drive_init(ctl_drive_t *d)
{
    /* Placeholder-free defaults sized for a 1 m move in ~6 s: the duty limit makes
     * the approach a near-constant-speed run, kd damps the arrival. */
    d->kp = 1.5f;
    d->ki = 0.1f;
    d->kd = 1.0f;
    d->tf = 0.02f;
    d->duty_max = 0.5f;
    d->i_limit = 0.1f;
    ctl_drive_reset(d);
}

void ctl_drive_reset(ctl_drive_t *d)
{
    d->integ = 0.0f;
    d->x_prev = 0.0f;
    d->v_f = 0.0f;
    d->primed = 0;
}

float ctl_drive_step(ctl_drive_t *d, float x_ref, float x, float dt)
{
    if (!finite_f(x_ref) || !finite_f(x) || !(dt > 0.0f)) return 0.0f;
    if (!d->primed) {
        d->x_prev = x;
        d->primed = 1;
    }
    float vraw = (x - d->x_prev) / dt;
    d->x_prev = x;
    d->v_f += (vraw - d->v_f) * (dt / (d->tf + dt));
    float e = x_ref - x;
    d->integ = clampf(d->integ + d->ki * e * dt, -d->i_limit, d->i_limit);
    return clampf(d->kp * e + d->integ - d->kd * d->v_f, -d->duty_max, d->duty_max);
}
