"""Subscriber side used by the MQTT tests: collect validated messages in a task."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field

from hil.mqtt import watch
from hil.mqtt.payloads import Payload
from hil.mqtt.settings import MqttSettings
from hil.mqtt.topics import Topic

# Generous: arrival is what is asserted, never how fast (shared, noisy machine).
ARRIVAL_TIMEOUT = 20.0


@dataclass
class Collector:
    messages: list[tuple[Topic, Payload]] = field(default_factory=list)
    changed: asyncio.Event = field(default_factory=asyncio.Event)
    ready: asyncio.Event = field(default_factory=asyncio.Event)
    task: asyncio.Task[None] | None = None

    @property
    def payloads(self) -> list[Payload]:
        return [p for _, p in self.messages]

    async def wait_for(
        self, pred: Callable[[list[Payload]], bool], timeout: float = ARRIVAL_TIMEOUT
    ) -> list[Payload]:
        async def loop() -> None:
            while not pred(self.payloads):
                self.changed.clear()
                await self.changed.wait()

        await asyncio.wait_for(loop(), timeout)
        return self.payloads

    async def stop(self) -> None:
        if self.task is not None:
            self.task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self.task


async def collect(settings: MqttSettings, *filters: str, **watch_kw) -> Collector:
    """Start collecting on ``filters``; returns once subscribed."""
    c = Collector()

    async def run() -> None:
        async for topic, payload in watch(settings, filters, ready=c.ready, **watch_kw):
            c.messages.append((topic, payload))
            c.changed.set()

    c.task = asyncio.create_task(run())
    await asyncio.wait_for(c.ready.wait(), ARRIVAL_TIMEOUT)
    return c
