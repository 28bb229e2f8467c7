from __future__ import annotations

import asyncio

import pytest
from mqtt_helpers import ARRIVAL_TIMEOUT, collect

from hil.mqtt import topics
from hil.mqtt.broker import LocalMosquitto
from hil.mqtt.payloads import TelemetryBatch
from hil.mqtt.settings import MqttSettings
from hil.mqtt.telemetry import TelemetryPublisher, decimation

TICK = 0.0015


def row(tick: int) -> tuple:
    # t encodes the tick so the subscriber can tell exactly which ticks arrived.
    return (tick * TICK, 0.001 * (tick % 7), 0.0, 10.0, 0.1, -0.1, float("nan"), None, 900, 0)


def ticks_of(batches: list[TelemetryBatch]) -> list[int]:
    return [round(s.t / TICK) for b in batches for s in b.samples]


async def run_ticks(tp: TelemetryPublisher, start: int, stop: int, chunk: int = 65) -> int:
    """Play the real-time loop: offer every tick, yield to the event loop now and then."""
    taken = 0
    for tick in range(start, stop):
        taken += tp.offer(tick, row(tick))
        if tick % chunk == 0:
            await asyncio.sleep(0.002)
    return taken


def telemetry_of(payloads: list) -> list[TelemetryBatch]:
    return [p for p in payloads if isinstance(p, TelemetryBatch)]


def test_decimation() -> None:
    assert decimation(0.0015, 50.0) == 13
    assert decimation(0.01, 200.0) == 1
    assert decimation(0.001, 50.0) == 20
    with pytest.raises(ValueError, match="rate_hz"):
        decimation(0.0015, 0.0)
    with pytest.raises(ValueError, match="tick_period"):
        decimation(-1.0, 50.0)


async def test_telemetry_arrives_decimated(mosquitto: MqttSettings, uid: str) -> None:
    sub = await collect(mosquitto, topics.telemetry(uid))
    tp = TelemetryPublisher(mosquitto, uid, tick_period=TICK, rate_hz=50.0, batch_period=0.02)
    assert tp.every == 13
    with tp:
        assert await asyncio.to_thread(tp.wait_connected, ARRIVAL_TIMEOUT)
        taken = await run_ticks(tp, 0, 1300)
    stats = tp.stats
    batches = telemetry_of(await sub.wait_for(lambda ps: any(p.final for p in ps)))
    await sub.stop()

    assert taken == 100
    assert ticks_of(batches) == list(range(0, 1300, 13))
    assert [b.seq for b in batches] == list(range(len(batches)))
    assert len(batches) > 2  # batched over time, not one message at close
    assert all(b.every == 13 for b in batches)
    final = batches[-1]
    assert final.final and final.stats == stats
    assert (stats.offered, stats.published, stats.dropped) == (100, 100, 0)
    assert batches[0].samples[0].lateness is None  # NaN travels as null


async def test_broker_loss_drops_and_recovers(own_broker: LocalMosquitto, uid: str) -> None:
    settings = own_broker.settings()
    tp = TelemetryPublisher(
        settings, uid, every=1, batch_period=0.02, buffer=20, backoff=(0.05, 0.2)
    )
    tp.start()
    try:
        assert await asyncio.to_thread(tp.wait_connected, ARRIVAL_TIMEOUT)
        await run_ticks(tp, 0, 200)

        own_broker.kill()
        async with asyncio.timeout(ARRIVAL_TIMEOUT):
            while tp.connected:
                tp.offer(0, row(0))
                await asyncio.sleep(0.01)
        down_before = tp.stats
        # A burst with no chance for the publisher to run: the bound refuses, offer returns.
        taken = sum(tp.offer(t, row(t)) for t in range(10_000, 15_000))
        assert taken <= tp.buffer
        await run_ticks(tp, 15_000, 16_000)
        down = tp.stats
        assert down.offered - down_before.offered == 6000
        assert down.dropped - down_before.dropped >= 6000 - tp.buffer
        assert down.published == down_before.published

        own_broker.start()
        sub = await collect(settings, topics.telemetry(uid))
        async with asyncio.timeout(ARRIVAL_TIMEOUT):
            while not tp.connected:  # the publisher reconnects on its own
                await asyncio.sleep(0.01)
        before = tp.stats
        await run_ticks(tp, 20_000, 20_400, chunk=5)
    finally:
        final = tp.close()
    batches = telemetry_of(await sub.wait_for(lambda ps: any(p.final for p in ps)))
    await sub.stop()
    arrived = ticks_of(batches)
    assert set(arrived) <= set(range(20_000, 20_400))  # nothing stale replayed
    assert arrived == sorted(arrived)
    assert final.offered - before.offered == 400
    assert len(arrived) == final.published - before.published > 0
    assert batches[-1].final and batches[-1].stats == final
    assert final.reconnects >= 1
    assert final.offered == final.published + final.dropped
    assert final.dropped == tp.dropped >= 6000 - tp.buffer


async def test_closed_port_never_blocks_and_counts(uid: str) -> None:
    from hil.mqtt.broker import free_port

    settings = MqttSettings.from_url(f"mqtt://127.0.0.1:{free_port()}")
    tp = TelemetryPublisher(
        settings, uid, every=2, batch_period=0.01, buffer=10, backoff=(0.02, 0.05)
    )
    with tp:
        taken = sum(tp.offer(t, row(t)) for t in range(1000))
        await run_ticks(tp, 1000, 3000)
        assert not tp.connected
    stats = tp.stats
    assert taken <= 10
    assert stats.offered == 1500
    assert stats.published == 0
    assert stats.dropped == 1500
    assert stats.reconnects >= 1


async def test_bad_rows_are_dropped_not_raised(mosquitto: MqttSettings, uid: str) -> None:
    sub = await collect(mosquitto, topics.telemetry(uid))
    tp = TelemetryPublisher(mosquitto, uid, every=1, batch_period=0.02)
    with tp:
        assert await asyncio.to_thread(tp.wait_connected, ARRIVAL_TIMEOUT)
        assert tp.offer(0, row(0))
        assert tp.offer(1, (1.0, 2.0))  # wrong length: refused later, off the loop
        assert tp.offer(2, (*row(2)[:4], 7.0, *row(2)[5:]))  # duty out of range
        assert not tp.offer(None, row(3))  # type: ignore[arg-type]
        assert tp.offer(4, row(4))
    batches = telemetry_of(await sub.wait_for(lambda ps: any(p.final for p in ps)))
    await sub.stop()
    assert ticks_of(batches) == [0, 4]
    assert batches[-1].stats.dropped == 3
    assert tp.stats.offered == 4 and tp.stats.published == 2


def test_disabled_is_a_no_op() -> None:
    tp = TelemetryPublisher(MqttSettings.disabled(), "run-1", every=1).start()
    assert not tp.offer(0, row(0))
    assert tp.close().offered == 0
    with pytest.raises(ValueError, match="run_id"):
        TelemetryPublisher(MqttSettings.disabled(), "a/b")
