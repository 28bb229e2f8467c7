"""RIBTC's AVR adaptation kernels (control/ribtc_avr.S) equal the C path on the chip.

The firmware bench (firmware/bench/cycles.c, check_rb_adapt_asm) runs ribtc_adapt (asm
update loops and gradients) and ribtc_adapt_c (the C definition, which the host build
and the golden replay use) from the same state, over the bench's input sequence in
five configurations (amortise 3 included) and over 1 600 seeded random networks (the
last 600 on the split slots' halves of amortise 3), and prints how many
resulting states differ in any byte. Zero is what keeps the AVR bit-identical to the
host implementation.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ELF = ROOT / "firmware" / "build" / "bench" / "cycles.elf"


@pytest.mark.skipif(shutil.which("simavr") is None, reason="simavr not installed")
def test_ribtc_adaptation_asm_matches_c_path_on_avr() -> None:
    subprocess.run(["make", "-s", "-C", str(ROOT / "firmware" / "bench")], check=True)
    out = subprocess.run(
        ["simavr", str(ELF)], capture_output=True, text=True, timeout=300, check=False
    )
    lines = (out.stdout + out.stderr).splitlines()
    hits = [line for line in lines if line.startswith("O:rb_adapt_mismatch ")]
    assert hits, f"bench printed no adaptation check line (rc {out.returncode})"
    assert int(hits[0].split()[1]) == 0
