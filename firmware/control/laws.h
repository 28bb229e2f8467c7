/* Internal interface between controller.c (dispatch) and the per-law sources. */
#ifndef CONTROL_LAWS_H
#define CONTROL_LAWS_H

#include "control/controller.h"

void pid_defaults(ctl_pid_t *p);
void pid_reset(ctl_pid_t *p);
int pid_set_param(ctl_pid_t *p, uint8_t index, float v);
float pid_step(ctl_pid_t *p, const ctl_meas_t *m);

void fuzzy_defaults(ctl_fuzzy_t *f);
int fuzzy_set_param(ctl_fuzzy_t *f, uint8_t index, float v);
float fuzzy_step(ctl_fuzzy_t *f, const ctl_meas_t *m);

void tsfuzzy_defaults(ctl_tsfuzzy_t *f);
int tsfuzzy_set_param(ctl_tsfuzzy_t *f, uint8_t index, float v);
float tsfuzzy_step(ctl_tsfuzzy_t *f, const ctl_meas_t *m);

void elman_defaults(ctl_elman_t *n);
void elman_reset(ctl_elman_t *n);
int elman_set_param(ctl_elman_t *n, uint8_t index, float v);
float elman_step(ctl_elman_t *n, const ctl_meas_t *m);

void ribtc_defaults(ctl_ribtc_t *p);
void ribtc_load_network(ctl_ribtc_t *p);
void ribtc_reset(ctl_ribtc_t *p);
int ribtc_set_param(ctl_ribtc_t *p, uint8_t index, float v);
float ribtc_step(ctl_ribtc_t *p, const ctl_meas_t *m);
void ribtc_adapt(ctl_ribtc_t *p);
#ifdef __AVR__
/* ribtc_adapt on the C kernels (the definition); ribtc_adapt uses the AVR ones
 * (ribtc_avr.S). For the on-chip comparison in firmware/bench/cycles.c only. */
void ribtc_adapt_c(ctl_ribtc_t *p);
#endif
/* 1/v (Q6.9) from v (Q2.29): the specialised path the step uses and the generic
 * pseudo-float reference it must equal (tests/firmware/test_control_laws.c). */
int16_t ribtc_recip_w(int32_t v_st);
int16_t ribtc_recip_w_ref(int32_t v_st);
/* v_floor as the high-word floor of v (Q2.13, rounded up): bits only, and the
 * soft-float reference it equals (host and on-chip checks) */
int16_t ribtc_v_lo(float v_floor);
int16_t ribtc_v_lo_ref(float v_floor);
/* The output phase's integer forward pass (x_r, d, b, Γ, b·ψ; returns y in Q.20):
 * the C definition, and on the AVR its assembly implementation plus the whole step on
 * the C pass (the bench's on-chip reference, firmware/bench/cycles.c). */
int32_t ribtc_fwd_c(ctl_ribtc_t *p, int16_t x1, int16_t x2, int16_t yp);
#ifdef __AVR__
int32_t ribtc_fwd_avr(ctl_ribtc_t *p, int16_t x1, int16_t x2, int16_t yp);
float ribtc_step_c(ctl_ribtc_t *p, const ctl_meas_t *m);
#endif

#endif
