"""Virtual Mega speed: lockstep sim/wall ratio with a 1.5 ms host round trip, and the
real-time mode's CPU use and slips. Prints JSON lines."""

from __future__ import annotations

import json
import os
import re
import resource
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from hil.virtual_mega import LockstepMega, RealtimeMega  # noqa: E402

ECHO = REPO / "firmware" / "build" / "sim_fixtures" / "echo.elf"
TICK = 24_000


def lockstep(ticks: int) -> dict:
    with LockstepMega.start(ECHO) as m:
        m.advance(2 * TICK, rx=[(0, b"\xfe")])  # boot, then stream 12 B per tick
        frame = bytes(range(12))
        n_tx = 0
        t0 = time.perf_counter()
        for _ in range(ticks):
            r = m.advance(TICK, rx=[(0, frame)])  # 12 B in, 12 B frame + 12 B echo out
            n_tx += len(r.tx)
        wall = time.perf_counter() - t0
    sim = ticks * TICK / 16e6
    return {
        "bench": "virtual_mega_lockstep",
        "ticks": ticks,
        "sim_s": sim,
        "wall_s": round(wall, 4),
        "speed_x_realtime": round(sim / wall, 2),
        "per_tick_us": round(wall / ticks * 1e6, 1),
        "tx_bytes": n_tx,
    }


def realtime(seconds: float, quantum_us: int) -> dict:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    m = RealtimeMega.start(ECHO, "--quantum-us", str(quantum_us))
    time.sleep(seconds)
    m.stop()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    status = next(ln for ln in m.status_lines() if ln.startswith("STATUS"))
    fields = dict(re.findall(r"(\w+)=(\d+)", status))
    return {
        "bench": "virtual_mega_realtime",
        "quantum_us": quantum_us,
        "wall_s": seconds,
        "sim_s": int(fields["cycle"]) / 16e6,
        "cpu_fraction": round(cpu / seconds, 3),
        "slips": int(fields["slips"]),
        "slipped_us": int(fields["slipped_us"]),
    }


def main() -> None:
    subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "sim"], check=True)
    print(json.dumps(lockstep(int(os.environ.get("VM_BENCH_TICKS", "4000")))), flush=True)
    for q in (100, 200):
        print(json.dumps(realtime(float(os.environ.get("VM_BENCH_RT_S", "5")), q)), flush=True)


if __name__ == "__main__":
    main()
