"""A private Mosquitto for tests (imported by the conftests; not a test module)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import pytest

from hil.mqtt.broker import BrokerError, LocalMosquitto, find_mosquitto


@contextlib.contextmanager
def private_broker(missing_reason: str) -> Iterator[LocalMosquitto]:
    """A ``mosquitto`` of our own on a free loopback port, or skip with the reason."""
    if find_mosquitto() is None:
        pytest.skip(missing_reason)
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
