"""The AVR inline-asm fx_mul (control/fx.h) equals the plain C product on the chip.

The firmware bench (firmware/bench/cycles.c) compares both on edge values and 20 000
seeded random pairs under simavr and prints the mismatch count; the host build uses
the C product only, so a zero here is what makes host and AVR results bit-identical.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ELF = ROOT / "firmware" / "build" / "bench" / "cycles.elf"


@pytest.mark.skipif(shutil.which("simavr") is None, reason="simavr not installed")
def test_inline_asm_multiply_matches_c_product_on_avr() -> None:
    subprocess.run(["make", "-s", "-C", str(ROOT / "firmware" / "bench")], check=True)
    out = subprocess.run(
        ["simavr", str(ELF)], capture_output=True, text=True, timeout=120, check=False
    )
    lines = (out.stdout + out.stderr).splitlines()
    hits = [line for line in lines if line.startswith("O:fx_mul_mismatch ")]
    assert hits, f"bench printed no self-test line (rc {out.returncode})"
    assert int(hits[0].split()[1]) == 0
