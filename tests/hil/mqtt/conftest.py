from __future__ import annotations

import os
import re
from collections.abc import Iterator

import pytest
from broker_fixture import private_broker

from hil.mqtt.broker import LocalMosquitto


@pytest.fixture
def uid(request: pytest.FixtureRequest) -> str:
    """An id unique to this test and process: the shared broker keeps retained state."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "-", request.node.name)[-60:]
    return f"{name}-{os.getpid()}"


@pytest.fixture
def own_broker() -> Iterator[LocalMosquitto]:
    """A private broker this test may kill and restart (the session one must stay up)."""
    with private_broker("no /usr/sbin/mosquitto to start and kill") as broker:
        yield broker
