/* Names of the runtime's own SET_PARAM indices (RT_PARAM_*, common to every law: the
 * measurement stage of runtime/estimator.h). Host build only, like
 * control/param_names.c: the host reads the one table through libbicycle_core.so
 * (hil/controllers.py) and the strings never cost AVR RAM. */
#include "runtime/estimator.h"

#ifdef HOST_BUILD

#include <stddef.h>

const char *rt_param_name(uint8_t index);

const char *rt_param_name(uint8_t index)
{
    switch (index) {
    case RT_PARAM_FUSE_WC: return "fuse_wc";
    case RT_PARAM_FUSE_KI: return "fuse_ki";
    case RT_PARAM_WHEEL_TF: return "wheel_tf";
    case RT_PARAM_MM_KP: return "mm_kp";
    case RT_PARAM_MM_KI: return "mm_ki";
    case RT_PARAM_MM_REF_MAX: return "mm_ref_max";
    case RT_PARAM_BEMF: return "bemf";
    case RT_PARAM_INCL_TAU: return "incl_tau";
    default: return NULL;
    }
}

#else
/* ISO C forbids an empty translation unit. */
typedef int rt_param_names_avr_unused;
#endif
