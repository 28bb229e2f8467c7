/* State of one controller instance: the active law's id, the limit every law
 * shares, and a union of per-law states. Fixed size, no heap: the firmware keeps
 * one static ctl_t; host code (ctypes, tests) asks ctl_sizeof() for its size.
 * Formats and parameter indices: docs/controllers.md.
 *
 * Included from controller.h; do not include it directly.
 */
#ifndef CONTROL_CONTROLLER_STATE_H
#define CONTROL_CONTROLLER_STATE_H

#include <stdint.h>

/* PID on the lean error, float (a handful of operations). */
typedef struct {
    float kp, ki, kd;  /* N·m/rad, N·m/(rad·s), N·m·s/rad */
    float i_limit;     /* |ki·∫e| clamp, N·m (anti-windup) */
    float integ;       /* ∫e dt, rad·s */
} ctl_pid_t;

/* 3x3 Gaussian grid on (e, θ̇) shared by the two fuzzy laws. */
#define CTL_FZ_N 3
typedef struct {
    float a_th, a_dth;                 /* outer centres, rad and rad/s (centres -a, 0, a) */
    float kp, kd;                      /* small-signal slope the singletons are built for */
    float out[CTL_FZ_N][CTL_FZ_N];     /* singleton consequents, N·m */
    /* fixed-point copies for the step (control/fuzzy.c), rebuilt on every set */
    float s_th, s_dth;                 /* 4096/a: input -> Q12 multiples of the width */
    int16_t out_q[CTL_FZ_N][CTL_FZ_N]; /* singletons, N·m·2^7 */
} ctl_fuzzy_t;

typedef struct {
    float a_th, a_dth;                 /* as ctl_fuzzy_t */
    float p[CTL_FZ_N], d[CTL_FZ_N];    /* rule i,j: u = p[i]·e + d[j]·θ̇ (centre index 1) */
    float s_th, s_dth;                 /* as ctl_fuzzy_t */
    int32_t p_q[CTL_FZ_N], d_q[CTL_FZ_N]; /* gains ·2^8 */
} ctl_tsfuzzy_t;

#define CTL_EL_H 4
typedef struct {
    float kp, kd;                      /* small-signal PD the output weights are solved for */
    float th_s, dth_s;                 /* input scales, rad and rad/s */
    float ctx;                         /* context (recurrent) weight, same for each unit */
    float vout[CTL_EL_H];              /* output weights, N·m (input weights: elman.c) */
    /* fixed-point copies for the step (control/elman.c), rebuilt on every set */
    float s_th, s_dth;                 /* 4096/th_s, 4096/dth_s: inputs -> Q12 */
    int16_t ctx_q;                     /* ctx, Q15 */
    int16_t v_q[CTL_EL_H];             /* vout·2^(v_fsh−15), |v_q| < 2^13 */
    uint8_t v_fsh;                     /* Σ v_q·h is N·m·2^v_fsh */
    int16_t h[CTL_EL_H];               /* context layer = hidden outputs of the previous step, Q15 */
} ctl_elman_t;

/* RIBTC: 2 inputs x 8 receptive fields, fixed point (see docs/controllers.md). */
#define CTL_RB_NI 2
#define CTL_RB_NF 8
typedef struct {
    int32_t q[CTL_RB_NF][3];           /* TSK consequents, Q5.26 (N·m, N·m/rad, N·m·s/rad) */
    int32_t m[CTL_RB_NI][CTL_RB_NF];   /* centres, Q2.29 (rad, rad/s) */
    int32_t v[CTL_RB_NI][CTL_RB_NF];   /* widths, Q2.29 */
    int32_t r[CTL_RB_NI][CTL_RB_NF];   /* recurrent weights, r·2^34 (rad/(N·m)) */
    int16_t w[CTL_RB_NI][CTL_RB_NF];   /* 1/v, Q6.9: a Newton step when v moved little, else the table reciprocal */
    int16_t y_prev;                    /* y(N-1), Q4.11 N·m (saturates at ±16) */
    uint8_t set;                       /* initial-value set: 0 simulation, 1 experimental */
    uint8_t adapt;                     /* bit mask of enabled laws: 1 q, 2 m, 4 v, 8 r */
    uint8_t amortise;                  /* 0 every period; 1 q + one of m/v/r (3·dt); 2 one of q/m/v/r (4·dt);
                                          3 (default) six slots q, m, v, v', r, r' (6·dt; v, r split
                                          over two periods) */
    uint8_t phase;                     /* slot of the next step (amortise) */
    float k1, delta, kr;               /* kr = (δ²+1)/(2δ²) cached */
    float mu[4], eps;                  /* μ_q, μ_m, μ_v, μ_r; ε of η_s = μ_s/(ε+‖Q_s‖²) */
    float v_floor;                     /* rad */
    float y;                           /* last network output y, N·m (diagnostic) */
    float u_r;                         /* last robust term u_R, N·m (diagnostic) */
    /* What ctl_step leaves for ctl_adapt (the same period's forward pass): */
    int16_t c_d[CTL_RB_NI * CTL_RB_NF];  /* (x_r - m)/v, Q3.12 */
    int16_t c_bx[CTL_RB_NI * CTL_RB_NF]; /* b·x_r, Q2.13 */
    int16_t c_b[CTL_RB_NF];              /* b, Q1.15 */
    int16_t c_a[CTL_RB_NF];              /* b·ψ, Q5.10 */
    float c_e2;                          /* e2, rad/s */
    int16_t c_yp;                        /* y(N-1) the step used, Q4.11 */
    uint8_t pending;                     /* adapt mask still to apply (0: none); amortise 3 adds
                                            0x10 (first half of a split slot) or 0x20 (second half) */
    /* amortise 3: what the first half of a split slot (v, r) leaves for the second */
    int16_t s_g[CTL_RB_NI * CTL_RB_NF];  /* the slot's gradient (∂y/∂v or h), Q6.9 */
    uint32_t s_n;                        /* r: ‖h‖², Q.10 */
    float s_e2;                          /* r: e2 of the gradient's period */
    int16_t s_yp;                        /* r: y(N-1) of the gradient's period, Q4.11 */
    int16_t s_rm;                        /* v: the learning rate's mantissa (rb_rate_t) */
    int8_t s_rsh;                        /*    and shift */
    uint8_t s_ok;                        /* 0x04 / 0x08: a v / r first half is stored */
} ctl_ribtc_t;

struct ctl {
    uint8_t id;      /* ctl_id_t of the active law */
    float tau_max;   /* output clamp |tau_F| <= tau_max, N·m (motor+driver limit) */
    union {
        ctl_pid_t pid;
        ctl_fuzzy_t fuzzy;
        ctl_tsfuzzy_t tsfuzzy;
        ctl_elman_t elman;
        ctl_ribtc_t ribtc;
    } u;
};
typedef struct ctl ctl_t;

#endif
