"""Session-wide fixtures shared by several suites."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
from broker_fixture import private_broker

from hil.mqtt.settings import MqttSettings


@pytest.fixture(scope="session")
def mosquitto() -> Iterator[MqttSettings]:
    """Settings for a real broker: ``HIL_TEST_MQTT_URL`` if set, else a private
    ``mosquitto`` on a free loopback port (stopped at the end), else skip."""
    url = os.environ.get("HIL_TEST_MQTT_URL")
    if url:
        yield MqttSettings.from_url(url)
        return
    with private_broker("no broker: HIL_TEST_MQTT_URL unset and no /usr/sbin/mosquitto") as b:
        yield b.settings()
