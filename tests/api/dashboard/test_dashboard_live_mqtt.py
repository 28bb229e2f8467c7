"""The run page's live stream carries the agents' MQTT telemetry: a real `hil serve`
with `HIL_MQTT_URL` on a real Mosquitto, telemetry published on the run's topic the way
an agent's relay does, read back as server-sent events through the service's bridge."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Iterator

import pytest
from served import Served, live_events

from hil.mqtt.bus import MqttBus
from hil.mqtt.payloads import TelemetryBatch, TelemetrySample, TelemetryStats
from hil.mqtt.settings import MqttSettings

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def served_mqtt(
    tmp_path_factory: pytest.TempPathFactory, mosquitto: MqttSettings
) -> Iterator[tuple[Served, MqttSettings]]:
    url = f"mqtt://{mosquitto.host}:{mosquitto.port}"
    s = Served(tmp_path_factory.mktemp("served-mqtt"), mqtt_url=url)
    try:
        yield s, mosquitto
    finally:
        s.close()


def _batch(run_id: int, seq: int, t0: float) -> TelemetryBatch:
    samples = [
        TelemetrySample(
            t=t0 + 0.02 * i,
            theta=0.01 * (i + 1),  # rad
            theta_dot=0.0,
            phi_dot=1.0,
            duty_lean=0.1 * (i + 1),
            duty_drive=0.0,
            lateness=None,
            rtt=None,
            fw_cycles=9000,
            deadline_misses=0,
        )
        for i in range(3)
    ]
    stats = TelemetryStats(
        offered=3 * (seq + 1), published=3 * seq, dropped=0, batches=seq, reconnects=0
    )
    return TelemetryBatch(run_id=str(run_id), seq=seq, every=13, samples=samples, stats=stats)


def test_live_stream_forwards_mqtt_telemetry(served_mqtt: tuple[Served, MqttSettings]) -> None:
    served, mqtt = served_mqtt
    # A virtual-back-end run stays queued (this service has only a native rig), so the
    # stream stays open while we publish as a rig agent would.
    created = served.post(
        "/campaigns",
        {
            "definition": {"name": "live-mqtt", "scenarios": ["balance"], "controllers": ["pid"]},
            "backend": "virtual",
        },
    )
    run_id = served.get(f"/runs?campaign_id={created['id']}")["items"][0]["id"]
    published = threading.Event()
    seen_samples = threading.Event()

    async def publish() -> None:
        async with MqttBus(mqtt) as bus:
            seq = 0
            # Until the stream has shown samples (its broker subscription may still be
            # settling when the first batch goes out), bounded in count.
            while not seen_samples.is_set() and seq < 100:
                await bus.publish(_batch(run_id, seq, 0.1 * seq))
                seq += 1
                await asyncio.sleep(0.1)
        published.set()

    def start_publisher() -> None:
        threading.Thread(target=lambda: asyncio.run(publish()), daemon=True).start()

    def on_event(kind: str, data: dict) -> None:
        if kind == "samples" and not seen_samples.is_set():
            seen_samples.set()
            served.post(f"/runs/{run_id}/cancel", {})

    ev = live_events(served, run_id, "end", start_publisher, on_event=on_event)
    kinds = [k for k, _ in ev]
    assert "samples" in kinds, kinds
    first = next(d for k, d in ev if k == "samples")
    assert first["duty_lean"] == pytest.approx([0.1, 0.2, 0.3])
    assert first["theta_deg"] == pytest.approx([0.5729578, 1.1459156, 1.7188734])
    assert ev[-1] == ("end", {"state": "aborted"})
    assert published.wait(15)
