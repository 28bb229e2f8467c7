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

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_ribtc_adaptation_asm_matches_c_path_on_avr(avr_bench_checks: dict[str, int]) -> None:
    assert avr_bench_checks.get("rb_adapt_mismatch") == 0, avr_bench_checks


def test_ribtc_table_reciprocal_and_v_floor_match_their_references_on_avr(
    avr_bench_checks: dict[str, int],
) -> None:
    # 1/v by the specialised table path vs the generic pseudo-float one, and v's lower
    # limit from the float's bits vs the soft-float definition (counted together)
    assert avr_bench_checks.get("rb_recip_mismatch") == 0, avr_bench_checks


FW = ROOT / "firmware"
ASM_SU = FW / "control" / "ribtc_avr.su"
IMAGE = FW / "build" / "bicycle_fw.elf"


@pytest.mark.skipif(shutil.which("avr-objdump") is None, reason="avr binutils not installed")
def test_asm_stack_frames_in_the_estimate_are_the_pushes_plus_return_address() -> None:
    """The RAM estimate (hil.firmware.memory_report) takes the asm kernels' frames from
    control/ribtc_avr.su: every function of ribtc_avr.S has an entry, each entry is its
    pushes in the image plus the 3-byte return address, and the estimator reads it."""
    from hil.firmware import _stack_usage

    subprocess.run(["make", "-s", "-C", str(FW), "avr"], check=True, capture_output=True)
    entries: dict[str, int] = {}
    for line in ASM_SU.read_text().splitlines():
        fields = line.split("\t")
        if len(fields) >= 2 and fields[1].isdigit():
            entries[fields[0].rsplit(":", 1)[-1]] = int(fields[1])
    nm = subprocess.run(
        ["avr-nm", str(FW / "build" / "avr" / "control" / "ribtc_avr_S.o")],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    defined = {f[2] for f in (ln.split() for ln in nm.splitlines()) if len(f) == 3 and f[1] in "Tt"}
    assert defined and defined == entries.keys()
    dis = subprocess.run(
        ["avr-objdump", "-d", str(IMAGE)], capture_output=True, text=True, check=True
    ).stdout
    pushes: dict[str, int] = {}
    current = None
    for line in dis.splitlines():
        m = re.match(r"^[0-9a-f]+ <([^>]+)>:$", line)
        if m:
            current = m.group(1)
            pushes[current] = 0
        elif current is not None and re.search(r"\tpush\t", line):
            pushes[current] += 1
    for name, frame in entries.items():
        assert frame == pushes[name] + 3, (name, frame, pushes[name])
    seen = _stack_usage(FW / "build" / "avr")
    assert all(seen.get(name) == frame for name, frame in entries.items())
