"""JSON payloads of every topic, as pydantic models with a ``schema`` version field.

Times are seconds: ``ts`` is wall-clock Unix time (for humans and dashboards), ``t`` in
telemetry is plant time. NaN is not JSON, so a value a back-end cannot measure (the
trace's NaN fill) travels as ``null``.
"""

from __future__ import annotations

import json
import math
import time
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from hil.mqtt import topics
from hil.mqtt.topics import Topic, TopicKind

SCHEMA = 1


class PayloadError(ValueError):
    """A payload that does not match its topic's model; the message names the field."""


class _Payload(BaseModel):
    # ``schema`` shadows a BaseModel attribute, hence the alias.
    model_config = ConfigDict(
        extra="forbid", frozen=True, populate_by_name=True, allow_inf_nan=False
    )

    schema_: Literal[1] = Field(SCHEMA, alias="schema")
    ts: float = Field(default_factory=time.time, ge=0)

    def to_json(self) -> bytes:
        return self.model_dump_json(by_alias=True).encode()


PresenceState = Literal["online", "busy", "offline", "lost"]


class PresencePayload(_Payload):
    """A rig agent's liveness. ``lost`` is only ever sent by the broker (last-will)."""

    rig: str
    state: PresenceState
    run_id: str | None = None
    host: str | None = None
    pid: int | None = Field(None, ge=1)
    # When this agent connected: the will carries it too, so ``lost`` says since when.
    since: float | None = Field(None, ge=0)

    @model_validator(mode="after")
    def _busy_has_run(self) -> PresencePayload:
        if self.state == "busy" and self.run_id is None:
            raise ValueError("run_id is required when state is 'busy'")
        return self


class WakePayload(_Payload):
    """The service telling an agent to look at its queue (the database holds the work)."""

    rig: str
    reason: Literal["work", "cancel", "config"] = "work"
    run_id: str | None = None


# The service's run states (api.schemas.RunState), one event per change of state.
RunState = Literal["queued", "running", "passed", "failed", "error", "aborted", "interrupted"]


class TelemetryStats(BaseModel):
    """Loop-side accounting of the decimated telemetry stream."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    offered: int = Field(ge=0, description="decimated samples the loop put in the buffer")
    published: int = Field(ge=0, description="samples handed to the broker connection")
    dropped: int = Field(ge=0, description="samples lost: buffer full or broker away")
    batches: int = Field(ge=0)
    reconnects: int = Field(ge=0)


class RunStatusPayload(_Payload):
    run_id: str
    state: RunState
    rig: str | None = None
    attempt: int | None = Field(None, ge=1)
    campaign_id: str | None = None
    detail: str | None = Field(None, max_length=2000)
    verdict: Literal["pass", "fail", "error"] | None = None
    telemetry: TelemetryStats | None = None


Duty = Annotated[float, Field(ge=-1.0, le=1.0)]


class TelemetrySample(BaseModel):
    """One decimated control tick (SI units; columns named as in docs/trace.md)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    t: float
    theta: float | None
    theta_dot: float | None
    phi_dot: float | None
    duty_lean: Duty
    duty_drive: Duty
    lateness: float | None
    rtt: float | None
    fw_cycles: int | None = Field(ge=-1)
    deadline_misses: int = Field(ge=0, description="cumulative since the run started")


# The order of the tuple the real-time loop hands to TelemetryPublisher.offer().
TELEMETRY_FIELDS: tuple[str, ...] = tuple(TelemetrySample.model_fields)


def sample_from_tuple(row: tuple[Any, ...]) -> TelemetrySample:
    if len(row) != len(TELEMETRY_FIELDS):
        raise PayloadError(
            f"telemetry sample: expected {len(TELEMETRY_FIELDS)} values "
            f"{TELEMETRY_FIELDS}, got {len(row)}"
        )
    values = {k: _json_number(v) for k, v in zip(TELEMETRY_FIELDS, row, strict=True)}
    try:
        return TelemetrySample.model_validate(values)
    except ValidationError as e:
        raise PayloadError(_describe("telemetry sample", e)) from None


def _json_number(v: Any) -> Any:
    if isinstance(v, float) and math.isnan(v):
        return None
    if hasattr(v, "item"):  # numpy scalar
        return _json_number(v.item())
    return v


class TelemetryBatch(_Payload):
    """Decimated samples of one run, batched: one message carries ``len(samples)`` ticks.

    ``seq`` counts messages from 0, so a subscriber sees gaps; ``final`` marks the last
    message of a run, whose ``stats`` are then complete.
    """

    run_id: str
    seq: int = Field(ge=0)
    every: int = Field(ge=1, description="the loop offers one tick in `every`")
    samples: list[TelemetrySample]
    stats: TelemetryStats
    final: bool = False


class CampaignProgressPayload(_Payload):
    campaign_id: str
    state: Literal["queued", "running", "finished", "cancelled"]
    total: int = Field(ge=0)
    done: int = Field(ge=0)
    failed: int = Field(0, ge=0)
    running: int = Field(0, ge=0)

    @model_validator(mode="after")
    def _counts(self) -> CampaignProgressPayload:
        if self.done > self.total:
            raise ValueError(f"done ({self.done}) exceeds total ({self.total})")
        if self.failed > self.done:
            raise ValueError(f"failed ({self.failed}) exceeds done ({self.done})")
        return self


Payload = (
    PresencePayload | WakePayload | RunStatusPayload | TelemetryBatch | CampaignProgressPayload
)

MODEL: dict[TopicKind, type[_Payload]] = {
    TopicKind.PRESENCE: PresencePayload,
    TopicKind.WAKE: WakePayload,
    TopicKind.RUN_STATUS: RunStatusPayload,
    TopicKind.TELEMETRY: TelemetryBatch,
    TopicKind.CAMPAIGN_PROGRESS: CampaignProgressPayload,
}

# Which payload field must equal the id in the topic.
_ID_FIELD: dict[TopicKind, str] = {
    TopicKind.PRESENCE: "rig",
    TopicKind.WAKE: "rig",
    TopicKind.RUN_STATUS: "run_id",
    TopicKind.TELEMETRY: "run_id",
    TopicKind.CAMPAIGN_PROGRESS: "campaign_id",
}


def _describe(what: str, e: ValidationError) -> str:
    problems = []
    for err in e.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "(payload)"
        problems.append(f"field '{loc}': {err['msg']}")
    return f"{what}: " + "; ".join(problems)


def decode(topic: str | Topic, payload: bytes | bytearray | str) -> tuple[Topic, Payload]:
    """Parse a topic and validate its payload against the topic's model."""
    parsed = topic if isinstance(topic, Topic) else topics.parse(topic)
    what = f"{parsed.kind.value} payload on {parsed}"
    try:
        data = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as e:
        raise PayloadError(f"{what}: not JSON ({e})") from None
    if not isinstance(data, dict):
        raise PayloadError(f"{what}: must be a JSON object, got {type(data).__name__}")
    try:
        model = MODEL[parsed.kind].model_validate(data)
    except ValidationError as e:
        raise PayloadError(_describe(what, e)) from None
    id_field = _ID_FIELD[parsed.kind]
    if getattr(model, id_field) != parsed.id:
        raise PayloadError(
            f"{what}: field '{id_field}' is {getattr(model, id_field)!r}, "
            f"but the topic is about {parsed.id!r}"
        )
    return parsed, model  # type: ignore[return-value]


def topic_for(model: Payload) -> str:
    """The topic a payload belongs on (so publishers never format topics)."""
    for kind, cls in MODEL.items():
        if type(model) is cls:
            return topics.build(kind, getattr(model, _ID_FIELD[kind]))
    raise TypeError(f"not a payload model: {type(model).__name__}")
