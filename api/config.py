"""Service settings: from the environment (`HIL_*`), overridable in code and tests."""

from __future__ import annotations

import os
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field


class Limits(BaseModel):
    """What a request may ask for; anything larger is refused with 422 naming the field."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    max_duration_s: float = Field(600.0, gt=0)  # one run's scenario duration
    max_disturbance_nm: float = Field(50.0, gt=0)  # |magnitude| of any torque event
    max_campaign_runs: int = Field(2000, gt=0)  # matrix product of one campaign
    max_page_size: int = Field(500, gt=0)
    max_artifact_bytes: int = Field(512 * 1024 * 1024, gt=0)


class Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    data_dir: Path = Path("data")
    database_url: str | None = None  # None: SQLite file under data_dir
    lease_s: float = Field(30.0, gt=0)  # an agent renews well before this
    run_timeout_s: float = Field(3600.0, gt=0)  # default per-run wall-clock limit
    max_error_retries: int = Field(2, ge=0)  # `error` runs re-queued up to this many times
    offline_after_s: float = Field(60.0, gt=0)  # a rig unseen this long is `offline`
    sweep_interval_s: float = Field(1.0, gt=0)  # lease expiry + schedules
    mqtt_url: str | None = None  # HIL_MQTT_URL: events, wake-ups, presence (docs/mqtt.md)
    limits: Limits = Limits()

    @property
    def db_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'hil.sqlite3').resolve()}"

    @property
    def artifacts_dir(self) -> Path:
        return self.data_dir / "artifacts"

    @classmethod
    def from_env(cls, **overrides: object) -> Settings:
        env = os.environ
        data: dict[str, object] = {"data_dir": Path(env.get("HIL_DATA_DIR", "data"))}
        if env.get("HIL_DATABASE_URL"):
            data["database_url"] = env["HIL_DATABASE_URL"]
        if env.get("HIL_MQTT_URL"):
            data["mqtt_url"] = env["HIL_MQTT_URL"]
        for key, name in (
            ("lease_s", "HIL_LEASE_SECONDS"),
            ("run_timeout_s", "HIL_RUN_TIMEOUT_SECONDS"),
            ("max_error_retries", "HIL_MAX_ERROR_RETRIES"),
            ("offline_after_s", "HIL_OFFLINE_AFTER_SECONDS"),
            ("sweep_interval_s", "HIL_SWEEP_SECONDS"),
        ):
            if env.get(name):
                data[key] = env[name]
        data.update(overrides)
        return cls.model_validate(data)
