"""The MQTT topic scheme: every topic is built and parsed here, nowhere else.

    bicycle-hil/v1/rigs/{rig}/presence          retained, QoS 1  PresencePayload
    bicycle-hil/v1/rigs/{rig}/wake              QoS 1            WakePayload
    bicycle-hil/v1/runs/{run_id}/status         QoS 1            RunStatusPayload
    bicycle-hil/v1/runs/{run_id}/telemetry      QoS 0            TelemetryBatch
    bicycle-hil/v1/campaigns/{id}/progress      retained, QoS 1  CampaignProgressPayload

The ``v1`` segment versions the scheme itself; payloads carry their own ``schema``.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass

ROOT = "bicycle-hil/v1"

# One topic level: no '/', and none of MQTT's wildcards '+' '#', so an id can never
# widen a subscription. Kept to URL-safe characters so ids also fit in REST paths.
_ID = re.compile(r"^[A-Za-z0-9_.:-]{1,128}$")


class TopicError(ValueError):
    """A topic or topic id that is not part of the scheme."""


class TopicKind(enum.StrEnum):
    PRESENCE = "presence"
    WAKE = "wake"
    RUN_STATUS = "run_status"
    TELEMETRY = "telemetry"
    CAMPAIGN_PROGRESS = "campaign_progress"


@dataclass(frozen=True)
class QosPolicy:
    qos: int
    retain: bool


# Presence and campaign progress are state (a late subscriber wants the current value),
# so retained; status and wake are events the state of record (the database) also holds,
# so QoS 1 without retention; telemetry is a lossy live view, QoS 0.
POLICY: dict[TopicKind, QosPolicy] = {
    TopicKind.PRESENCE: QosPolicy(qos=1, retain=True),
    TopicKind.WAKE: QosPolicy(qos=1, retain=False),
    TopicKind.RUN_STATUS: QosPolicy(qos=1, retain=False),
    TopicKind.TELEMETRY: QosPolicy(qos=0, retain=False),
    TopicKind.CAMPAIGN_PROGRESS: QosPolicy(qos=1, retain=True),
}

# (collection segment, leaf segment) for each kind.
_LAYOUT: dict[TopicKind, tuple[str, str]] = {
    TopicKind.PRESENCE: ("rigs", "presence"),
    TopicKind.WAKE: ("rigs", "wake"),
    TopicKind.RUN_STATUS: ("runs", "status"),
    TopicKind.TELEMETRY: ("runs", "telemetry"),
    TopicKind.CAMPAIGN_PROGRESS: ("campaigns", "progress"),
}
_BY_SEGMENTS = {segs: kind for kind, segs in _LAYOUT.items()}


@dataclass(frozen=True)
class Topic:
    """A parsed topic: which kind, and the rig / run / campaign id it is about."""

    kind: TopicKind
    id: str

    def __str__(self) -> str:
        return build(self.kind, self.id)

    @property
    def policy(self) -> QosPolicy:
        return POLICY[self.kind]


def check_id(value: str, field: str = "id") -> str:
    if not isinstance(value, str) or not _ID.match(value):
        raise TopicError(
            f"{field} must be 1-128 characters of [A-Za-z0-9_.:-] (no '/', '+', '#'), got {value!r}"
        )
    return value


def build(kind: TopicKind, id_: str) -> str:
    collection, leaf = _LAYOUT[kind]
    return f"{ROOT}/{collection}/{check_id(id_, _id_field(kind))}/{leaf}"


def presence(rig: str) -> str:
    return build(TopicKind.PRESENCE, rig)


def wake(rig: str) -> str:
    return build(TopicKind.WAKE, rig)


def run_status(run_id: str) -> str:
    return build(TopicKind.RUN_STATUS, run_id)


def telemetry(run_id: str) -> str:
    return build(TopicKind.TELEMETRY, run_id)


def campaign_progress(campaign_id: str) -> str:
    return build(TopicKind.CAMPAIGN_PROGRESS, campaign_id)


def wildcard(kind: TopicKind) -> str:
    """Subscription filter for every topic of one kind (``+`` in the id level)."""
    collection, leaf = _LAYOUT[kind]
    return f"{ROOT}/{collection}/+/{leaf}"


ALL = f"{ROOT}/#"


def parse(topic: str) -> Topic:
    """Inverse of :func:`build`; raises :class:`TopicError` on anything else."""
    prefix = ROOT + "/"
    if not topic.startswith(prefix):
        raise TopicError(f"topic {topic!r} is not under {ROOT!r}")
    levels = topic[len(prefix) :].split("/")
    if len(levels) != 3:
        raise TopicError(f"topic {topic!r} must have 3 levels under {ROOT!r}")
    collection, id_, leaf = levels
    kind = _BY_SEGMENTS.get((collection, leaf))
    if kind is None:
        raise TopicError(f"topic {topic!r}: unknown '{collection}/…/{leaf}'")
    check_id(id_, _id_field(kind))
    return Topic(kind, id_)


def _id_field(kind: TopicKind) -> str:
    return {"rigs": "rig", "runs": "run_id", "campaigns": "campaign_id"}[_LAYOUT[kind][0]]
