"""Loop-side cost of TelemetryPublisher.offer, and the telemetry rate that arrives.

Starts a private mosquitto, plays a 1.5 ms real-time loop (sleep to an absolute
deadline) and prints one JSON line per scenario:

- ``offer_tight``: µs per offer() in a tight loop (decimated ticks and every-tick);
- ``paced``: a paced loop with no publisher, with the broker up, and with it killed:
  per-offer µs percentiles (every call timed), loop lateness percentiles (does the
  publisher thread disturb the loop through the GIL?), samples that arrived at a
  ``mosquitto_sub`` subscriber in another process and the rate achieved;
- ``ring``: the path the agent really uses (docs/mqtt.md): a loop in its own process
  on the real-time scheduler (``hil.rt``: SCHED_FIFO where allowed, sleep-then-spin)
  writes decimated samples into the shared-memory ``TelemetryRing``; this process's
  ``TelemetryRelay`` reads and publishes them. Loop lateness with the relay publishing
  to a live broker against the same loop with nothing reading the ring.

    .venv/bin/python bench/telemetry.py [--seconds 8]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

from hil.mqtt import topics
from hil.mqtt.broker import LocalMosquitto
from hil.mqtt.ring import TelemetryRing
from hil.mqtt.settings import MqttSettings
from hil.mqtt.telemetry import TelemetryPublisher

TICK = 0.0015
ROW = (0.0, 0.01, -0.02, 35.0, 0.2, 0.0, 1.2e-4, 6.0e-4, 1800, 0)


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))] if s else float("nan")


def tight(settings: MqttSettings, every: int, n: int = 200_000) -> dict[str, object]:
    tp = TelemetryPublisher(settings, f"bench-tight-{every}", every=every, buffer=n + 1)
    # Not started: measures only the loop side (modulo, len, append).
    start = time.perf_counter()
    for i in range(n):
        tp.offer(i, ROW)
    elapsed = time.perf_counter() - start
    return {
        "bench": "telemetry",
        "scenario": "offer_tight",
        "every": every,
        "us_per_offer": 1e6 * elapsed / n,
    }


def paced(
    settings: MqttSettings | None,
    broker: LocalMosquitto,
    label: str,
    seconds: float,
    kill_after: float | None,
) -> dict[str, object]:
    run_id = f"bench-{label}"
    sub_out = Path(tempfile.mkdtemp(prefix="bench-telemetry-")) / "sub.txt"
    sub = None
    if settings is not None and shutil.which("mosquitto_sub"):
        with sub_out.open("wb") as out:
            sub = subprocess.Popen(
                [
                    "mosquitto_sub",
                    "-h",
                    broker.host,
                    "-p",
                    str(broker.port),
                    "-t",
                    topics.telemetry(run_id),
                ],
                stdout=out,
                stderr=subprocess.DEVNULL,
            )
        time.sleep(0.3)
    tp = TelemetryPublisher(
        settings or MqttSettings.disabled(),
        run_id,
        tick_period=TICK,
        rate_hz=50.0,
        backoff=(0.1, 1.0),
    )
    tp.start()
    if settings is not None:
        tp.wait_connected(10)
    ticks = int(seconds / TICK)
    offer_us: list[float] = []
    late_us: list[float] = []
    perf = time.perf_counter_ns
    t0 = time.perf_counter() + 0.01
    killed = False
    for k in range(ticks):
        deadline = t0 + k * TICK
        now = time.perf_counter()
        if deadline > now:
            time.sleep(deadline - now)
        late_us.append(1e6 * (time.perf_counter() - deadline))
        a = perf()
        tp.offer(k, ROW)
        offer_us.append((perf() - a) / 1e3)
        if kill_after is not None and not killed and k * TICK >= kill_after:
            broker.kill()
            killed = True
    stats = tp.close()
    if killed:
        broker.start()
    arrived = 0
    if sub is not None:
        time.sleep(0.3)
        sub.terminate()
        sub.wait(5)
        for line in sub_out.read_text().splitlines():
            arrived += len(json.loads(line)["samples"])
    decimated = [x for i, x in enumerate(offer_us) if i % tp.every == 0]
    skipped = [x for i, x in enumerate(offer_us) if i % tp.every]
    up_seconds = kill_after if kill_after is not None else seconds
    return {
        "bench": "telemetry",
        "scenario": "paced",
        "label": label,
        "seconds": seconds,
        "ticks": ticks,
        "every": tp.every,
        "offer_us_taken_p50": pct(decimated, 0.5),
        "offer_us_taken_p99": pct(decimated, 0.99),
        "offer_us_taken_max": max(decimated),
        "offer_us_skipped_p50": pct(skipped, 0.5),
        "offer_us_skipped_max": max(skipped),
        "lateness_us_p50": pct(late_us, 0.5),
        "lateness_us_p99": pct(late_us, 0.99),
        "lateness_us_p999": pct(late_us, 0.999),
        "lateness_us_max": max(late_us),
        "offered": stats.offered,
        "published": stats.published,
        "dropped": stats.dropped,
        "batches": stats.batches,
        "reconnects": stats.reconnects,
        "arrived": arrived,
        "arrived_rate_hz_while_up": arrived / up_seconds if sub is not None else None,
    }


def _ring_loop(ring: TelemetryRing, seconds: float, out: mp.Queue) -> None:
    """Child process: the real-time loop's side, offering every tick as runs do."""
    from hil.rt.scheduler import RealtimeSettings, TickScheduler, realtime_context

    state = SimpleNamespace(t=0.0, theta=0.01, theta_dot=-0.02, phi_dot=35.0)
    rec = SimpleNamespace(
        start=state,
        duty_lean=0.2,
        duty_drive=0.0,
        lateness=1.2e-4,
        rtt=6e-4,
        fw_cycles=9000,
        deadline_miss=False,
    )
    ring.set_period(TICK)
    late: list[float] = []
    with realtime_context(RealtimeSettings()) as applied:
        sched = TickScheduler(TICK)
        sched.start()
        for k in range(int(seconds / TICK)):
            tick = sched.wait()
            late.append(1e6 * tick.lateness_s)
            state.t = k * TICK
            ring.offer(k, rec)
        mode = applied.mode
    out.put({"late": late, "mode": mode, "written": ring.written})


def ring(settings: MqttSettings | None, label: str, seconds: float) -> dict[str, object]:
    from hil.agent.mqtt import TelemetryRelay

    r = TelemetryRing()
    relay = TelemetryRelay(settings, f"bench-ring-{label}", r).start() if settings else None
    ctx = mp.get_context("spawn")
    q: mp.Queue = ctx.Queue()
    child = ctx.Process(target=_ring_loop, args=(r, seconds, q))
    child.start()
    res = q.get(timeout=seconds + 60)
    child.join(10)
    published = dropped = None
    if relay is not None:
        acct = relay.close()  # drains what the loop wrote last, sends the final batch
        published, dropped = acct["published"], acct["dropped"]
    late = res["late"]
    return {
        "bench": "telemetry",
        "scenario": "ring",
        "label": label,
        "sched_mode": res["mode"],
        "ticks": len(late),
        "written": res["written"],
        "published": published,
        "dropped": dropped,
        "lateness_us_p50": pct(late, 0.5),
        "lateness_us_p99": pct(late, 0.99),
        "lateness_us_p999": pct(late, 0.999),
        "lateness_us_max": max(late),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0)
    args = ap.parse_args()
    with LocalMosquitto() as broker:
        up = broker.settings()
        for every in (13, 1):
            print(json.dumps(tight(up, every)), flush=True)
        print(json.dumps(paced(None, broker, "no-publisher", args.seconds, None)), flush=True)
        print(json.dumps(paced(up, broker, "broker-up", args.seconds, None)), flush=True)
        print(
            json.dumps(paced(up, broker, "broker-killed-midway", args.seconds, args.seconds / 2)),
            flush=True,
        )
        print(json.dumps(ring(None, "no-relay", args.seconds)), flush=True)
        print(json.dumps(ring(up, "relay-broker-up", args.seconds)), flush=True)


if __name__ == "__main__":
    main()
