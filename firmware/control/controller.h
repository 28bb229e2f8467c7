/* The one interface every control law implements.
 *
 * Control laws are pure computation: no registers, no I/O, no heap, no clock of
 * their own. The same sources build for the ATmega2560 and for the host
 * (libbicycle_core.so, C unit tests, the `native` rig back-end).
 *
 * Sign convention (shared with plant_emulator, see docs/conventions.md):
 *   theta > 0      body leans to the positive side;
 *   tau_F > 0      torque the motor applies to the flywheel, positive direction;
 *                  the body feels the reaction, i.e. it is pushed towards -theta.
 * So to bring a positive lean back, a controller commands tau_F > 0.
 */
#ifndef CONTROL_CONTROLLER_H
#define CONTROL_CONTROLLER_H

#include <stdint.h>

#define CTL_DT_S 0.0015f /* control period, s (Timer1 on the robot) */

typedef enum {
    CTL_PID = 0,
    CTL_FUZZY = 1,    /* Mamdani-like: Gaussian antecedents, singleton consequents */
    CTL_TSFUZZY = 2,  /* Takagi–Sugeno */
    CTL_ELMAN = 3,    /* Elman recurrent network */
    CTL_RIBTC = 4,    /* backstepping + output-recurrent TSK CMAC + robust H-infinity term */
    CTL_COUNT
} ctl_id_t;

/* Measurements in SI units, already converted from raw sensor counts. */
typedef struct {
    float theta;     /* lean angle, rad */
    float theta_dot; /* lean rate, rad/s */
    float theta_ref; /* lean setpoint, rad */
} ctl_meas_t;

#include "control/controller_state.h" /* struct ctl: id + union of per-law states */

/* Initialise controller `id` with its documented default parameters. */
void ctl_init(ctl_t *c, ctl_id_t id);
/* Return to the initial (pre-adaptation) state, keeping the current parameters. */
void ctl_reset(ctl_t *c);
/* One control period: measurements in, flywheel torque command tau_F (N·m) out. */
float ctl_step(ctl_t *c, const ctl_meas_t *m);
/* Set parameter `index` of the active law; 0 on success, negative if the index or
 * value is invalid (value left unchanged). Indices are documented per law. */
int ctl_set_param(ctl_t *c, uint8_t index, float value);
/* Short stable name ("pid", "fuzzy", "tsfuzzy", "elman", "ribtc"). */
const char *ctl_name(ctl_id_t id);

/* Common parameter index accepted by every law: the output clamp tau_max (N·m).
 * Per-law indices are below 200 (docs/controllers.md). */
#define CTL_PARAM_TAU_MAX 200u
/* N·K_t·I_max = 4 · 0.14 N·m/A · 10 A of the default rig. */
#define CTL_TAU_MAX_DEFAULT 5.6f

/* sizeof(ctl_t), for host code that allocates the state (ctypes). */
uint16_t ctl_sizeof(void);

#endif
