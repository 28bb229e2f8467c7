"""The firmware bench (firmware/bench/cycles.c) under simavr, run once per session.

Besides its cycle counts it prints the on-chip self-checks ("O:<name> <count>" lines:
fx_mul_mismatch, rb_recip_mismatch, rb_adapt_mismatch, rb_fwd_mismatch), each the number
of results where an AVR implementation (inline or file-scope assembly) differs from its
C definition. One ~10 s run serves every test that reads a check.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCH_ELF = ROOT / "firmware" / "build" / "bench" / "cycles.elf"


@pytest.fixture(scope="session")
def avr_bench_checks() -> dict[str, int]:
    """Self-check name -> mismatch count, from one simavr run of the bench ELF."""
    if shutil.which("simavr") is None:
        pytest.skip("simavr not installed")
    subprocess.run(["make", "-s", "-C", str(ROOT / "firmware" / "bench")], check=True)
    out = subprocess.run(
        ["simavr", str(BENCH_ELF)], capture_output=True, text=True, timeout=300, check=False
    )
    checks: dict[str, int] = {}
    for line in (out.stdout + out.stderr).splitlines():
        parts = line[2:].split() if line.startswith("O:") else []
        if len(parts) == 2 and parts[0].endswith("_mismatch") and parts[1].isdigit():
            checks[parts[0]] = int(parts[1])
    if not checks:
        pytest.fail(f"the bench printed no self-check line (rc {out.returncode})")
    return checks
