/* PID baseline (see docs/controllers.md, "PID"). */
#include "control/laws.h"

void pid_defaults(ctl_pid_t *p)
{
    /* Tuned on J_b θ̈ = MGL θ − η_g τ_F (J_b 1.49, MGL 43.4, η_g 0.8): η_g·kp − MGL
     * = 76.6 N·m/rad gives ω_n ≈ 7.2 rad/s, kd for ζ ≈ 0.67; ki well inside the Routh
     * bound η_g·ki < η_g·kd·(η_g·kp − MGL)/J_b ≈ 740. Stiffer than ω_n 5 because on
     * rig-like sensors the slower loop's recovery spun the flywheel to its no-load
     * speed (bench/closed_loop.py, docs/controllers.md "Tuning"). */
    p->kp = 150.0f;
    p->ki = 40.0f;
    p->kd = 18.0f;
    p->i_limit = 1.0f;
    p->integ = 0.0f;
}

void pid_reset(ctl_pid_t *p) { p->integ = 0.0f; }

int pid_set_param(ctl_pid_t *p, uint8_t index, float v)
{
    switch (index) {
    case 0: if (!(v >= 0.0f && v <= 1e4f)) return -2; p->kp = v; return 0;
    case 1: if (!(v >= 0.0f && v <= 1e4f)) return -2; p->ki = v; return 0;
    case 2: if (!(v >= 0.0f && v <= 1e3f)) return -2; p->kd = v; return 0;
    case 3: if (!(v >= 0.0f && v <= 100.0f)) return -2; p->i_limit = v; return 0;
    default: return -1;
    }
}

float pid_step(ctl_pid_t *p, const ctl_meas_t *m)
{
    /* Error in the lean sense: e = θ − θ_ref > 0 needs τ_F > 0. The derivative
     * acts on the measured rate (the setpoint is piecewise constant). */
    float e = m->theta - m->theta_ref;
    p->integ += e * CTL_DT_S;
    float i_term = p->ki * p->integ;
    /* Clamp the integrator itself so it recovers as soon as e changes sign. */
    if (i_term > p->i_limit || i_term < -p->i_limit) {
        float lim = i_term > 0.0f ? p->i_limit : -p->i_limit;
        p->integ = p->ki > 0.0f ? lim / p->ki : 0.0f;
        i_term = lim;
    }
    return p->kp * e + i_term + p->kd * m->theta_dot;
}
