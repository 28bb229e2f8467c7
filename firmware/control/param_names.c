/* Names of every control-law parameter index, the one table the host reads (through
 * libbicycle_core.so and ctypes) to turn scenario files' parameter names into
 * ctl_set_param indices. Host build only: the robot never needs the strings, and on
 * the AVR they would sit in its 8 KiB of RAM. */
#include "control/controller.h"

#ifdef HOST_BUILD

#include <stddef.h>

const char *ctl_param_name(ctl_id_t id, uint8_t index);

typedef struct {
    uint8_t index;
    const char *name;
} ctl_param_entry_t;

static const ctl_param_entry_t pid_names[] = {
    {0, "kp"}, {1, "ki"}, {2, "kd"}, {3, "i_limit"},
};

/* Singletons out[i][j] at 10 + 3i + j: i indexes e = θ − θ_ref (neg, zero, pos),
 * j indexes θ̇ likewise. */
static const ctl_param_entry_t fuzzy_names[] = {
    {0, "kp"},       {1, "kd"},       {2, "a_th"},     {3, "a_dth"},
    {10, "out_0_0"}, {11, "out_0_1"}, {12, "out_0_2"}, {13, "out_1_0"}, {14, "out_1_1"},
    {15, "out_1_2"}, {16, "out_2_0"}, {17, "out_2_1"}, {18, "out_2_2"},
};

static const ctl_param_entry_t tsfuzzy_names[] = {
    {0, "p_center"}, {1, "p_outer"}, {2, "d_center"},
    {3, "d_outer"},  {4, "a_th"},    {5, "a_dth"},
};

static const ctl_param_entry_t elman_names[] = {
    {0, "kp"}, {1, "kd"}, {2, "th_s"}, {3, "dth_s"}, {4, "ctx"},
};

/* "set" selects the paper's initial values (0 simulation, 1 experimental) and
 * reloads k1, delta and the network: the host sends it before the others. */
static const ctl_param_entry_t ribtc_names[] = {
    {0, "k1"},   {1, "delta"},   {2, "mu_q"}, {3, "mu_m"}, {4, "mu_v"},     {5, "mu_r"},
    {6, "eps"},  {7, "v_floor"}, {8, "set"},  {9, "adapt"}, {10, "amortise"},
};

#define N_OF(a) (sizeof(a) / sizeof((a)[0]))

static const char *lookup(const ctl_param_entry_t *t, size_t n, uint8_t index)
{
    for (size_t i = 0; i < n; ++i)
        if (t[i].index == index) return t[i].name;
    return NULL;
}

/* Name of parameter `index` of law `id`, or NULL when that index is not a parameter
 * (gaps included; NULL for every index past the last). CTL_PARAM_TAU_MAX is common. */
const char *ctl_param_name(ctl_id_t id, uint8_t index)
{
    if (id >= CTL_COUNT) return NULL;
    if (index == CTL_PARAM_TAU_MAX) return "tau_max";
    switch (id) {
    case CTL_PID: return lookup(pid_names, N_OF(pid_names), index);
    case CTL_FUZZY: return lookup(fuzzy_names, N_OF(fuzzy_names), index);
    case CTL_TSFUZZY: return lookup(tsfuzzy_names, N_OF(tsfuzzy_names), index);
    case CTL_ELMAN: return lookup(elman_names, N_OF(elman_names), index);
    case CTL_RIBTC: return lookup(ribtc_names, N_OF(ribtc_names), index);
    default: return NULL;
    }
}

#else
/* ISO C forbids an empty translation unit. */
typedef int ctl_param_names_avr_unused_t;
#endif
