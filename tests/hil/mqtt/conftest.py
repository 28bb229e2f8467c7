from __future__ import annotations

import os
import re
from collections.abc import Iterator

import pytest

from hil.mqtt.broker import BrokerError, LocalMosquitto, find_mosquitto


@pytest.fixture
def uid(request: pytest.FixtureRequest) -> str:
    """An id unique to this test and process: the shared broker keeps retained state."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "-", request.node.name)[-60:]
    return f"{name}-{os.getpid()}"


@pytest.fixture
def own_broker() -> Iterator[LocalMosquitto]:
    """A private broker this test may kill and restart (the session one must stay up)."""
    if find_mosquitto() is None:
        pytest.skip("no /usr/sbin/mosquitto to start and kill")
    broker = LocalMosquitto()
    try:
        broker.start()
    except BrokerError as e:
        broker.close()
        pytest.skip(f"could not start a private mosquitto: {e}")
    try:
        yield broker
    finally:
        broker.close()
