"""The agent's MQTT side: presence + wake-ups, and the live telemetry relay.

The agent itself is synchronous (threads, REST with retries); MQTT is asyncio. Each
piece here owns one thread with its own event loop, so nothing the broker does can
stall a claim, a lease renewal or an upload — and with MQTT disabled none of it runs.

- :class:`AgentLink` keeps the rig's retained presence (``online``/``busy``/``offline``,
  ``lost`` by the broker's will) and turns wake messages into a ``threading.Event`` the
  agent's idle wait watches; the agent still polls (slowly) without one, so a lost wake
  only delays a claim.
- :class:`TelemetryRelay` reads the run process's shared-memory ring
  (:mod:`hil.mqtt.ring`) and hands the samples to a :class:`TelemetryPublisher` in this
  (the agent's) process: the loop's process holds no MQTT thread at all.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from typing import Any

from hil.mqtt.presence import Presence
from hil.mqtt.ring import TelemetryRing
from hil.mqtt.settings import MqttSettings
from hil.mqtt.telemetry import TelemetryPublisher

log = logging.getLogger("hil.agent")


class AgentLink:
    """``link = AgentLink(settings, "rig-1", wake_event).start()``; ``link.close()``."""

    def __init__(self, settings: MqttSettings, rig: str, wake: threading.Event) -> None:
        self.settings = settings
        self.rig = rig
        self.wake = wake
        self.wakes_received = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._presence: Presence | None = None
        self._closing: asyncio.Event | None = None
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def enabled(self) -> bool:
        return self.settings.enabled

    def start(self) -> AgentLink:
        if not self.enabled or self._thread is not None:
            return self
        self._thread = threading.Thread(target=self._main, name="agent-mqtt", daemon=True)
        self._thread.start()
        # Presence.__aenter__ waits up to connect_timeout, then retries in the background.
        self._ready.wait(self.settings.connect_timeout + 2.0)
        return self

    def _main(self) -> None:
        try:
            asyncio.run(self._run())
        except Exception:
            log.exception("agent mqtt: thread failed; going on without MQTT")
        finally:
            self._ready.set()

    async def _run(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._closing = asyncio.Event()
        async with Presence(self.settings, self.rig) as presence:
            self._presence = presence
            self._ready.set()
            waiter = asyncio.create_task(self._closing.wait())
            while not self._closing.is_set():
                getter = asyncio.create_task(presence.next_wake())
                done, _ = await asyncio.wait({getter, waiter}, return_when=asyncio.FIRST_COMPLETED)
                if getter in done:
                    if getter.result() is not None:
                        self.wakes_received += 1
                        self.wake.set()
                else:
                    getter.cancel()
            self._presence = None
        # Leaving Presence published `offline` and disconnected cleanly: no will.

    def _call(self, what: str, make: Any) -> None:
        loop, presence = self._loop, self._presence
        if loop is None or presence is None:
            return
        fut = asyncio.run_coroutine_threadsafe(make(presence), loop)
        try:
            fut.result(timeout=self.settings.connect_timeout)
        except Exception as e:  # presence is advisory; the database is the state of record
            log.warning("agent mqtt: could not publish %s (%s)", what, e)

    def set_busy(self, run_id: str) -> None:
        self._call("busy", lambda p: p.set_busy(run_id))

    def set_online(self) -> None:
        self._call("online", lambda p: p.set_online())

    def close(self) -> None:
        loop, closing, thread = self._loop, self._closing, self._thread
        if loop is not None and closing is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop already ended
                loop.call_soon_threadsafe(closing.set)
        if thread is not None:
            thread.join(self.settings.connect_timeout + 2.0)
        self._thread = None


class TelemetryRelay:
    """Ring (filled by the run's process) → MQTT, from the agent's process."""

    def __init__(
        self,
        settings: MqttSettings,
        run_id: str,
        ring: TelemetryRing,
        *,
        read_period: float = 0.05,
        batch_period: float = 0.1,
    ) -> None:
        self.ring = ring
        self.read_period = read_period
        # every=1: the run's process already decimated; the buffer holds ~ a few
        # seconds of a lockstep run going faster than real time.
        self.publisher = TelemetryPublisher(
            settings, run_id, every=1, batch_period=batch_period, buffer=5000
        )
        self.overrun = 0  # lost in the ring (the relay fell behind the loop)
        self._n = 0  # samples read (overrun ones included: their ticks went by)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> TelemetryRelay:
        if not self.publisher.enabled:
            return self
        self.publisher.start()
        self._thread = threading.Thread(target=self._main, name="telemetry-relay", daemon=True)
        self._thread.start()
        return self

    def _pump(self) -> None:
        rows, lost = self.ring.read()
        self.overrun += lost
        self._n += lost
        if not rows:
            return
        # The loop set its decimation before its first sample; batches carry it, and
        # the n-th sample is the loop's tick n*every, which the publisher then takes.
        every = self.ring.every
        self.publisher.every = every
        for r in rows:
            self.publisher.offer(self._n * every, r)
            self._n += 1

    def _main(self) -> None:
        while not self._stop.wait(self.read_period):
            self._pump()

    def close(self) -> dict[str, Any]:
        """Drain, send the final batch, stop; the run's telemetry accounting.

        ``offered`` counts the samples the loop wrote, so after close
        ``offered == published + dropped`` whatever the broker or the relay did.
        """
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
            self._pump()
        st = self.publisher.close()
        offered = self.ring.written
        return {
            "enabled": self.publisher.enabled,
            "every": self.ring.every,
            "rate_hz": self.ring.rate_hz,
            "offered": offered,
            "published": st.published,
            "dropped": offered - st.published,
            "dropped_ring_overrun": self.overrun,
            "dropped_publisher": st.dropped,
            "batches": st.batches,
            "reconnects": st.reconnects,
            "pacing": "per tick count: one tick in `every` (50 Hz of plant time)",
        }
