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
    """A long-lived publishing connection for the service, reconnecting on demand.

    ``async with MqttBus(settings) as bus: await bus.publish(WakePayload(rig="rig-1"))``
    — topic, QoS and retention come from the payload type (``topics.POLICY``).

    A lost connection is dropped at the failing publish (which raises) and made again
    by the next publish, at most once per backoff delay (0.2 s doubling to 5 s), so a
    broker that is down costs each publish one quick refusal, never a wait. The broker
    being away at ``__aenter__`` is not an error either: the first publish connects.
    """

    def __init__(
        self,
        settings: MqttSettings,
        role: str = "service",
        *,
        backoff: tuple[float, float] = (0.2, 5.0),
    ) -> None:
        self.settings = settings
        self.role = role
        self.backoff = backoff
        self.reconnects = 0
        self._client: aiomqtt.Client | None = None
        self._stack: contextlib.AsyncExitStack | None = None
        self._delay = backoff[0]
        self._next_try = 0.0
        self._lock = asyncio.Lock()
        self._connected_once = False

    @property
    def enabled(self) -> bool:
        return self.settings.enabled

    @property
    def connected(self) -> bool:
        return self._client is not None

    async def __aenter__(self) -> MqttBus:
        if self.enabled:
            try:
                await self._ensure()
            except aiomqtt.MqttError as e:
                log.warning("bus: broker %s not reachable (%s)", self.settings.redacted_url(), e)
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self._drop()

    async def _ensure(self) -> aiomqtt.Client:
        async with self._lock:
            if self._client is not None:
                return self._client
            now = asyncio.get_running_loop().time()
            if now < self._next_try:
                raise aiomqtt.MqttError("broker unreachable; next try after backoff")
            stack = contextlib.AsyncExitStack()
            try:
                client = await stack.enter_async_context(make_client(self.settings, self.role))
            except aiomqtt.MqttError:
                await stack.aclose()
                self._next_try = now + self._delay
                self._delay = min(self._delay * 2, self.backoff[1])
                raise
            if self._connected_once:
                self.reconnects += 1
            self._connected_once = True
            self._delay = self.backoff[0]
            self._client, self._stack = client, stack
            return client

    async def _drop(self) -> None:
        stack, self._stack, self._client = self._stack, None, None
        if stack is not None:
            with contextlib.suppress(aiomqtt.MqttError, OSError):
                await stack.aclose()

    async def publish(self, payload: Payload) -> bool:
        """Publish on the payload's own topic; False when disabled.

        Raises ``aiomqtt.MqttError`` when the broker cannot be reached (the state of
        record is the database, so the caller may log and carry on).
        """
        if not self.enabled:
            return False
        topic = topic_for(payload)
        policy = topics.parse(topic).policy
        await self._send(topic, payload.to_json(), policy.qos, policy.retain)
        return True

    async def clear_retained(self, topic: str) -> bool:
        """Remove a retained message (e.g. a finished campaign's progress)."""
        topics.parse(topic)
        if not self.enabled:
            return False
        await self._send(topic, b"", 1, True)
        return True

    async def _send(self, topic: str, data: bytes, qos: int, retain: bool) -> None:
        client = await self._ensure()
        try:
            await client.publish(topic, data, qos=qos, retain=retain)
        except aiomqtt.MqttError:
            await self._drop()
            raise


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
