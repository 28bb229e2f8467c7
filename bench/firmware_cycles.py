"""Cycles per control step of every firmware control law on the ATmega2560.

Builds firmware/bench (an AVR program that runs each law's ctl_step over a fixed,
seeded input sequence and reads Timer1 around every call), runs it under simavr
(cycle-exact for the chip) and prints one JSON line per controller:
{"controller", "min", "median", "max", "max_fraction_of_budget", "steps"}.
Timer1 runs at prescaler 8, so figures are multiples of 8 cycles (resolution 8).

With --profile it runs the -DRB_PROFILE build instead and adds, per RIBTC run, the
max cycles of each phase of ribtc_step (rows "<run>_phase<i>", see ribtc.c RB_MARK).

With --whole [LAW ...] it then runs the real image firmware/build/bicycle_fw.elf in
the virtual Mega (lockstep, scenario "balance", in process, this tree's hil) and prints
per law the whole-period busy cycles the firmware reports in its ACTUATOR frames (from
the Timer1 tick to the end of the adaptation: wake-up and any lateness, sensor read,
measurement stage, law, duty map, drive loop, report, adaptation), its fraction of
24 000, and the deadline misses; then it runs the -DRT_PROFILE build of the same
image (firmware/build/prof/) and prints the per-period breakdown (tick -> seen, each
phase, the law net of the ISRs that interrupted it, ISR counts, the RX drain, the
main-loop work per period). The profile image's stamps cost a few hundred cycles a
period, so its busy figure is a little above the plain image's. --no-breakdown skips it.

Usage: .venv/bin/python bench/firmware_cycles.py [--no-build] [--profile] [--whole [LAW ...]]
       [--no-breakdown]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # this tree's hil, not an installed copy
    sys.path.insert(0, str(ROOT))
ELF = ROOT / "firmware" / "build" / "bench" / "cycles.elf"
ELF_PROFILE = ELF.with_name("cycles_prof.elf")
BUDGET_CYCLES = 24_000  # 1.5 ms at 16 MHz
COUNT_CYCLES = 8  # Timer1 prescaler of the bench program


def parse(lines: list[str]) -> tuple[dict[str, list[int]], dict[str, int]]:
    """Split simavr console lines ("O:<name> <count>") into per-law cycle lists."""
    steps: dict[str, list[int]] = {}
    meta: dict[str, int] = {}
    for line in lines:
        if not line.startswith("O:"):
            continue
        parts = line[2:].split()
        if len(parts) != 2:
            continue
        name, value = parts[0], int(parts[1])
        if name in (
            "sizeof_ctl",
            "fx_mul_mismatch",
            "rb_recip_mismatch",
            "rb_adapt_mismatch",
            "rb_fwd_mismatch",
        ):
            meta[name] = value
        elif name == "overhead":
            meta[name] = value * COUNT_CYCLES
        else:
            steps.setdefault(name, []).append(value * COUNT_CYCLES)
    return steps, meta


WHOLE_LAWS = ("pid", "fuzzy", "tsfuzzy", "elman", "ribtc")
FIRMWARE_DIR = ROOT / "firmware"
IMAGE = FIRMWARE_DIR / "build" / "bicycle_fw.elf"
PROFILE_IMAGE = FIRMWARE_DIR / "build" / "prof" / "bicycle_fw.elf"
RUNS_DIR = FIRMWARE_DIR / "build" / "bench" / "runs"

# The -DRT_PROFILE image (hal/main.c) publishes each period's phase boundaries, as
# cycles since its Timer1 tick, to registers of the unused Timers 0, 2, 3 and 5 at the
# end of the period; the lockstep register snapshot at the end of each window reads
# them. Name: (data-space address, bytes).
PROFILE_REGISTERS: dict[str, tuple[int, int]] = {
    "seen": (0x96, 2),  # ICR3: the main loop saw the tick
    "law": (0x94, 2),  # TCNT3: ctl_step entered (after supervisor, raw->SI, estimator)
    "law_end": (0x98, 2),  # OCR3A: ctl_step returned
    "step": (0x124, 2),  # TCNT5: rt_step returned (duty map, drive loop, quantisation)
    "pwm": (0x9A, 2),  # OCR3B: duties written and read back
    "report": (0x9C, 2),  # OCR3C: rt_report returned (ACTUATOR and any FAULT queued)
    "end": (0x128, 2),  # OCR5A: rt_adapt returned = the ACTUATOR's busy `cycles`
    "drain0": (0x12C, 2),  # OCR5C: start of the latest drain that completed a frame (int16)
    "drain1": (0x12A, 2),  # OCR5B: its end (int16; negative: before the tick)
    "period": (0x126, 2),  # ICR5: the period's tick, low 15 bits; 0xFFFF while written
    "isr_rx": (0x4A, 1),  # GPIOR1: RX ISRs during the busy period
    "isr_tx": (0x4B, 1),  # GPIOR2: UDRE ISRs during the busy period
    "law_isr_rx": (0x47, 1),  # OCR0A: ... of them during ctl_step
    "law_isr_tx": (0x48, 1),  # OCR0B
    "adapt_isr_rx": (0xB3, 1),  # OCR2A: ... during rt_adapt
    "adapt_isr_tx": (0xB4, 1),  # OCR2B
}
# Cycles per ISR of the profile build, counted from hal/uart.c's assembly (interrupt
# response 5 + vector jmp 3 + body + reti 5, incl. the 5-cycle profile counter):
# RX of a non-error byte, UDRE sending a byte.
ISR_RX_CYCLES = 66
ISR_TX_CYCLES = 53


def build_profile_image() -> Path:
    subprocess.run(
        [
            "make",
            "-s",
            "-C",
            str(FIRMWARE_DIR),
            "BUILD=build/prof",
            "BUILD_ID=prof",
            "AVR_DEFS=-DRT_PROFILE",
            "build/prof/bicycle_fw.elf",
        ],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    return PROFILE_IMAGE


def _s16(v: int) -> int:
    return v - 0x10000 if v >= 0x8000 else v


def run_image(
    law: str, scenario: str, firmware: Path, profile: bool
) -> tuple[dict[str, Any], list[dict[str, int]]]:
    """One lockstep run of `firmware` with `law`: its metrics and, with `profile`, the
    RT_PROFILE record of every period whose stamps a window's snapshot caught."""
    from hil.backends.base import Rig
    from hil.backends.virtual_lockstep import VirtualLockstepRig
    from hil.runner import run_scenario

    rows: dict[int, dict[str, int]] = {}

    def hook(rig: Rig) -> None:
        assert isinstance(rig, VirtualLockstepRig)
        # Every reply passes through _collect (the one-shot _advance and the loop's
        # overlapped submit/collect alike); only period requests ask for registers.
        collect = rig._collect

        def recorded() -> Any:
            res, received = collect()
            if res.regs is not None:
                r = {
                    k: res.regs.reg(a, w) for k, a_w in PROFILE_REGISTERS.items() for a, w in [a_w]
                }
                if r["period"] != 0xFFFF:
                    r["bytes_out"] = len(res.tx)
                    rows.setdefault(r["period"], r)
            return res, received

        rig._collect = recorded  # type: ignore[method-assign]

    rec = run_scenario(
        scenario,
        backend="virtual",
        mode="lockstep",
        controller=law,
        out_dir=RUNS_DIR,
        firmware=firmware,
        on_rig=hook if profile else None,
        plots=False,
    )
    if rec.verdict.outcome == "error":
        raise RuntimeError(f"{law}: {rec.verdict.reasons}")
    # Skip the periods before ARM (no law ran: ctl_step never entered).
    return rec.metrics, [r for r in rows.values() if r["law_end"] != 0]


def _stats(values: list[int]) -> dict[str, float]:
    return {
        "min": min(values),
        "mean": round(statistics.fmean(values), 1),
        "median": statistics.median(values),
        "max": max(values),
    }


def breakdown(rows: list[dict[str, int]]) -> dict[str, Any]:
    """Per-period phases of the RT_PROFILE image: where the busy time goes."""
    parts: dict[str, list[int]] = {}

    def add(name: str, v: int) -> None:
        parts.setdefault(name, []).append(v)

    for r in rows:
        isr_law = ISR_RX_CYCLES * r["law_isr_rx"] + ISR_TX_CYCLES * r["law_isr_tx"]
        isr_adapt = ISR_RX_CYCLES * r["adapt_isr_rx"] + ISR_TX_CYCLES * r["adapt_isr_tx"]
        isr_busy = ISR_RX_CYCLES * r["isr_rx"] + ISR_TX_CYCLES * r["isr_tx"]
        drain = _s16(r["drain1"]) - _s16(r["drain0"])
        add("busy (ACTUATOR cycles)", r["end"])
        add("tick -> seen (wake-up, lateness)", r["seen"])
        add("seen -> ctl_step (supervisor, raw->SI, estimator)", r["law"] - r["seen"])
        add("ctl_step (law output phase)", r["law_end"] - r["law"])
        add("  of which ISRs", isr_law)
        add("rt_step after the law (duty map, drive loop, quantisation)", r["step"] - r["law_end"])
        add("PWM write + readback", r["pwm"] - r["step"])
        add("rt_report (ACTUATOR, FAULT encode + queue)", r["report"] - r["pwm"])
        add("rt_adapt (law adaptation phase)", r["end"] - r["report"])
        add("  of which ISRs", isr_adapt)
        add(
            "law net of ISRs (ctl_step + rt_adapt)",
            r["law_end"] - r["law"] - isr_law + r["end"] - r["report"] - isr_adapt,
        )
        add("ISRs in the busy period (cycles)", isr_busy)
        add("RX ISRs in the busy period", r["isr_rx"])
        add("UDRE ISRs in the busy period", r["isr_tx"])
        add("RX drain of the latest frame (decode + dispatch)", drain)
        add("RX drain start, since the tick (<0: before it)", _s16(r["drain0"]))
        add("main-loop work per period (busy - lateness + drain)", r["end"] - r["seen"] + drain)
    return {name: _stats(v) for name, v in parts.items()}


def whole_period(laws: tuple[str, ...], scenario: str, profile: bool = True) -> int:
    """The real image in the virtual Mega, lockstep: per law, the ACTUATOR frames'
    busy cycles (tick to end of the adaptation, hal/main.c) over a closed-loop run,
    the deadline misses, and (with `profile`) the per-period breakdown from the
    -DRT_PROFILE image. One JSON line per law, then the breakdown table."""
    subprocess.run(
        ["make", "-s", "-C", str(FIRMWARE_DIR), "avr"], check=True, stdout=subprocess.DEVNULL
    )
    prof_elf = build_profile_image() if profile else None
    rc = 0
    for law in laws:
        try:
            m, _ = run_image(law, scenario, IMAGE, profile=False)
        except RuntimeError as e:
            print(json.dumps({"controller": law, "error": str(e)[-300:]}))
            rc = 1
            continue
        row = {
            "controller": law,
            "whole_period_max": m.get("fw_cycles_max"),
            "whole_period_median": m.get("fw_cycles_median"),
            "max_fraction_of_budget": round(m["fw_cycles_max"] / BUDGET_CYCLES, 3)
            if m.get("fw_cycles_max") is not None
            else None,
            "deadline_misses": m.get("deadline_misses"),
            "lean_rmse_deg": m.get("lean_rmse_deg"),
            "scenario": scenario,
        }
        print(json.dumps(row))
        if prof_elf is None:
            continue
        pm, rows = run_image(law, scenario, prof_elf, profile=True)
        table = breakdown(rows)
        print(
            json.dumps(
                {
                    "controller": law,
                    "profile_image_busy_max": pm.get("fw_cycles_max"),
                    "profile_image_busy_median": pm.get("fw_cycles_median"),
                    "profiled_periods": len(rows),
                    "breakdown": table,
                }
            )
        )
        print(f"  {law}: per-period breakdown, RT_PROFILE image ({len(rows)} periods), cycles")
        print(f"  {'':62s} {'min':>7s} {'mean':>7s} {'median':>7s} {'max':>7s}")
        for name, st in table.items():
            print(
                f"  {name:62s} {st['min']:7.0f} {st['mean']:7.0f} {st['median']:7.0f} "
                f"{st['max']:7.0f}"
            )
    return rc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-build", action="store_true", help="use the existing ELF")
    ap.add_argument("--profile", action="store_true", help="per-phase RIBTC maxima")
    ap.add_argument(
        "--whole",
        nargs="*",
        metavar="LAW",
        help="also run the real image in the virtual Mega (lockstep 'balance') for these "
        f"laws (none given: {' '.join(WHOLE_LAWS)}) and print the whole-period cycles",
    )
    ap.add_argument(
        "--no-breakdown",
        action="store_true",
        help="with --whole: skip the -DRT_PROFILE run and its per-period breakdown",
    )
    args = ap.parse_args()
    elf = ELF_PROFILE if args.profile else ELF
    if not args.no_build:
        target = ["profile"] if args.profile else []
        subprocess.run(["make", "-s", "-C", str(ROOT / "firmware" / "bench"), *target], check=True)
    out = subprocess.run(
        ["simavr", str(elf)], capture_output=True, text=True, timeout=300, check=False
    )
    lines = (out.stdout + out.stderr).splitlines()
    if not any(line.startswith("O:end") for line in lines):
        print(json.dumps({"error": "bench did not finish", "rc": out.returncode}))
        return 1
    steps, meta = parse(lines)
    for name, cyc in steps.items():
        row = {
            "controller": name,
            "min": min(cyc),
            "median": statistics.median(cyc),
            "max": max(cyc),
            "max_fraction_of_budget": round(max(cyc) / BUDGET_CYCLES, 3),
            "steps": len(cyc),
            "resolution_cycles": COUNT_CYCLES,
        }
        print(json.dumps(row))
    print(
        json.dumps(
            {
                "sizeof_ctl_t_bytes": meta.get("sizeof_ctl"),
                "timer_read_overhead": meta.get("overhead"),
                "fx_mul_asm_vs_c_mismatches": meta.get("fx_mul_mismatch"),
                "ribtc_recip_avr_vs_ref_mismatches": meta.get("rb_recip_mismatch"),
                "ribtc_adapt_asm_vs_c_mismatches": meta.get("rb_adapt_mismatch"),
                "ribtc_fwd_asm_vs_c_mismatches": meta.get("rb_fwd_mismatch"),
            }
        )
    )
    checks = ("fx_mul_mismatch", "rb_recip_mismatch", "rb_adapt_mismatch", "rb_fwd_mismatch")
    rc = 0 if all(meta.get(k) == 0 for k in checks) else 1
    if args.whole is not None:
        rc |= whole_period(tuple(args.whole) or WHOLE_LAWS, "balance", not args.no_breakdown)
    return rc


if __name__ == "__main__":
    sys.exit(main())
