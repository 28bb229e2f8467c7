"""One place that turns :class:`MqttSettings` into an ``aiomqtt.Client``."""

from __future__ import annotations

from typing import Any

import aiomqtt

from hil.mqtt.settings import MqttSettings


def make_client(
    settings: MqttSettings,
    role: str,
    *,
    will: aiomqtt.Will | None = None,
    keepalive: int | None = None,
    **kwargs: Any,
) -> aiomqtt.Client:
    """An (unconnected) client; enter it with ``async with``. Needs a running loop."""
    if not settings.enabled or settings.host is None:
        raise ValueError("MQTT is disabled (no HIL_MQTT_URL): no client can be made")
    return aiomqtt.Client(
        settings.host,
        settings.port,
        username=settings.username,
        password=settings.password,
        identifier=settings.client_id(role),
        keepalive=keepalive if keepalive is not None else settings.keepalive,
        timeout=settings.connect_timeout,
        will=will,
        **kwargs,
    )
