from __future__ import annotations

import asyncio
import os
import signal
import sys
from pathlib import Path

import pytest
from mqtt_helpers import ARRIVAL_TIMEOUT, collect

from hil.mqtt import MqttBus, topics
from hil.mqtt.broker import LocalMosquitto
from hil.mqtt.payloads import (
    CampaignProgressPayload,
    PayloadError,
    PresencePayload,
    WakePayload,
)
from hil.mqtt.presence import Presence
from hil.mqtt.settings import MqttSettings

AGENT = Path(__file__).with_name("presence_agent.py")
KEEPALIVE = 2


def states(payloads: list) -> list[str]:
    return [p.state for p in payloads if isinstance(p, PresencePayload)]


async def retained_now(settings: MqttSettings, topic: str) -> list:
    """What a subscriber arriving now gets: the retained message, if any."""
    sub = await collect(settings, topic)
    try:
        return await sub.wait_for(lambda ps: len(ps) >= 1)
    finally:
        await sub.stop()


async def test_new_subscriber_sees_current_state(mosquitto: MqttSettings, uid: str) -> None:
    topic = topics.presence(uid)
    async with Presence(mosquitto, uid, keepalive=KEEPALIVE) as p:
        assert p.connected
        (first,) = await retained_now(mosquitto, topic)
        assert (first.state, first.rig, first.pid) == ("online", uid, os.getpid())

        await p.set_busy("run-7")
        (busy,) = await retained_now(mosquitto, topic)
        assert (busy.state, busy.run_id) == ("busy", "run-7")

        await p.set_online()
        (back,) = await retained_now(mosquitto, topic)
        assert (back.state, back.run_id) == ("online", None)
    (gone,) = await retained_now(mosquitto, topic)
    assert gone.state == "offline"


async def _spawn_agent(settings: MqttSettings, rig: str) -> asyncio.subprocess.Process:
    url = f"mqtt://{settings.host}:{settings.port}"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[3])}
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        str(AGENT),
        url,
        rig,
        str(KEEPALIVE),
        stdin=asyncio.subprocess.PIPE,
        stdout=asyncio.subprocess.PIPE,
        env=env,
    )
    assert proc.stdout is not None
    line = await asyncio.wait_for(proc.stdout.readline(), ARRIVAL_TIMEOUT)
    assert line.strip() == b"ready"
    return proc


async def test_sigkill_publishes_the_will(mosquitto: MqttSettings, uid: str) -> None:
    sub = await collect(mosquitto, topics.presence(uid))
    proc = await _spawn_agent(mosquitto, uid)
    try:
        await sub.wait_for(lambda ps: "online" in states(ps))
        proc.send_signal(signal.SIGKILL)
        assert await proc.wait() == -signal.SIGKILL
        # The kernel closes the dead process's socket, so the will comes at once; the
        # keep-alive (1.5 x KEEPALIVE) bounds it otherwise. Generous on a busy machine.
        payloads = await sub.wait_for(
            lambda ps: "lost" in states(ps), timeout=3 * KEEPALIVE + ARRIVAL_TIMEOUT
        )
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        await sub.stop()
    online = next(p for p in payloads if p.state == "online")
    lost = next(p for p in payloads if p.state == "lost")
    assert online.pid == lost.pid == proc.pid
    assert lost.since == online.since  # the will says since when the agent was up
    (retained,) = await retained_now(mosquitto, topics.presence(uid))
    assert retained.state == "lost"


async def test_clean_exit_says_offline_and_no_will(mosquitto: MqttSettings, uid: str) -> None:
    sub = await collect(mosquitto, topics.presence(uid))
    proc = await _spawn_agent(mosquitto, uid)
    try:
        await sub.wait_for(lambda ps: "online" in states(ps))
        assert proc.stdin is not None and proc.stdout is not None
        proc.stdin.write(b"quit\n")
        await proc.stdin.drain()
        assert await asyncio.wait_for(proc.wait(), ARRIVAL_TIMEOUT) == 0
        assert (await proc.stdout.readline()).strip() == b"bye"
        await sub.wait_for(lambda ps: "offline" in states(ps))
        # A will would be due at once on a socket closed without DISCONNECT, and at the
        # latest after 1.5 keep-alives of silence: wait past that before judging.
        await asyncio.sleep(2 * KEEPALIVE)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        await sub.stop()
    assert states(sub.payloads) == ["online", "offline"]
    (retained,) = await retained_now(mosquitto, topics.presence(uid))
    assert retained.state == "offline"


async def test_wake_reaches_the_agent(mosquitto: MqttSettings, uid: str) -> None:
    async with Presence(mosquitto, uid, keepalive=KEEPALIVE) as p, MqttBus(mosquitto) as bus:
        assert await p.next_wake(timeout=0.05) is None
        assert await bus.publish(WakePayload(rig=uid, run_id="run-1"))
        wake = await p.next_wake(timeout=ARRIVAL_TIMEOUT)
        assert wake is not None and (wake.rig, wake.run_id, wake.reason) == (uid, "run-1", "work")
        # A malformed wake is ignored; the next good one still arrives.
        assert bus._client is not None
        await bus._client.publish(topics.wake(uid), b'{"schema": 1, "rig": 5}', qos=1)
        await bus.publish(WakePayload(rig=uid, reason="cancel", run_id="run-1"))
        wake = await p.next_wake(timeout=ARRIVAL_TIMEOUT)
        assert wake is not None and wake.reason == "cancel"


async def test_presence_survives_a_broker_restart(own_broker: LocalMosquitto, uid: str) -> None:
    settings = own_broker.settings()
    async with Presence(settings, uid, keepalive=KEEPALIVE, backoff=(0.05, 0.2)) as p:
        await p.set_busy("run-3")
        own_broker.kill()
        async with asyncio.timeout(ARRIVAL_TIMEOUT):
            while p.connected:
                await asyncio.sleep(0.01)
        await p.set_online()  # while away: remembered, published on reconnect
        own_broker.start()  # persistence off: the restarted broker knows nothing
        assert await p.wait_connected(ARRIVAL_TIMEOUT)
        (now,) = await retained_now(settings, topics.presence(uid))
        assert now.state == "online"


async def test_watch_skips_or_raises_on_bad_payloads(mosquitto: MqttSettings, uid: str) -> None:
    topic = topics.campaign_progress(uid)
    good = CampaignProgressPayload(campaign_id=uid, state="running", total=3, done=1)
    sub = await collect(mosquitto, topic)
    async with MqttBus(mosquitto) as bus:
        assert bus._client is not None
        await bus._client.publish(topic, b'{"schema": 1, "campaign_id": "x"}', qos=1)
        await bus.publish(good)
        (got,) = await sub.wait_for(lambda ps: len(ps) >= 1)
        assert got == good
        await sub.stop()

        strict = await collect(mosquitto, topic, on_error="raise")
        await bus._client.publish(topic, b'{"schema": 1, "campaign_id": "x"}', qos=1)
        with pytest.raises(PayloadError, match="field 'total': Field required"):
            await asyncio.wait_for(strict.task, ARRIVAL_TIMEOUT)  # type: ignore[arg-type]
        assert await bus.clear_retained(topic)


async def test_disabled_is_a_no_op(uid: str) -> None:
    off = MqttSettings.disabled()
    async with Presence(off, uid) as p, MqttBus(off) as bus:
        assert not p.connected and not await p.wait_connected(0.01)
        await p.set_busy("run-1")
        assert p.state == "busy"
        assert await p.next_wake(timeout=0.0) is None
        assert not await bus.publish(WakePayload(rig=uid))
    from hil.mqtt import watch

    assert [m async for m in watch(off, topics.ALL)] == []
