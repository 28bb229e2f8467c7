"""MQTT layer: topic scheme, payload models, off-loop telemetry, rig presence.

See docs/mqtt.md. Everything is a no-op when ``HIL_MQTT_URL`` is unset.
"""

from hil.mqtt import topics
from hil.mqtt.bus import MqttBus, watch
from hil.mqtt.payloads import (
    TELEMETRY_FIELDS,
    CampaignProgressPayload,
    PayloadError,
    PresencePayload,
    RunStatusPayload,
    TelemetryBatch,
    TelemetrySample,
    TelemetryStats,
    WakePayload,
    decode,
    topic_for,
)
from hil.mqtt.presence import Presence
from hil.mqtt.settings import ENV_VAR, MqttSettings, MqttSettingsError
from hil.mqtt.telemetry import TelemetryPublisher, decimation
from hil.mqtt.topics import Topic, TopicError, TopicKind

__all__ = [
    "ENV_VAR",
    "TELEMETRY_FIELDS",
    "CampaignProgressPayload",
    "MqttBus",
    "MqttSettings",
    "MqttSettingsError",
    "PayloadError",
    "Presence",
    "PresencePayload",
    "RunStatusPayload",
    "TelemetryBatch",
    "TelemetryPublisher",
    "TelemetrySample",
    "TelemetryStats",
    "Topic",
    "TopicError",
    "TopicKind",
    "WakePayload",
    "decimation",
    "decode",
    "topic_for",
    "topics",
    "watch",
]
