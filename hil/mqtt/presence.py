"""Rig liveness: retained presence with a last-will, and the agent's wake inbox.

A :class:`Presence` keeps one connection for the agent's life (reconnecting with
backoff). On every (re)connect it registers the will ``lost`` (retained, QoS 1),
subscribes to its rig's ``wake`` topic and republishes its current state retained, so
a broker restart or a new subscriber always sees the truth. A clean exit publishes
``offline`` retained and disconnects cleanly (the broker then discards the will); a
crash closes the socket without DISCONNECT and the broker publishes ``lost`` at once,
or after ~1.5 keep-alives of silence if the host itself vanished.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
import time
from collections.abc import AsyncIterator

import aiomqtt

from hil.mqtt import topics
from hil.mqtt.client import make_client
from hil.mqtt.payloads import PayloadError, PresencePayload, PresenceState, WakePayload, decode
from hil.mqtt.settings import MqttSettings

log = logging.getLogger(__name__)

_PRESENCE = topics.POLICY[topics.TopicKind.PRESENCE]


class Presence:
    """``async with Presence(settings, "rig-1") as p: await p.set_busy(run_id) ...``"""

    def __init__(
        self,
        settings: MqttSettings,
        rig: str,
        *,
        keepalive: int | None = None,
        backoff: tuple[float, float] = (0.2, 5.0),
        wake_queue: int = 100,
    ) -> None:
        self.settings = settings
        self.rig = topics.check_id(rig, "rig")
        self.topic = topics.presence(rig)
        self.wake_topic = topics.wake(rig)
        self.keepalive = keepalive if keepalive is not None else settings.keepalive
        if self.keepalive < 1:
            raise ValueError(f"keepalive must be >= 1 s, got {self.keepalive!r}")
        self.backoff = backoff
        self._state: PresenceState = "online"
        self._run_id: str | None = None
        self._host = socket.gethostname()
        self._wakes: asyncio.Queue[WakePayload] = asyncio.Queue(maxsize=wake_queue)
        self._client: aiomqtt.Client | None = None
        self._connected = asyncio.Event()
        self._closing = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._since: float | None = None
        self.wakes_dropped = 0

    @property
    def enabled(self) -> bool:
        return self.settings.enabled

    @property
    def state(self) -> PresenceState:
        return self._state

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    async def wait_connected(self, timeout: float) -> bool:
        if not self.enabled:
            return False
        try:
            await asyncio.wait_for(self._connected.wait(), timeout)
        except TimeoutError:
            return False
        return True

    async def __aenter__(self) -> Presence:
        if self.enabled:
            self._task = asyncio.create_task(self._run(), name=f"presence-{self.rig}")
            if not await self.wait_connected(self.settings.connect_timeout):
                log.warning(
                    "presence %s: broker %s not reachable yet; retrying in background",
                    self.rig,
                    self.settings.redacted_url(),
                )
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is None:
            return
        self._closing.set()
        try:
            await asyncio.wait_for(asyncio.shield(self._task), self.settings.connect_timeout)
        except TimeoutError:
            log.warning("presence %s: could not say offline in time", self.rig)
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
                await self._task
        self._task = None

    async def set_busy(self, run_id: str) -> None:
        topics.check_id(run_id, "run_id")
        await self._set("busy", run_id)

    async def set_online(self) -> None:
        await self._set("online", None)

    async def wakes(self) -> AsyncIterator[WakePayload]:
        """Wake messages for this rig, as they arrive (forever; never when disabled)."""
        if not self.enabled:
            return
        while True:
            yield await self._wakes.get()

    async def next_wake(self, timeout: float | None = None) -> WakePayload | None:
        """The next wake message, or None after ``timeout`` s (or when disabled)."""
        if not self.enabled:
            if timeout is not None:
                await asyncio.sleep(timeout)
            return None
        try:
            return await asyncio.wait_for(self._wakes.get(), timeout)
        except TimeoutError:
            return None

    def _payload(self, state: PresenceState) -> bytes:
        return PresencePayload(
            rig=self.rig,
            state=state,
            run_id=self._run_id if state == "busy" else None,
            host=self._host,
            pid=os.getpid(),
            since=self._since,
        ).to_json()

    async def _set(self, state: PresenceState, run_id: str | None) -> None:
        self._state, self._run_id = state, run_id
        client = self._client
        if client is None:
            return  # published on the next (re)connect
        try:
            await client.publish(
                self.topic, self._payload(state), qos=_PRESENCE.qos, retain=_PRESENCE.retain
            )
        except aiomqtt.MqttError as e:
            log.warning(
                "presence %s: could not publish %s (%s); will on reconnect", self.rig, state, e
            )

    async def _run(self) -> None:
        delay = self.backoff[0]
        while not self._closing.is_set():
            self._since = time.time()
            will = aiomqtt.Will(self.topic, self._payload("lost"), qos=1, retain=True)
            try:
                async with make_client(
                    self.settings, f"agent-{self.rig}", will=will, keepalive=self.keepalive
                ) as client:
                    await client.subscribe(self.wake_topic, qos=1)
                    await client.publish(
                        self.topic,
                        self._payload(self._state),
                        qos=_PRESENCE.qos,
                        retain=_PRESENCE.retain,
                    )
                    self._client = client
                    self._connected.set()
                    delay = self.backoff[0]
                    reader = asyncio.create_task(self._read(client))
                    closing = asyncio.create_task(self._closing.wait())
                    done, _ = await asyncio.wait(
                        {reader, closing}, return_when=asyncio.FIRST_COMPLETED
                    )
                    if closing in done:
                        reader.cancel()
                        with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
                            await reader
                        self._client = None
                        self._connected.clear()
                        await client.publish(
                            self.topic,
                            self._payload("offline"),
                            qos=_PRESENCE.qos,
                            retain=_PRESENCE.retain,
                        )
                        return  # leaving the client sends DISCONNECT: no will
                    closing.cancel()
                    reader.result()  # raises the MqttError that ended the reading
            except aiomqtt.MqttError as e:
                log.warning(
                    "presence %s: broker connection lost (%s); retry in %.1f s", self.rig, e, delay
                )
            finally:
                self._client = None
                self._connected.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._closing.wait(), delay)
            delay = min(delay * 2, self.backoff[1])

    async def _read(self, client: aiomqtt.Client) -> None:
        async for message in client.messages:
            try:
                _, payload = decode(message.topic.value, message.payload)  # type: ignore[arg-type]
            except (PayloadError, topics.TopicError) as e:
                log.warning("presence %s: ignoring bad wake message: %s", self.rig, e)
                continue
            if not isinstance(payload, WakePayload):
                continue
            try:
                self._wakes.put_nowait(payload)
            except asyncio.QueueFull:
                self.wakes_dropped += 1
