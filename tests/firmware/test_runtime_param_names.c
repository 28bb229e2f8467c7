/* rt_param_name() names the runtime's own SET_PARAM indices for the host (scenario
 * files say `fuse_wc`, not 210): every name must be an index est_set_param knows, and
 * every index it knows must have a name, so the table and the dispatch never drift. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <cmocka.h>

#include <string.h>

#include "runtime/estimator.h"

const char *rt_param_name(uint8_t index); /* runtime/param_names.c, host build only */

static void test_names_match_the_dispatch(void **state)
{
    (void)state;
    int named = 0;
    for (int idx = 0; idx < 256; ++idx) {
        est_t e;
        est_init(&e);
        int known = est_set_param(&e, (uint8_t)idx, 0.0f) != -1;
        const char *n = rt_param_name((uint8_t)idx);
        if (known && !n) fail_msg("runtime index %d has no name", idx);
        if (n && !known) fail_msg("runtime name %s (index %d) is refused as unknown", n, idx);
        if (n) {
            ++named;
            assert_true(strlen(n) > 0);
        }
    }
    assert_int_equal(named, RT_PARAM_LAST - RT_PARAM_FIRST + 1);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_names_match_the_dispatch),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
