"""Request and response models of the REST API (the OpenAPI document is built from these)."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Generic, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field

from api.auth import Role

Backend = Literal["native", "virtual", "serial"]
Mode = Literal["lockstep", "realtime"]
RigState = Literal["idle", "busy", "offline", "maintenance", "lost"]
RunState = Literal["queued", "running", "passed", "failed", "error", "aborted", "interrupted"]
CampaignState = Literal["queued", "running", "finished", "cancelled"]
TERMINAL_RUN_STATES: frozenset[str] = frozenset(
    {"passed", "failed", "error", "aborted", "interrupted"}
)
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"

T = TypeVar("T")


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Page(BaseModel, Generic[T]):
    items: list[T]
    total: int
    limit: int
    offset: int


class Problem(BaseModel):
    detail: Any


# --- rigs -------------------------------------------------------------------------------


class RigIn(_In):
    name: str = Field(pattern=NAME_PATTERN, examples=["bench-1"])
    backend: Backend = Field(examples=["serial"])
    port: str | None = Field(None, max_length=255, examples=["/dev/ttyACM0"])
    options: dict[str, Any] = Field(default_factory=dict, description="harness options")
    firmware_build: str | None = Field(None, max_length=128)
    maintenance: bool = False


class RigPatch(_In):
    port: str | None = Field(None, max_length=255)
    options: dict[str, Any] | None = None
    firmware_build: str | None = Field(None, max_length=128)
    maintenance: bool | None = None


class RigOut(BaseModel):
    name: str
    backend: Backend
    port: str | None
    options: dict[str, Any]
    firmware_build: str | None
    state: RigState
    current_run_id: int | None
    last_seen_at: datetime | None
    created_at: datetime


# --- stored definitions -------------------------------------------------------------------


class DefinitionOut(BaseModel):
    name: str
    data: dict[str, Any]
    summary: dict[str, Any]
    created_at: datetime
    updated_at: datetime


# --- campaigns and runs ---------------------------------------------------------------------


class CampaignStart(_In):
    """What to run: a stored or built-in campaign by name, or an inline definition."""

    campaign: str | None = Field(
        None, max_length=128, description="stored or built-in campaign name", examples=["paper"]
    )
    definition: dict[str, Any] | None = Field(
        None, description="inline campaign definition (the campaign YAML's data)"
    )
    backend: Backend | None = Field(None, description="overrides the definition's back-end")
    mode: Mode | None = None
    priority: int = Field(0, ge=-100, le=100, description="higher runs first")
    rig: str | None = Field(None, pattern=NAME_PATTERN, description="pin every run to a rig")
    timeout_s: float | None = Field(None, gt=0, le=24 * 3600, description="per-run limit")
    baseline_id: int | None = Field(None, description="compare the result with this baseline")

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"campaign": "paper", "backend": "native"}]},
    )


class CampaignProgress(BaseModel):
    total: int
    done: int
    by_state: dict[str, int]


class CampaignOut(BaseModel):
    id: int
    name: str
    state: CampaignState
    priority: int
    backend: Backend
    mode: Mode
    schedule_id: int | None
    baseline_id: int | None
    created_by: str | None
    created_at: datetime
    finished_at: datetime | None
    progress: CampaignProgress
    summary: dict[str, Any]
    comparison: dict[str, Any] | None = Field(
        None, description="regressions and improvements against the baseline"
    )
    report: dict[str, str] | None = Field(None, description="report file -> download URL")


class CampaignCreated(BaseModel):
    id: int
    runs: int
    url: str


class AttemptOut(BaseModel):
    number: int
    rig_name: str
    started_at: datetime
    ended_at: datetime | None
    outcome: str
    reason: str | None


class ArtifactOut(BaseModel):
    name: str
    attempt: int
    size: int
    sha256: str
    content_type: str
    url: str


class RunOut(BaseModel):
    id: int
    campaign_id: int
    index: int
    case: str
    scenario_name: str
    controller: str
    seed: int | None
    params: dict[str, Any]
    backend: Backend
    mode: Mode
    priority: int
    state: RunState
    attempt: int
    rig_name: str | None
    started_at: datetime | None
    finished_at: datetime | None
    metrics: dict[str, Any]
    verdict: dict[str, Any] | None
    reasons: list[Any]
    attempts: list[AttemptOut]
    artifacts: list[ArtifactOut]


# --- agents -----------------------------------------------------------------------------------


class AgentHello(_In):
    agent: str = Field(max_length=128, description="agent id (host:pid)")
    firmware_build: str | None = Field(None, max_length=128)
    info: dict[str, Any] = Field(default_factory=dict)


class ClaimIn(_In):
    agent: str = Field(max_length=128)


class ClaimOut(BaseModel):
    run_id: int
    attempt: int
    lease_s: float
    lease_expires_at: datetime
    timeout_s: float
    backend: Backend
    mode: Mode
    port: str | None
    options: dict[str, Any]
    scenario: dict[str, Any]
    case: str


class LeaseIn(_In):
    attempt: int = Field(ge=1)
    progress: float | None = Field(None, ge=0, le=1)


class LeaseOut(BaseModel):
    lease_expires_at: datetime
    cancel: bool = Field(description="stop the run and report it aborted")
    reason: str | None = None


class ResultIn(_In):
    """A finished attempt: the runner's RunRecord (paths replaced by artifact names)."""

    record: dict[str, Any]


class ResultOut(BaseModel):
    run_id: int
    attempt: int
    state: RunState
    duplicate: bool = Field(description="this exact result was already stored")


# --- schedules, baselines, trends ------------------------------------------------------------


class Tolerance(_In):
    abs: float = Field(0.0, ge=0)
    rel: float = Field(0.0, ge=0, description="fraction of the baseline value")
    direction: Literal["lower_is_better", "higher_is_better"] = "lower_is_better"


class BaselineIn(_In):
    name: str = Field(pattern=NAME_PATTERN)
    campaign_id: int
    tolerances: dict[str, Tolerance] = Field(
        default_factory=lambda: {"lean_rmse_deg": Tolerance(rel=0.05)},
        description="metric -> tolerance; only these metrics are compared",
        max_length=100,
    )


class BaselineOut(BaseModel):
    id: int
    name: str
    campaign_id: int
    tolerances: dict[str, Tolerance]
    values: dict[str, Any]
    created_at: datetime


class ScheduleIn(_In):
    name: str = Field(pattern=NAME_PATTERN, examples=["nightly"])
    cron: str = Field(max_length=128, examples=["0 2 * * *"], description="UTC cron expression")
    campaign: CampaignStart
    baseline_id: int | None = None
    enabled: bool = True


class SchedulePatch(_In):
    cron: str | None = Field(None, max_length=128)
    campaign: CampaignStart | None = None
    baseline_id: int | None = None
    enabled: bool | None = None


class ScheduleOut(BaseModel):
    id: int
    name: str
    cron: str
    campaign: dict[str, Any]
    baseline_id: int | None
    enabled: bool
    next_fire_at: datetime
    last_fire_at: datetime | None
    created_at: datetime


class TrendPoint(BaseModel):
    campaign_id: int
    schedule_id: int | None
    created_at: datetime
    value: float | None
    n: int


class Trend(BaseModel):
    metric: str
    scenario: str
    controller: str
    points: list[TrendPoint]


# --- tokens -----------------------------------------------------------------------------------


class TokenIn(_In):
    name: str = Field(pattern=NAME_PATTERN)
    role: Role


class TokenOut(BaseModel):
    id: int
    name: str
    role: str
    created_at: datetime
    last_used_at: datetime | None
    revoked: bool


class TokenCreated(TokenOut):
    token: str = Field(description="shown once; store it now")
