"""RIBTC's assembly forward pass (control/ribtc_fwd_avr.c) equals its C definition on the chip.

The firmware bench (firmware/bench/cycles.c) runs, under simavr, the whole output phase
both ways (ribtc_step on the assembly pass, ribtc_step_c on ribtc_fwd_c, each followed
by the adaptation) over the bench's input sequence in four configurations, comparing τ
and every byte of the state after each step; then the pass alone on 3 000 seeded random
states (full-range and small values); then the step's bit-level input conversion
(fx_from_float_p2_fast) against the soft-float fx_from_float_p2. It prints the number
of mismatches; the host runs the C only, so a zero here is what keeps the AVR
bit-identical to the host golden replay (test_ribtc_reference.py).
"""

from __future__ import annotations


def test_ribtc_assembly_forward_pass_matches_c_on_avr(avr_bench_checks: dict[str, int]) -> None:
    assert avr_bench_checks.get("rb_fwd_mismatch") == 0, avr_bench_checks
