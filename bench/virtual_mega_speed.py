"""Virtual Mega speed: lockstep sim/wall ratio with a 1.5 ms host round trip, the
harness alone on the real firmware (a recorded PID balance session replayed from
memory, no host in the loop: its CPU time, and whether the replies are byte-identical
to the live run's), and the real-time mode's CPU use and slips. Prints JSON lines."""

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

from hil.virtual_mega import LockstepMega, RealtimeMega, harness_path  # noqa: E402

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


def replay(seconds: float, rounds: int) -> dict:
    """Record every request and reply of a PID balance lockstep run, then feed the
    requests to fresh harnesses in one go; best of `rounds` CPU times."""
    from hil.backends.base import RigConfig
    from hil.backends.virtual_lockstep import VirtualLockstepRig
    from hil.loop.lockstep import run_lockstep
    from hil.scenario import load_scenario

    sent, got = bytearray(), bytearray()
    send, read_exact = LockstepMega._send, LockstepMega._read_exact

    def rec_send(self: LockstepMega, msg: bytes) -> None:
        sent.extend(msg)
        send(self, msg)

    def rec_read(self: LockstepMega, n: int, deadline: float) -> bytes:
        b = read_exact(self, n, deadline)
        got.extend(b)
        return b

    sc = load_scenario("balance")
    LockstepMega._send, LockstepMega._read_exact = rec_send, rec_read  # type: ignore[method-assign]
    try:
        rig = VirtualLockstepRig(REPO / "firmware" / "build" / "bicycle_fw.elf")
        rig.open()
        try:
            rig.configure(RigConfig.from_scenario(sc, controller="pid"))
            res = run_lockstep(rig, sc.make_plant(), round(seconds / sc.dt), stop_on_fall=False)
        finally:
            rig.close()
    finally:
        LockstepMega._send, LockstepMega._read_exact = send, read_exact  # type: ignore[method-assign]
    sent.extend(b"Q")
    argv = [str(harness_path()), "--lockstep", str(rig.firmware)]
    cpu = []
    identical = True
    for _ in range(rounds):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        out = subprocess.run(argv, input=bytes(sent), capture_output=True, check=True).stdout
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu.append((after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime))
        identical &= out == bytes(got)
    requests = rig_requests(bytes(sent))
    return {
        "bench": "virtual_mega_replay",
        "firmware": "bicycle_fw.elf, PID balance",
        "ticks": len(res.builder),
        "requests": requests,
        "harness_cpu_s_best": round(min(cpu), 3),
        "harness_cpu_us_per_request": round(min(cpu) / requests * 1e6, 1),
        "replies_identical_to_live_run": identical,
        "error": res.error,
    }


def rig_requests(stream: bytes) -> int:
    """Number of advance/reset requests in a recorded request stream."""
    n = i = 0
    while i < len(stream):
        op = stream[i]
        if op == ord("A"):
            n_chunks = int.from_bytes(stream[i + 2 : i + 4], "little")
            i += 8
            for _ in range(n_chunks):
                i += 6 + int.from_bytes(stream[i + 4 : i + 6], "little")
            n += 1
        elif op == ord("R"):
            i += 1
            n += 1
        else:  # Q
            i += 1
    return n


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
    print(json.dumps(replay(float(os.environ.get("VM_BENCH_REPLAY_S", "3")), 5)), flush=True)
    for q in (100, 200):
        print(json.dumps(realtime(float(os.environ.get("VM_BENCH_RT_S", "5")), q)), flush=True)


if __name__ == "__main__":
    main()
