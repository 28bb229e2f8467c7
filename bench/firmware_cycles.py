"""Cycles per control step of every firmware control law on the ATmega2560.

Builds firmware/bench (an AVR program that runs each law's ctl_step over a fixed,
seeded input sequence and reads Timer1 around every call), runs it under simavr
(cycle-exact for the chip) and prints one JSON line per controller:
{"controller", "min", "median", "max", "max_fraction_of_budget", "steps"}.
Timer1 runs at prescaler 8, so figures are multiples of 8 cycles (resolution 8).

With --profile it runs the -DRB_PROFILE build instead and adds, per RIBTC run, the
max cycles of each phase of ribtc_step (rows "<run>_phase<i>", see ribtc.c RB_MARK).

With --whole [LAW ...] it then runs the real image firmware/build/bicycle_fw.elf in
the virtual Mega (lockstep, scenario "balance", via `hil run`) and prints per law the
whole-period compute cycles the firmware reports in its ACTUATOR frames (from the
Timer1 tick to the duties written: wake-up, receive handling still running at the
tick, sensor read, measurement stage, law, duty map, drive loop), its fraction of
24 000, and the deadline misses.

Usage: .venv/bin/python bench/firmware_cycles.py [--no-build] [--profile] [--whole [LAW ...]]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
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
        if name in ("sizeof_ctl", "fx_mul_mismatch", "rb_recip_mismatch", "rb_fwd_mismatch"):
            meta[name] = value
        elif name == "overhead":
            meta[name] = value * COUNT_CYCLES
        else:
            steps.setdefault(name, []).append(value * COUNT_CYCLES)
    return steps, meta


WHOLE_LAWS = ("pid", "fuzzy", "tsfuzzy", "elman", "ribtc")


def whole_period(laws: tuple[str, ...], scenario: str) -> int:
    """The real image (firmware/build/bicycle_fw.elf) in the virtual Mega, lockstep:
    per law, the ACTUATOR frames' compute cycles (tick to duties written, hal/main.c)
    over a closed-loop run, and the deadline misses. One JSON line per law."""
    rc = 0
    for law in laws:
        out = subprocess.run(
            [
                str(ROOT / ".venv" / "bin" / "hil"),
                "run",
                scenario,
                "--backend",
                "virtual",
                "--mode",
                "lockstep",
                "--controller",
                law,
                "--json",
                "--out",
                str(ROOT / "firmware" / "build" / "bench" / "runs"),
            ],
            capture_output=True,
            text=True,
            timeout=900,
            check=False,
        )
        try:
            m = json.loads(out.stdout)["metrics"]
        except (json.JSONDecodeError, KeyError):
            print(json.dumps({"controller": law, "error": out.stderr[-300:]}))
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
                "ribtc_fwd_asm_vs_c_mismatches": meta.get("rb_fwd_mismatch"),
            }
        )
    )
    checks = ("fx_mul_mismatch", "rb_recip_mismatch", "rb_fwd_mismatch")
    rc = 0 if all(meta.get(c) == 0 for c in checks) else 1
    if args.whole is not None:
        subprocess.run(["make", "-s", "-C", str(ROOT / "firmware"), "avr"], check=True)
        rc |= whole_period(tuple(args.whole) or WHOLE_LAWS, "balance")
    return rc


if __name__ == "__main__":
    sys.exit(main())
