/* From the balance law's torque and the drive encoder to the two signed compare
 * values: the control room's τ→duty map and drive position loop (control/controller.h,
 * whose structs hold the parameters and whose float functions are the reference),
 * evaluated per period in fixed point, then quantised to the 8-bit registers.
 *
 * Formats (coefficients fx_coef_t, derived in actuation_init and when τ_max changes):
 *   torque      N·m · 2^22 (clamped to ±τ_max; the float arrives from ctl_step)
 *   duty        2^16 = full scale (int32), quantised as round(|d|·255 / 2^16)
 *   position    drive encoder counts · 2^8; speed counts per period · 2^16
 *   integrator  duty · 2^24
 * The drive loop's gains enter as products with m/count and dt; each product must be
 * at most 1 in these units (kp ≤ 6.3 duty/m, kd ≤ 2.4 duty·s/m, ki ≤ 1.6e4): beyond,
 * fx_coef_from_float clamps it. */
#ifndef RUNTIME_ACTUATION_H
#define RUNTIME_ACTUATION_H

#include <stdint.h>

#include "control/controller.h"
#include "control/fx.h"

typedef struct {
    ctl_duty_map_t map;
    ctl_drive_t drive;
    /* duty map */
    uint32_t tau_max_bits; /* the τ_max the clamp below was derived from */
    int32_t tau_max_q22;
    fx_kmul_t k_dpn;  /* duty_per_nm, Q22 N·m -> Q16 duty */
    fx_kmul_t k_bemf; /* bemf_duty, Q16 rad/s -> Q16 duty */
    /* drive loop */
    fx_kmul_t k_p, k_i, k_d, k_f;
    int32_t duty_max_q16, i_limit_q24;
    uint32_t x_ref_bits;
    int32_t x_ref_q8;
    int32_t enc_prev, v_f, integ;
    uint8_t primed;
} act_t;

typedef struct {
    int16_t duty_lean, duty_drive; /* −255..255 */
    uint8_t sat_lean, sat_drive;
} act_result_t;

void actuation_init(act_t *a);
/* Forget the drive loop's state (on ARM). */
void actuation_reset(act_t *a);
/* `tau` from ctl_step; `wheel_speed_q16` (rad/s·2^16, flywheel relative to the body,
 * from the motor encoder, runtime/estimator.h) feeds the map's back-EMF term; `enc` is
 * the drive encoder count, `x_ref` the position reference in m. */
act_result_t actuation_step(act_t *a, const ctl_t *c, float tau, int32_t wheel_speed_q16,
                            int32_t enc, float x_ref);
/* Duty in [−1, 1] → signed compare value, rounded half away from zero. */
int16_t actuation_quantise(float duty);
/* Duty·2^16 → signed compare value, same rounding, saturated at ±255. */
int16_t actuation_quantise_q16(int32_t duty_q16);

#endif
