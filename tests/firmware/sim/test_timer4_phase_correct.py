"""Timer4 in phase-correct PWM 8-bit (the firmware's motor PWM, hal/timers.c) behaves in
the virtual Mega as the ATmega2560 datasheet describes it, probed by the timer4pc
fixture from the CPU side: TCNT4 samples, TOV4/OCF4A/OCF4B interrupt timestamps taken
with Timer1 at clk/1, and an OCR4A write at BOTTOM read back at once.

Datasheet figures: f = 16 MHz / (64 · 510) = 490.2 Hz, i.e. one TOV4 every
64 · 510 = 32 640 cycles; TCNT4 counts 0..255..0, one step per 64 cycles; OCF4x is set
when TCNT4 passes OCR4x counting up (at OCR · 64 cycles after BOTTOM) and counting down
(at (510 − OCR) · 64); OCR4x is double-buffered, updated at TOP."""

from __future__ import annotations

import itertools
import subprocess
from pathlib import Path

import pytest

from hil.virtual_mega import CpuState, LockstepMega

REPO = Path(__file__).resolve().parents[3]
FIXTURE = REPO / "firmware" / "build" / "sim_fixtures" / "timer4pc.elf"
N = 64  # clk/64
PERIOD = N * 510  # 32 640 cycles: 490.2 Hz
OCR_A, OCR_A_NEW, OCR_B = 100, 50, 200

Record = tuple[str, int, int]  # kind, TCNT1, value


@pytest.fixture(scope="module", autouse=True)
def built() -> None:
    subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "sim"], check=True)


def probe(*extra: str) -> list[Record]:
    out = b""
    with LockstepMega.start(FIXTURE, *extra) as m:
        for _ in range(100):
            r = m.advance(24_000)
            out += r.tx_bytes
            if r.state == CpuState.DONE:
                break
    assert r.state == CpuState.DONE
    assert out[:2] == b"T4"
    n = out[2]
    assert len(out) == 3 + 5 * n
    recs = []
    for i in range(n):
        b = out[3 + 5 * i : 8 + 5 * i]
        recs.append((chr(b[0]), b[1] | b[2] << 8, b[3] | b[4] << 8))
    return recs


def unwrap(stamps: list[int]) -> list[int]:
    """TCNT1 wraps every 65 536 cycles; the probes are less than that apart."""
    out, base, prev = [], 0, None
    for s in stamps:
        if prev is not None and s < prev:
            base += 1 << 16
        out.append(base + s)
        prev = s
    return out


def tri(phase: int) -> int:
    return phase if phase <= 255 else 510 - phase


@pytest.fixture(scope="module")
def recs() -> list[Record]:
    return probe()


def test_tcnt4_counts_up_and_down_one_step_per_64_cycles(recs: list[Record]) -> None:
    samples = [(t, v) for k, t, v in recs if k == "S"]
    assert len(samples) == 24
    cycles = unwrap([t for t, _ in samples])
    values = [v for _, v in samples]
    assert cycles[-1] - cycles[0] > 2 * PERIOD  # more than two periods covered
    assert max(values) <= 255 and max(values) > 230 and min(values) < 25
    # One triangle of period 510 timer clocks fits every sample (the TCNT1 and TCNT4
    # reads are a fixed number of cycles apart, absorbed by the phase).
    fits = [
        phi
        for phi in range(PERIOD)
        if all(tri(((c - phi) // N) % 510) == v for c, v in zip(cycles, values, strict=True))
    ]
    assert fits, f"no phase-correct triangle fits the samples {values}"
    assert max(fits) - min(fits) < N  # the phase is pinned to one timer clock


def test_tov4_once_per_510_timer_clocks(recs: list[Record]) -> None:
    tov = unwrap([t for k, t, _ in recs if k == "O"])
    assert len(tov) >= 4
    assert {b - a for a, b in itertools.pairwise(tov)} == {PERIOD}
    assert pytest.approx(490.196, abs=1e-3) == 16e6 / PERIOD


def _offsets(recs: list[Record], kind: str) -> list[tuple[int, int]]:
    """(period index, cycles since that period's TOV4) for each `kind` event."""
    events = [(k, t) for k, t, _ in recs if k != "S"]
    kinds = [k for k, _ in events]
    stamps = unwrap([t for _, t in events])
    out, period, t0 = [], -1, None
    for k, t in zip(kinds, stamps, strict=True):
        if k == "O":
            period, t0 = period + 1, t
        elif k == kind and t0 is not None:
            out.append((period, t - t0))
    return out


def test_ocf4b_matches_counting_up_and_down(recs: list[Record]) -> None:
    offs = _offsets(recs, "B")
    assert len(offs) >= 6
    want = [OCR_B * N, (510 - OCR_B) * N]
    per_period: dict[int, list[int]] = {}
    for p, o in offs:
        per_period.setdefault(p, []).append(o)
    lat = {o - w for os_ in per_period.values() for o, w in zip(os_, want, strict=True)}
    assert len(lat) == 1 and abs(lat.pop()) < 16  # the same two matches in every period


def test_ocr4a_is_double_buffered_and_reads_back_the_buffer(recs: list[Record]) -> None:
    (r,) = [v for k, _, v in recs if k == "R"]
    assert r == OCR_A_NEW  # the CPU reads the buffer it just wrote
    per_period: dict[int, list[int]] = {}
    for p, o in _offsets(recs, "A"):
        per_period.setdefault(p, []).append(o)
    # OCR4A := 50 was written in the TOV4 interrupt of period 1 (the 2nd BOTTOM):
    # period 0 compares with 100 both ways, period 1 still with 100 counting up and
    # with 50 after TOP, period 2 on with 50 both ways.
    want = {
        0: [OCR_A * N, (510 - OCR_A) * N],
        1: [OCR_A * N, (510 - OCR_A_NEW) * N],
        2: [OCR_A_NEW * N, (510 - OCR_A_NEW) * N],
        3: [OCR_A_NEW * N, (510 - OCR_A_NEW) * N],
    }
    lat = set()
    for p, w in want.items():
        assert len(per_period[p]) == 2, per_period
        lat |= {o - x for o, x in zip(per_period[p], w, strict=True)}
    assert len(lat) == 1 and abs(lat.pop()) < 16


def test_simavr_alone_has_no_phase_correct_mode() -> None:
    """Why the harness models the mode itself: libsimavr 1.6's ATmega2560 leaves WGM 1
    empty — TCNT4 reads 0 and TOV4 comes every 64 cycles (here as fast as the ISR can
    take it), no compare match. If a libsimavr update changes this, revisit the model
    (the harness refuses to start when the table entry is no longer empty)."""
    recs = probe("--simavr-timers")
    assert {v for k, _, v in recs if k == "S"} == {0}
    tov = unwrap([t for k, t, _ in recs if k == "O"])
    assert max(b - a for a, b in itertools.pairwise(tov)) < 1000  # chip: 32 640
    assert not [k for k, _, _ in recs if k in "AB"]
