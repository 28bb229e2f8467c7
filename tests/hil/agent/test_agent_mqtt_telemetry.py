"""Live telemetry from the loop's shared-memory ring through the agent's relay.

Real runs (native lockstep, in this process as the writer), a real broker or none.
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

from hil.agent.mqtt import TelemetryRelay
from hil.loop.common import TickRecord
from hil.mqtt import topics, watch
from hil.mqtt.broker import free_port
from hil.mqtt.payloads import TelemetryBatch
from hil.mqtt.ring import TelemetryRing, install
from hil.mqtt.settings import MqttSettings
from hil.mqtt.telemetry import decimation
from hil.runner import run_scenario
from hil.scenario import load_scenario

DURATION_S = 1.0


def _run_with_ring(ring: TelemetryRing | None, out: Path) -> dict:
    install(ring)
    try:
        rec = run_scenario(
            load_scenario("balance", (f"duration={DURATION_S}",)),
            backend="native",
            out_dir=out,
            plots=False,
        )
    finally:
        install(None)
    return rec.metrics


def _expected_offers() -> tuple[int, int]:
    plant = load_scenario("balance", (f"duration={DURATION_S}",)).make_plant()
    every = decimation(plant.params.dt, 50.0)
    ticks = round(DURATION_S / plant.params.dt)
    return every, math.ceil(ticks / every)


def test_broker_down_the_run_goes_on_and_every_sample_is_counted_dropped(
    tmp_path: Path,
) -> None:
    nobody = MqttSettings.from_url(f"mqtt://127.0.0.1:{free_port()}", connect_timeout=0.5)
    ring = TelemetryRing()
    relay = TelemetryRelay(nobody, "run-down", ring).start()
    metrics = _run_with_ring(ring, tmp_path / "with")
    stats = relay.close()
    every, offers = _expected_offers()
    # The same seeded run without telemetry: the loop did exactly the same.
    assert metrics == _run_with_ring(None, tmp_path / "without")
    assert stats["every"] == every
    assert stats["offered"] == offers
    assert stats["published"] == 0
    assert stats["dropped"] == offers


def test_samples_arrive_decimated_and_accounted(tmp_path: Path, mosquitto: MqttSettings) -> None:
    run_id = f"relay-{tmp_path.name}"[-100:]

    async def scenario() -> tuple[list[TelemetryBatch], dict]:
        got: list[TelemetryBatch] = []
        ready = asyncio.Event()

        async def sub() -> None:
            async for _t, p in watch(mosquitto, [topics.telemetry(run_id)], ready=ready):
                assert isinstance(p, TelemetryBatch)
                got.append(p)
                if p.final:
                    return

        task = asyncio.create_task(sub())
        await asyncio.wait_for(ready.wait(), 15)
        ring = TelemetryRing()
        relay = TelemetryRelay(mosquitto, run_id, ring).start()
        assert await asyncio.to_thread(relay.publisher.wait_connected, 15)
        await asyncio.to_thread(_run_with_ring, ring, tmp_path)
        stats = await asyncio.to_thread(relay.close)
        await asyncio.wait_for(task, 15)
        return got, stats

    got, stats = asyncio.run(scenario())
    every, offers = _expected_offers()
    samples = [s for b in got for s in b.samples]
    assert got[-1].final
    assert all(b.every == every for b in got)
    assert stats["offered"] == offers == stats["published"] + stats["dropped"]
    assert len(samples) == stats["published"] > 0
    dt = load_scenario("balance").make_plant().params.dt
    ticks = [round(s.t / dt) for s in samples]
    assert all(k % every == 0 for k in ticks)
    assert ticks == sorted(ticks)


class _State:
    def __init__(self, t: float) -> None:
        self.t, self.theta, self.theta_dot, self.phi_dot = t, 0.1, 0.2, 3.0


def _rec(k: int, miss: bool = False) -> TickRecord:
    return TickRecord(
        start=_State(k * 0.001),  # type: ignore[arg-type]
        end=None,  # type: ignore[arg-type]
        seq=k,
        readings=None,  # type: ignore[arg-type]
        theta_ref=0.0,
        x_ref=0.0,
        duty_lean=0.5,
        duty_drive=0.0,
        deadline_miss=miss,
    )


def test_ring_overrun_loses_the_oldest_and_counts_them() -> None:
    ring = TelemetryRing(capacity=8)
    ring.set_period(0.001)  # 50 Hz -> every 20 ticks
    assert ring.every == 20
    for k in range(20 * 13):
        ring.offer(k, _rec(k, miss=(k == 5)))
    rows, lost = ring.read()
    assert ring.written == 13
    assert lost == 5 and len(rows) == 8
    assert [round(r[0] / 0.001) for r in rows] == [20 * i for i in range(5, 13)]
    assert rows[-1][-1] == 1  # cumulative deadline misses travel with the sample
    assert rows[0][7] is None  # NaN rtt travels as null
    assert ring.read() == ([], 0)
