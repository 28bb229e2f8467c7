/* State of one controller instance: the active law's id, the limits every law
 * shares, and a union of per-law states. Fixed size, no heap: the firmware keeps
 * one static ctl_t; host code (ctypes, tests) can ask ctl_sizeof() for its size.
 *
 * Included from controller.h; do not include it directly.
 */
#ifndef CONTROL_CONTROLLER_STATE_H
#define CONTROL_CONTROLLER_STATE_H

#include <stdint.h>

/* PID on the lean error, float (a handful of operations: ~2 k cycles on AVR). */
typedef struct {
    float kp, ki, kd;  /* N·m/rad, N·m/(rad·s), N·m·s/rad */
    float i_limit;     /* |ki·∫e| clamp, N·m (anti-windup) */
    float integ;       /* ∫e dt, rad·s */
} ctl_pid_t;

struct ctl {
    uint8_t id;      /* ctl_id_t of the active law */
    float tau_max;   /* output clamp |tau_F| ≤ tau_max, N·m (motor+driver limit) */
    union {
        ctl_pid_t pid;
    } u;
};
typedef struct ctl ctl_t;

#endif
