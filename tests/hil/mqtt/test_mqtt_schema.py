from __future__ import annotations

import json
import math

import pytest

from hil.mqtt import topics
from hil.mqtt.payloads import (
    TELEMETRY_FIELDS,
    CampaignProgressPayload,
    PayloadError,
    PresencePayload,
    RunStatusPayload,
    TelemetryBatch,
    TelemetryStats,
    WakePayload,
    decode,
    sample_from_tuple,
    topic_for,
)
from hil.mqtt.settings import MqttSettings, MqttSettingsError
from hil.mqtt.topics import Topic, TopicError, TopicKind

BUILDERS = {
    TopicKind.PRESENCE: topics.presence,
    TopicKind.WAKE: topics.wake,
    TopicKind.RUN_STATUS: topics.run_status,
    TopicKind.TELEMETRY: topics.telemetry,
    TopicKind.CAMPAIGN_PROGRESS: topics.campaign_progress,
}


@pytest.mark.parametrize("kind", list(TopicKind))
@pytest.mark.parametrize("id_", ["rig-1", "r_2.b", "2026-12-01T10:00:00", "x" * 128])
def test_topic_round_trip(kind: TopicKind, id_: str) -> None:
    text = BUILDERS[kind](id_)
    assert text.startswith("bicycle-hil/v1/")
    parsed = topics.parse(text)
    assert parsed == Topic(kind, id_)
    assert str(parsed) == text


def test_documented_layout() -> None:
    assert topics.presence("a") == "bicycle-hil/v1/rigs/a/presence"
    assert topics.wake("a") == "bicycle-hil/v1/rigs/a/wake"
    assert topics.run_status("r") == "bicycle-hil/v1/runs/r/status"
    assert topics.telemetry("r") == "bicycle-hil/v1/runs/r/telemetry"
    assert topics.campaign_progress("c") == "bicycle-hil/v1/campaigns/c/progress"
    assert topics.wildcard(TopicKind.PRESENCE) == "bicycle-hil/v1/rigs/+/presence"


@pytest.mark.parametrize("bad", ["", "a/b", "+", "#", "rig 1", "x" * 129, "é"])
def test_bad_ids_are_refused_by_name(bad: str) -> None:
    with pytest.raises(TopicError, match="rig"):
        topics.presence(bad)
    with pytest.raises(TopicError, match="run_id"):
        topics.telemetry(bad)


@pytest.mark.parametrize(
    "bad",
    [
        "other/v1/rigs/a/presence",
        "bicycle-hil/v2/rigs/a/presence",
        "bicycle-hil/v1/rigs/a",
        "bicycle-hil/v1/rigs/a/presence/x",
        "bicycle-hil/v1/rigs/a/status",
        "bicycle-hil/v1/runs/a/presence",
        "bicycle-hil/v1/rigs/+/presence",
    ],
)
def test_parse_refuses_foreign_topics(bad: str) -> None:
    with pytest.raises(TopicError):
        topics.parse(bad)


ROW = (1.5, 0.01, -0.2, 30.0, 0.25, 0.0, float("nan"), None, 1200, 3)


def _examples() -> list:
    stats = TelemetryStats(offered=3, published=2, dropped=1, batches=1, reconnects=0)
    return [
        PresencePayload(rig="rig-1", state="busy", run_id="run-9", pid=42),
        WakePayload(rig="rig-1", run_id="run-9"),
        RunStatusPayload(run_id="run-9", state="passed", verdict="pass", telemetry=stats),
        TelemetryBatch(
            run_id="run-9", seq=0, every=13, samples=[sample_from_tuple(ROW)], stats=stats
        ),
        CampaignProgressPayload(campaign_id="c1", state="running", total=10, done=4, failed=1),
    ]


@pytest.mark.parametrize("payload", _examples(), ids=lambda p: type(p).__name__)
def test_payload_round_trip(payload) -> None:
    topic = topic_for(payload)
    parsed, back = decode(topic, payload.to_json())
    assert back == payload
    assert parsed.kind.value in topic.replace("/status", "/run_status").replace(
        "/progress", "/campaign_progress"
    )
    assert json.loads(payload.to_json())["schema"] == 1


def test_nan_travels_as_null() -> None:
    sample = sample_from_tuple(ROW)
    assert sample.lateness is None and sample.rtt is None
    assert sample.theta == 0.01
    assert TELEMETRY_FIELDS[0] == "t" and len(TELEMETRY_FIELDS) == len(ROW)


def _presence(**change) -> bytes:
    data = json.loads(PresencePayload(rig="rig-1", state="online").to_json())
    data.update(change)
    return json.dumps(data).encode()


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"state": "gone"}, "state"),
        ({"schema": 2}, "schema"),
        ({"pid": 0}, "pid"),
        ({"colour": "red"}, "colour"),
        ({"ts": "yesterday"}, "ts"),
        ({"state": "busy"}, "run_id"),
        ({"rig": "rig-2"}, "rig"),
    ],
)
def test_bad_presence_names_the_field(change: dict, field: str) -> None:
    with pytest.raises(PayloadError, match=field):
        decode(topics.presence("rig-1"), _presence(**change))


def test_bad_telemetry_names_the_nested_field() -> None:
    batch = json.loads(_examples()[3].to_json())
    batch["samples"][0]["duty_lean"] = 1.5
    with pytest.raises(PayloadError, match=r"samples\.0\.duty_lean"):
        decode(topics.telemetry("run-9"), json.dumps(batch))


def test_not_json_and_not_object() -> None:
    with pytest.raises(PayloadError, match="not JSON"):
        decode(topics.wake("rig-1"), b"\xff{")
    with pytest.raises(PayloadError, match="JSON object"):
        decode(topics.wake("rig-1"), b"[1]")


def test_campaign_counts_checked() -> None:
    with pytest.raises(PayloadError, match="exceeds total"):
        decode(
            topics.campaign_progress("c1"),
            json.dumps(
                {"schema": 1, "campaign_id": "c1", "state": "running", "total": 2, "done": 3}
            ),
        )


def test_sample_tuple_length_checked() -> None:
    with pytest.raises(PayloadError, match="expected 10 values"):
        sample_from_tuple(ROW[:-1])
    with pytest.raises(PayloadError, match="theta"):
        sample_from_tuple((0.0, math.inf, *ROW[2:]))


def test_settings_from_url() -> None:
    s = MqttSettings.from_url("mqtt://bob:p%40ss@broker.lab:1884?client_id_prefix=lab&keepalive=5")
    assert (s.host, s.port, s.username, s.password) == ("broker.lab", 1884, "bob", "p@ss")
    assert (s.client_id_prefix, s.keepalive, s.enabled) == ("lab", 5, True)
    assert "p@ss" not in s.redacted_url()
    assert MqttSettings.from_url("mqtt://h").port == 1883
    assert s.client_id("agent") != s.client_id("agent")


def test_settings_absent_means_disabled() -> None:
    assert not MqttSettings.from_env({}).enabled
    assert not MqttSettings.from_url("  ").enabled
    assert MqttSettings.from_env({"HIL_MQTT_URL": "mqtt://127.0.0.1:1"}).enabled


@pytest.mark.parametrize(
    ("url", "field"),
    [
        ("http://h", "scheme"),
        ("mqtts://h", "scheme"),
        ("mqtt://", "host"),
        ("mqtt://h:99999", "port"),
        ("mqtt://h/x", "path"),
        ("mqtt://h?qos=1", "qos"),
        ("mqtt://h?keepalive=0", "keepalive"),
        ("mqtt://h?client_id_prefix=a/b", "client_id_prefix"),
    ],
)
def test_bad_url_names_the_field(url: str, field: str) -> None:
    with pytest.raises(MqttSettingsError, match=field):
        MqttSettings.from_url(url)
