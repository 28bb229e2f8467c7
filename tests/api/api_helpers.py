"""Helpers for the service tests (real app, real database)."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from fastapi import FastAPI
from fastapi.testclient import TestClient

from api import db

# Short enough for tests; validated by hil.campaign exactly like a campaign file.
SHORT_CAMPAIGN: dict[str, Any] = {
    "name": "short",
    "scenarios": ["balance"],
    "controllers": ["pid", "ribtc"],
    "set": ["duration=0.3"],
    "backend": "native",
    "mode": "lockstep",
}


class FakeClock:
    """An injectable clock that moves only when a test says so."""

    def __init__(self, start: datetime | None = None) -> None:
        self.now = start or datetime(2026, 12, 1, 12, 0, tzinfo=UTC)

    def __call__(self) -> datetime:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += timedelta(seconds=seconds)


@dataclass
class Service:
    app: FastAPI
    client: TestClient
    clock: FakeClock
    tokens: dict[str, str]

    def h(self, role: str) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.tokens[role]}"}

    def tick(self) -> dict[str, list[int]]:
        with db.transaction(self.app.state.sessions) as s:
            return self.app.state.service.tick(s)

    def add_rig(self, name: str = "r1", backend: str = "native", **kw: Any) -> dict[str, Any]:
        r = self.client.post(
            "/rigs", json={"name": name, "backend": backend, **kw}, headers=self.h("admin")
        )
        assert r.status_code == 201, r.text
        return r.json()

    def start(self, definition: dict[str, Any] | None = None, **kw: Any) -> int:
        body = {"definition": definition or SHORT_CAMPAIGN, **kw}
        r = self.client.post("/campaigns", json=body, headers=self.h("operator"))
        assert r.status_code == 202, r.text
        return int(r.json()["id"])

    def claim(self, rig: str = "r1") -> dict[str, Any] | None:
        r = self.client.post(
            f"/agents/{rig}/claim", json={"agent": "test"}, headers=self.h("agent")
        )
        assert r.status_code in (200, 204), r.text
        return r.json() if r.status_code == 200 else None

    def result(self, job: dict[str, Any], record: dict[str, Any]) -> Any:
        return self.client.put(
            f"/runs/{job['run_id']}/attempts/{job['attempt']}/result",
            json={"record": record},
            headers=self.h("agent"),
        )


def record_for(
    job: dict[str, Any], metrics: dict[str, Any], *, error: str | None = None
) -> dict[str, Any]:
    """What an agent uploads: the scenario's criteria judged on `metrics` (hil.criteria)."""
    from hil.criteria import RunContext, evaluate
    from hil.report import RunRecord
    from hil.scenario import Scenario

    scen = Scenario.model_validate(job["scenario"])
    ctx = RunContext(backend=job["backend"], mode=job["mode"], error=error)
    rec = RunRecord(
        run_id=job["case"],
        scenario=scen.name,
        controller=scen.controller.name,
        backend=job["backend"],
        mode=job["mode"],
        seed=scen.seed,
        metrics=metrics,
        verdict=evaluate(scen.criteria, metrics, ctx),
    )
    return rec.model_dump(mode="json")


GOOD = {
    "fell": False,
    "lean_max_abs_deg": 1.5,
    "settling_time_s": 1.0,
    "lean_rmse_deg": 0.4,
    "effort_saturated_fraction": 0.0,
    "fw_cycles_max": 5000,
    "deadline_misses": 0,
    "bad_frames": 0,
    "host_lateness_p99_s": None,
}
