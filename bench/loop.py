"""HIL loop speed and timing, one JSON line per figure.

- lockstep speed (simulated s per wall s) for `virtual` and `native` (goal ≥ 5× and
  ≥ 500×), through `run_lockstep`; for `virtual` also where a tick's time goes (the
  harness's --stats: simulation, reply, waiting for the host; the host's CPU), the same
  run without the overlap of harness and host (`"overlap": false`), and the aggregate
  of `--parallel` harnesses side by side;
- batched native lockstep (`run_lockstep_batch`, N seeds of `balance` in one loop):
  aggregate speed (all runs' simulated s per wall s), per-run speed and µs per run-tick,
  for each N of `--batch`;
- real-time tick lateness p50/p99/p99.9/max and round trip p50/p99 through the virtual
  Mega's pty, with the scheduling mode that actually ran (goal: lateness p99 ≤ 20 µs,
  no missed period on an idle host);
- `--modes`: bare tick lateness of each scheduling mode (no I/O), to choose the default.

Usage: .venv/bin/python bench/loop.py [--seconds 5] [--controller pid] [--modes]
       [--lockstep-only] [--parallel 2] [--batch 64,256,512] [--batch-seconds 2]
       [--only-native]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import types
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from hil.backends import make_rig
from hil.backends.base import LockstepRig, RigConfig
from hil.backends.virtual_lockstep import PERIOD_CYCLES
from hil.loop.lockstep import run_lockstep
from hil.loop.realtime import RealtimeOptions, run_realtime
from hil.rt import RealtimeSettings, TickScheduler, realtime_context
from hil.scenario import load_scenario


def _us(v: float | None) -> float | None:
    return None if v is None else round(v * 1e6, 1)


def lockstep(backend: str, seconds: float, controller: str, overlap: bool = True) -> dict:
    """One balance run; `overlap=False` runs each period to completion before the host
    goes on (the rig's submit/collect replaced by the one-call default)."""
    sc = load_scenario("balance")
    ticks = round(seconds / sc.dt)
    opts = {"harness_args": ("--stats",)} if backend == "virtual" else {}
    with make_rig(backend, "lockstep", **opts) as rig:
        assert isinstance(rig, LockstepRig)
        if not overlap:
            rig.submit = types.MethodType(LockstepRig.submit, rig)  # type: ignore[method-assign]
            rig.collect = types.MethodType(LockstepRig.collect, rig)  # type: ignore[method-assign]
        rig.configure(RigConfig.from_scenario(sc, controller=controller))
        plant = sc.make_plant()
        c0 = time.process_time()
        t0 = time.perf_counter()
        res = run_lockstep(rig, plant, ticks, stop_on_fall=False)
        wall = time.perf_counter() - t0
        host_cpu = time.process_time() - c0
    n = len(res.builder)
    sim = n * sc.dt
    out: dict = {
        "bench": "lockstep_speed",
        "backend": backend,
        "controller": controller,
        "overlap": overlap,
        "sim_s": sim,
        "wall_s": round(wall, 3),
        "speed_x": round(sim / wall, 2),
        "per_tick_us": round(wall / max(n, 1) * 1e6, 1),
        "host_cpu_us_per_tick": round(host_cpu / max(n, 1) * 1e6, 1),
        # CPU time of this process: on a shared host, the speed the loop itself reaches.
        "cpu_speed_x": round(sim / host_cpu, 2) if host_cpu > 0 else None,
        "error": res.error,
        "load_avg": os.getloadavg()[0],
    }
    st = getattr(rig, "harness_stats", None)
    if st:
        # The harness's whole session (boot, configure and alignment included), per
        # 24 000-cycle period of simulated time.
        periods = st["cycles"] / PERIOD_CYCLES
        awake = st["cycles"] - st["asleep_cycles"]
        out["harness"] = {
            "requests": st["requests"],
            "periods": round(periods),
            "sim_us_per_period": round(st["sim_ns"] / periods / 1e3, 1),
            "reply_us_per_period": round(st["reply_ns"] / periods / 1e3, 1),
            "waiting_for_host_us_per_period": round(st["wait_ns"] / periods / 1e3, 1),
            "cpu_us_per_period": round(st["cpu_ns"] / periods / 1e3, 1),
            "instructions_per_period": round(st["instructions"] / periods),
            "awake_cycles_per_period": round(awake / periods),
            "asleep_cycles_per_period": round(st["asleep_cycles"] / periods),
            "sleep_skips_per_period": round(st["sleeps"] / periods),
            "timer_runs_per_period": round(st["timer_runs"] / periods),
            "ns_per_instruction": round(st["sim_ns"] / max(st["instructions"], 1), 1),
            "simulated_mhz_awake": round(awake / max(st["sim_ns"], 1) * 1e3, 1),
        }
    return out


def parallel(n: int, seconds: float, controller: str) -> dict:
    """`n` virtual lockstep runs side by side (one harness and one host process each)."""
    t0 = time.perf_counter()
    with ProcessPoolExecutor(n) as ex:
        runs = list(ex.map(lockstep, ["virtual"] * n, [seconds] * n, [controller] * n))
    wall = time.perf_counter() - t0  # process start-up and harness boot included
    sim = sum(r["sim_s"] for r in runs)
    return {
        "bench": "lockstep_parallel",
        "backend": "virtual",
        "controller": controller,
        "processes": n,
        "sim_s": sim,
        "wall_s": round(wall, 3),
        "aggregate_speed_x": round(sim / wall, 2),
        "per_run_speed_x": [r["speed_x"] for r in runs],
        "errors": [r["error"] for r in runs if r["error"]],
        "load_avg": os.getloadavg()[0],
    }


def lockstep_batch(n: int, seconds: float, controller: str) -> dict:
    from hil.loop.lockstep_batch import NativeBatch, batch_plant, run_lockstep_batch

    base = load_scenario("balance")
    ticks = round(seconds / base.dt)
    scs = [base.with_overrides([f"seed={s}"]) for s in range(1, n + 1)]
    cfg = RigConfig.from_scenario(base, controller=controller)
    with NativeBatch(n) as b:
        for rig in b.rigs:
            rig.configure(cfg)
        plant = batch_plant(scs)
        t0, c0 = time.perf_counter(), time.process_time()
        res = run_lockstep_batch(b, plant, ticks, stop_on_fall=False)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim = sum(len(r.builder) for r in res) * base.dt
    return {
        "bench": "lockstep_batch_speed",
        "backend": "native",
        "controller": controller,
        "n": n,
        "sim_s_per_run": ticks * base.dt,
        "wall_s": round(wall, 3),
        "speed_x": round(sim / wall, 1),
        "per_run_speed_x": round(sim / wall / n, 2),
        "us_per_run_tick": round(wall / (ticks * n) * 1e6, 2),
        "cpu_speed_x": round(sim / cpu, 1),
        "load_avg": os.getloadavg()[0],
        "errors": sum(r.error is not None for r in res),
    }


def realtime(seconds: float, controller: str) -> dict:
    sc = load_scenario("balance")
    with make_rig("virtual", "realtime") as rig:
        rig.configure(RigConfig.from_scenario(sc, controller=controller))
        res = run_realtime(
            rig, sc, ticks=round(seconds / sc.dt), options=RealtimeOptions(stop_on_fall=False)
        )
    m = res.meta["realtime"]
    lat, rtt = m["lateness"], m["rtt"]
    return {
        "bench": "realtime_virtual",
        "controller": controller,
        "sched_mode": m["sched_mode"],
        "ticks": m["ticks"],
        "lateness_p50_us": _us(lat["p50"]),
        "lateness_p99_us": _us(lat["p99"]),
        "lateness_p999_us": _us(lat["p999"]),
        "lateness_max_us": _us(lat["max"]),
        "lateness_over": m["lateness_over"],
        "skipped_periods": m["skipped_periods"],
        "rtt_p50_us": _us(rtt["p50"]),
        "rtt_p99_us": _us(rtt["p99"]),
        "deadline_misses": m["deadline_misses"],
        "phase_shifts": len(m["phase_shifts_us"]),
        "harness_status": (rig.final_status or [""])[-1],
        "error": res.error,
        "load_avg": os.getloadavg()[0],
    }


def modes(seconds: float) -> list[dict]:
    out = []
    candidates = {
        "sleep": RealtimeSettings(fifo=False, dma_latency=False, spin_s=0.0),
        "sleep+spin": RealtimeSettings.plain(),
        "fifo+sleep+spin": RealtimeSettings(dma_latency=False),
        "fifo+sleep+spin+dma": RealtimeSettings(),
    }
    for name, st in candidates.items():
        with realtime_context(st) as ap:
            s = TickScheduler(1.5e-3, st.spin_s)
            s.start()
            n = round(seconds / 1.5e-3)
            lat = np.array([s.wait().lateness_s for _ in range(n)])
        p50, p99, p999 = np.percentile(lat, [50, 99, 99.9])
        out.append(
            {
                "bench": "tick_mode",
                "asked": name,
                "ran": ap.mode,
                "ticks": n,
                "p50_us": _us(float(p50)),
                "p99_us": _us(float(p99)),
                "p999_us": _us(float(p999)),
                "max_us": _us(float(lat.max())),
                "skipped": s.skipped_total,
                "load_avg": os.getloadavg()[0],
            }
        )
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--controller", default="pid")
    ap.add_argument("--modes", action="store_true")
    ap.add_argument("--lockstep-only", action="store_true", help="skip the real-time run")
    ap.add_argument("--parallel", type=int, default=2, help="virtual harnesses side by side")
    ap.add_argument("--batch", default="64,256,512", help="batch sizes N ('' for none)")
    ap.add_argument("--batch-seconds", type=float, default=2.0)
    ap.add_argument("--only-native", action="store_true", help="native figures only")
    a = ap.parse_args()
    if a.modes:
        for line in modes(a.seconds):
            print(json.dumps(line), flush=True)
        return 0
    print(json.dumps(lockstep("native", a.seconds, a.controller)), flush=True)
    for n in [int(x) for x in a.batch.split(",") if x.strip()]:
        print(json.dumps(lockstep_batch(n, a.batch_seconds, a.controller)), flush=True)
    if a.only_native:
        return 0
    print(json.dumps(lockstep("virtual", a.seconds, a.controller)), flush=True)
    print(json.dumps(lockstep("virtual", a.seconds, a.controller, overlap=False)), flush=True)
    if a.parallel > 1:
        print(json.dumps(parallel(a.parallel, a.seconds, a.controller)), flush=True)
    if not a.lockstep_only:
        print(json.dumps(realtime(a.seconds, a.controller)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
