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
/* One control period: measurements in, flywheel torque command tau_F (N·m) out.
 * The output phase only: an adaptive law (RIBTC) leaves this period's update of its
 * parameters pending for ctl_adapt, so the command can leave before the update runs. */
float ctl_step(ctl_t *c, const ctl_meas_t *m);
/* Adaptation phase of the period whose ctl_step ran last: applies the adaptive laws
 * (u(k) from the parameters at k, then the update to k+1, the paper's order). A no-op
 * for the non-adaptive laws and when nothing is pending. Optional: ctl_step,
 * ctl_set_param and ctl_reset apply (or drop, for reset) a pending update first, so a
 * caller that never calls it gets the same results bit for bit, only later. */
void ctl_adapt(ctl_t *c);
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

/* RIBTC network access in SI units, for tests and the ctypes reference check.
 * q: 8x3 row-major (q_k0 N·m, q_k1 N·m/rad, q_k2 N·m·s/rad); m, v, r: 2x8
 * row-major (input i = 0 for e1, 1 for e2; field k). Values are quantised to the
 * internal formats and clamped to their ranges on set (which drops a pending update);
 * get reads the network as of the last applied update (call ctl_adapt first to see
 * the last step's); c must be a RIBTC. */
void ctl_ribtc_get(const ctl_t *c, float *q, float *m, float *v, float *r, float *y_prev);
void ctl_ribtc_set(ctl_t *c, const float *q, const float *m, const float *v, const float *r,
                   float y_prev);

/* ---- Flywheel torque -> H-bridge duty ------------------------------------------
 * Inverse of the quasi-static motor model V = R·i + K_e·N·ω, τ_F = N·K_t·i:
 *   duty = clamp(τ_F, ±tau_max)·duty_per_nm + bemf_duty·ω_wheel, then clamp ±1.
 * Defaults (4 · 0.14 N·m/A, 0.9 Ω, 48 V): duty_per_nm = R/(N·K_t·V) = 0.0335,
 * bemf_duty = K_e·N/V = 0.01167 s/rad; pass ω_wheel = 0 when the wheel speed is not
 * measured (stall mapping). duty_per_nm = 1/tau_max, bemf_duty = 0 gives the plain
 * linear mapping duty = τ_F/τ_max. */
typedef struct {
    float tau_max;     /* N·m */
    float duty_per_nm; /* 1/(N·m) */
    float bemf_duty;   /* duty per rad/s of flywheel speed relative to the body */
} ctl_duty_map_t;

void ctl_duty_map_default(ctl_duty_map_t *d);
float ctl_torque_to_duty(const ctl_duty_map_t *d, float tau_F, float wheel_speed);

/* ---- Drive position loop (moving balance) ---------------------------------------
 * PID on the forward position x (m, from the drive encoder) -> drive duty in
 * [-duty_max, duty_max]; derivative on the measurement through a first-order
 * filter (time constant tf), integrator clamped to ±i_limit duty (anti-windup). */
typedef struct {
    float kp, ki, kd;   /* duty/m, duty/(m·s), duty·s/m */
    float tf;           /* s */
    float duty_max, i_limit;
    float integ, x_prev, v_f; /* state */
    uint8_t primed;
} ctl_drive_t;

void ctl_drive_init(ctl_drive_t *d);
void ctl_drive_reset(ctl_drive_t *d);
float ctl_drive_step(ctl_drive_t *d, float x_ref, float x, float dt);

#endif
