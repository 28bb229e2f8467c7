/* ctl_param_name() is the table the host uses to turn parameter names into indices:
 * every index it names must be one ctl_set_param knows, and the first index it does
 * not name must be refused as unknown (-1), so the two never drift apart. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <cmocka.h>

#include <string.h>

#include "control/controller.h"

/* Exported by control/param_names.c (host build only, no header of its own). */
const char *ctl_param_name(ctl_id_t id, uint8_t index);

/* Values covering every law's accepted ranges (flags 0/1, masks, small gains). */
static const float candidates[] = {0.0f, 1.0f, 0.05f, 0.5f, 5.0f};

static int accepted_with_some_value(ctl_id_t id, uint8_t index)
{
    for (size_t k = 0; k < sizeof candidates / sizeof candidates[0]; ++k) {
        ctl_t c;
        ctl_init(&c, id);
        if (ctl_set_param(&c, index, candidates[k]) == 0) return 1;
    }
    return 0;
}

static void test_named_indices_are_accepted(void **state)
{
    (void)state;
    for (int id = 0; id < CTL_COUNT; ++id) {
        int named = 0;
        for (int idx = 0; idx < 256; ++idx) {
            const char *n = ctl_param_name((ctl_id_t)id, (uint8_t)idx);
            if (!n) continue;
            ++named;
            assert_true(strlen(n) > 0);
            ctl_t c;
            ctl_init(&c, (ctl_id_t)id);
            if (ctl_set_param(&c, (uint8_t)idx, 0.5f) == -1)
                fail_msg("%s: named index %d (%s) refused as unknown", ctl_name((ctl_id_t)id),
                         idx, n);
            if (!accepted_with_some_value((ctl_id_t)id, (uint8_t)idx))
                fail_msg("%s: no candidate value accepted for %s", ctl_name((ctl_id_t)id), n);
        }
        assert_true(named >= 2); /* at least one law parameter and tau_max */
    }
}

static void test_first_unnamed_index_is_refused(void **state)
{
    (void)state;
    for (int id = 0; id < CTL_COUNT; ++id) {
        int idx = 0;
        while (idx < 256 && ctl_param_name((ctl_id_t)id, (uint8_t)idx)) ++idx;
        assert_true(idx < 256);
        for (size_t k = 0; k < sizeof candidates / sizeof candidates[0]; ++k) {
            ctl_t c;
            ctl_init(&c, (ctl_id_t)id);
            assert_int_equal(ctl_set_param(&c, (uint8_t)idx, candidates[k]), -1);
        }
    }
}

static void test_names_unique_and_common_tau_max(void **state)
{
    (void)state;
    for (int id = 0; id < CTL_COUNT; ++id) {
        assert_string_equal(ctl_param_name((ctl_id_t)id, CTL_PARAM_TAU_MAX), "tau_max");
        for (int a = 0; a < 256; ++a) {
            const char *na = ctl_param_name((ctl_id_t)id, (uint8_t)a);
            if (!na) continue;
            for (int b = a + 1; b < 256; ++b) {
                const char *nb = ctl_param_name((ctl_id_t)id, (uint8_t)b);
                if (nb && strcmp(na, nb) == 0) fail_msg("duplicate name %s", na);
            }
        }
    }
    assert_null(ctl_param_name(CTL_COUNT, 0));
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_named_indices_are_accepted),
        cmocka_unit_test(test_first_unnamed_index_is_refused),
        cmocka_unit_test(test_names_unique_and_common_tau_max),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
