"""The virtual Mega's phase-correct PWM model (Timer4, docs/virtual_mega.md "Timer4")
against libsimavr's own handling (`--simavr-timers`): a PID `balance` lockstep session
is recorded once and its requests are fed to both harnesses from memory (CPU time, best
of N; `--stats` counters), the reply streams are compared reply by reply (which moved
and by how many cycles), and the trace digests of PID and fuzzy `balance` runs are
taken with each. Prints JSON lines."""

from __future__ import annotations

import json
import os
import re
import resource
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from hil.virtual_mega import LockstepMega, harness_path  # noqa: E402

FW = REPO / "firmware" / "build" / "bicycle_fw.elf"
MODELS = {"datasheet": (), "simavr": ("--simavr-timers",)}


def record(seconds: float, harness_args: tuple[str, ...] = ()) -> bytes:
    """The request stream of a PID balance lockstep run (ends with 'Q')."""
    from hil.backends.base import RigConfig
    from hil.backends.virtual_lockstep import VirtualLockstepRig
    from hil.loop.lockstep import run_lockstep
    from hil.scenario import load_scenario

    sent = bytearray()
    send = LockstepMega._send

    def rec_send(self: LockstepMega, msg: bytes) -> None:
        sent.extend(msg)
        send(self, msg)

    sc = load_scenario("balance")
    LockstepMega._send = rec_send  # type: ignore[method-assign]
    try:
        rig = VirtualLockstepRig(FW, harness_args=harness_args)
        rig.open()
        try:
            rig.configure(RigConfig.from_scenario(sc, controller="pid"))
            run_lockstep(rig, sc.make_plant(), round(seconds / sc.dt), stop_on_fall=False)
        finally:
            rig.close()
    finally:
        LockstepMega._send = send  # type: ignore[method-assign]
    return bytes(sent) + b"Q"


def replies(stream: bytes) -> list[tuple[int, list[tuple[int, int]], bytes]]:
    """(cycle, [(tx stop-bit cycle, byte)], snapshot) per reply."""
    out, i = [], 0
    while i < len(stream):
        cycle = int.from_bytes(stream[i + 4 : i + 12], "little")
        n_tx = int.from_bytes(stream[i + 16 : i + 20], "little")
        has_regs = stream[i + 2] & 1
        i += 32
        tx = [
            (int.from_bytes(stream[i + 9 * k : i + 9 * k + 8], "little"), stream[i + 9 * k + 8])
            for k in range(n_tx)
        ]
        i += 9 * n_tx
        regs = b""
        if has_regs:
            n = int.from_bytes(stream[i : i + 2], "little")
            regs = stream[i + 2 : i + 2 + n]
            i += 2 + n
        out.append((cycle, tx, regs))
    return out


def feed(stream: bytes, args: tuple[str, ...], rounds: int) -> tuple[bytes, float, dict[str, int]]:
    argv = [str(harness_path()), "--lockstep", "--stats", *args, str(FW)]
    cpu, out, stats = [], b"", {}
    for _ in range(rounds):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        p = subprocess.run(argv, input=stream, capture_output=True, check=True)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu.append((after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime))
        out = p.stdout
        line = next(ln for ln in p.stderr.decode().splitlines() if ln.startswith("STATS"))
        stats = {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", line)}
    return out, min(cpu), stats


def digest(controller: str, seconds: float, args: tuple[str, ...]) -> str:
    from hil.backends.base import RigConfig
    from hil.backends.virtual_lockstep import VirtualLockstepRig
    from hil.loop.lockstep import run_lockstep
    from hil.scenario import load_scenario

    sc = load_scenario("balance")
    rig = VirtualLockstepRig(FW, harness_args=args)
    rig.open()
    try:
        rig.configure(RigConfig.from_scenario(sc, controller=controller))
        res = run_lockstep(rig, sc.make_plant(), round(seconds / sc.dt), stop_on_fall=False)
    finally:
        rig.close()
    return res.builder.build().digest()


def main() -> None:
    subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "avr", "sim"], check=True)
    seconds = float(os.environ.get("TIMER_BENCH_S", "3"))
    rounds = int(os.environ.get("TIMER_BENCH_ROUNDS", "5"))
    stream = record(seconds, MODELS["simavr"])
    res = {}
    for name, args in MODELS.items():
        out, cpu, stats = feed(stream, args, rounds)
        res[name] = (out, cpu, stats)
        requests = len(replies(out))
        print(
            json.dumps(
                {
                    "bench": "timer_model_replay",
                    "model": name,
                    "requests": requests,
                    "harness_cpu_s_best": round(cpu, 3),
                    "harness_cpu_us_per_request": round(cpu / requests * 1e6, 1),
                    **{
                        k: stats[k]
                        for k in ("instructions", "cycles", "sleeps", "timer_runs", "pc_events")
                    },
                    "sleeps_per_24k_cycles": round(stats["sleeps"] * 24_000 / stats["cycles"], 1),
                    "timer_runs_per_24k_cycles": round(
                        stats["timer_runs"] * 24_000 / stats["cycles"], 1
                    ),
                }
            ),
            flush=True,
        )
    a, b = replies(res["simavr"][0]), replies(res["datasheet"][0])
    moved = []
    for k, (ra, rb) in enumerate(zip(a, b, strict=True)):
        if ra != rb:
            dtx = sorted({tb - ta for (ta, _), (tb, _) in zip(ra[1], rb[1], strict=False)})
            same_bytes = [x for _, x in ra[1]] == [x for _, x in rb[1]]
            regs_differ = [hex(0x20 + j) for j in range(len(ra[2])) if ra[2][j] != rb[2][j]][:8]
            moved.append(
                {
                    "reply": k,
                    "tx_shift_cycles": dtx,
                    "same_bytes": same_bytes,
                    "regs_differ": regs_differ,
                }
            )
    print(
        json.dumps(
            {
                "bench": "timer_model_replies",
                "replies": len(a),
                "differ": len(moved),
                "first": moved[:12],
            }
        ),
        flush=True,
    )
    for controller, s in (("pid", 3.0), ("fuzzy", 1.5)):
        d = {name: digest(controller, s, args)[:16] for name, args in MODELS.items()}
        print(
            json.dumps(
                {
                    "bench": "timer_model_digest",
                    "controller": controller,
                    "seconds": s,
                    **d,
                    "equal": len(set(d.values())) == 1,
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
