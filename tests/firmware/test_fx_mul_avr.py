"""The AVR inline-asm fx_mul (control/fx.h) equals the plain C product on the chip.

The firmware bench (firmware/bench/cycles.c) compares both on edge values and 20 000
seeded random pairs under simavr and prints the mismatch count; the host build uses
the C product only, so a zero here is what makes host and AVR results bit-identical.
"""

from __future__ import annotations


def test_inline_asm_multiply_matches_c_product_on_avr(avr_bench_checks: dict[str, int]) -> None:
    assert avr_bench_checks.get("fx_mul_mismatch") == 0, avr_bench_checks
