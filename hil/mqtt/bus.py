"""Service / dashboard side: publish validated payloads, watch topics.

Both are no-ops when MQTT is disabled, so callers need no ``if broker:`` branches.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Iterable
from typing import Literal

import aiomqtt

from hil.mqtt import topics
from hil.mqtt.client import make_client
from hil.mqtt.payloads import Payload, PayloadError, decode, topic_for
from hil.mqtt.settings import MqttSettings
from hil.mqtt.topics import Topic, TopicError

log = logging.getLogger(__name__)


class MqttBus:
    """A long-lived publishing connection for the service.

    ``async with MqttBus(settings) as bus: await bus.publish(WakePayload(rig="rig-1"))``
    — topic, QoS and retention come from the payload type (``topics.POLICY``).
    """

    def __init__(self, settings: MqttSettings, role: str = "service") -> None:
        self.settings = settings
        self.role = role
        self._client: aiomqtt.Client | None = None
        self._stack: contextlib.AsyncExitStack | None = None

    @property
    def enabled(self) -> bool:
        return self.settings.enabled

    async def __aenter__(self) -> MqttBus:
        if self.enabled:
            stack = contextlib.AsyncExitStack()
            self._client = await stack.enter_async_context(make_client(self.settings, self.role))
            self._stack = stack
        return self

    async def __aexit__(self, *exc: object) -> None:
        stack, self._stack, self._client = self._stack, None, None
        if stack is not None:
            await stack.aclose()

    async def publish(self, payload: Payload) -> bool:
        """Publish on the payload's own topic; False when disabled.

        Raises ``aiomqtt.MqttError`` when the broker connection is gone (the state of
        record is the database, so the caller may log and carry on).
        """
        if self._client is None:
            return False
        topic = topic_for(payload)
        policy = topics.parse(topic).policy
        await self._client.publish(topic, payload.to_json(), qos=policy.qos, retain=policy.retain)
        return True

    async def clear_retained(self, topic: str) -> bool:
        """Remove a retained message (e.g. a finished campaign's progress)."""
        topics.parse(topic)
        if self._client is None:
            return False
        await self._client.publish(topic, b"", qos=1, retain=True)
        return True


async def watch(
    settings: MqttSettings,
    filters: str | Iterable[str],
    *,
    qos: int = 1,
    on_error: Literal["skip", "raise"] = "skip",
    reconnect: bool = True,
    backoff: tuple[float, float] = (0.2, 5.0),
    ready: asyncio.Event | None = None,
) -> AsyncIterator[tuple[Topic, Payload]]:
    """Yield ``(Topic, payload model)`` for every valid message on ``filters``.

    ``filters`` are topic strings or ``topics.wildcard(kind)`` / ``topics.ALL``.
    Invalid messages are logged and skipped (``on_error="skip"``) or raise
    ``PayloadError``/``TopicError``; empty retained payloads (clears) are skipped.
    ``ready`` is set once subscribed (again after each reconnect). With disabled settings
    the iterator ends at once.
    """
    if not settings.enabled:
        return
    wanted = [filters] if isinstance(filters, str) else list(filters)
    if not wanted:
        raise ValueError("filters: at least one topic filter is needed")
    for f in wanted:
        if not f.startswith(topics.ROOT + "/"):
            raise TopicError(f"filters: {f!r} is not under {topics.ROOT!r}")
    delay = backoff[0]
    while True:
        try:
            async with make_client(settings, "watch") as client:
                for f in wanted:
                    await client.subscribe(f, qos=qos)
                delay = backoff[0]
                if ready is not None:
                    ready.set()
                async for message in client.messages:
                    if not message.payload:
                        continue
                    try:
                        yield decode(message.topic.value, message.payload)  # type: ignore[arg-type]
                    except (PayloadError, TopicError) as e:
                        if on_error == "raise":
                            raise
                        log.warning("watch: skipping message: %s", e)
        except aiomqtt.MqttError as e:
            if ready is not None:
                ready.clear()
            if not reconnect:
                raise
            log.warning("watch: broker connection lost (%s); retry in %.1f s", e, delay)
        await asyncio.sleep(delay)
        delay = min(delay * 2, backoff[1])
