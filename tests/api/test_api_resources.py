"""Resources, validation naming the field, pagination/filtering, artifacts, schema."""

from __future__ import annotations

from typing import Any

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from api_helpers import GOOD, SHORT_CAMPAIGN, Service, record_for

from api import db
from api.models import Base


def _loc(r: Any) -> list[str]:
    assert r.status_code == 422, r.text
    return [".".join(str(x) for x in d["loc"]) + ": " + d["msg"] for d in r.json()["detail"]]


def test_migrations_produce_the_models_schema(svc: Service) -> None:
    with svc.app.state.engine.connect() as conn:
        diff = compare_metadata(
            MigrationContext.configure(conn, opts={"compare_type": True}), Base.metadata
        )
    assert diff == []
    db.migrate(svc.app.state.engine)  # idempotent at head


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"set": ["duration=1000"]}, "definition.scenarios[balance].duration"),
        ({"controllers": ["pid", "nosuch"]}, "controllers.1"),
        ({"scenarios": ["/etc/passwd.yaml"]}, "definition.scenarios.0"),
        ({"scenarios": ["nosuch"]}, "definition.scenarios.0"),
        ({"sweep": {"seed": list(range(100)), "initial.theta": list(range(30))}}, "definition"),
        ({"set": ["duration=-1"]}, "duration"),
        (
            {
                "kind": "envelope",
                "envelope": {"parameter": "initial.theta", "low": 0, "high": 1, "tolerance": 0.1},
            },
            "definition.kind",
        ),
    ],
)
def test_campaign_validation_names_the_field(
    svc: Service, change: dict[str, Any], field: str
) -> None:
    r = svc.client.post(
        "/campaigns", json={"definition": {**SHORT_CAMPAIGN, **change}}, headers=svc.h("operator")
    )
    locs = _loc(r)
    assert any(field in x for x in locs), locs


def test_request_limits_name_the_field(svc: Service) -> None:
    h = svc.h("operator")
    big_push = {
        **SHORT_CAMPAIGN,
        "scenarios": ["lateral_disturbance"],
        "set": ["events.0.magnitude=1000"],
    }
    r = svc.client.post("/campaigns", json={"definition": big_push}, headers=h)
    assert any("events.0.magnitude" in x for x in _loc(r))
    r = svc.client.post("/campaigns", json={"campaign": "paper", "priority": 1000}, headers=h)
    assert any(x.startswith("body.priority") for x in _loc(r))
    r = svc.client.post("/campaigns", json={"campaign": "nosuch"}, headers=h)
    assert any(x.startswith("body.campaign") for x in _loc(r))
    r = svc.client.get("/runs?limit=100000", headers=h)
    assert any("limit" in x for x in _loc(r))
    r = svc.client.post("/campaigns", json={"definition": SHORT_CAMPAIGN, "bogus": 1}, headers=h)
    assert any("bogus" in x for x in _loc(r))


def test_stored_scenario_and_campaign_definitions(svc: Service) -> None:
    h = svc.h("operator")
    scen = {
        "name": "tiny",
        "duration": "0.4 s",
        "initial": {"theta": "1 deg"},
        "controller": {"name": "pid"},
        "tags": ["smoke"],
        "criteria": [{"metric": "fell", "op": "==", "limit": False}],
    }
    r = svc.client.put("/scenarios/tiny", json=scen, headers=h)
    assert r.status_code == 200, r.text
    assert r.json()["data"]["duration"] == 0.4  # SI once stored
    assert r.json()["summary"]["controller"] == "pid"
    bad = svc.client.put(
        "/scenarios/tiny", json={**scen, "initial": {"theta": "100 cm"}}, headers=h
    )
    assert any("initial.theta" in x for x in _loc(bad))
    bad = svc.client.put("/scenarios/tiny", json={**scen, "colour": "red"}, headers=h)
    assert any("colour" in x for x in _loc(bad))
    assert svc.client.get("/scenarios?tag=smoke", headers=h).json()["total"] == 1
    assert svc.client.get("/scenarios?tag=other", headers=h).json()["total"] == 0
    camp = {
        "name": "mine",
        "scenarios": ["tiny", "balance"],
        "controllers": ["pid"],
        "set": ["duration=0.3"],
        "backend": "native",
    }
    r = svc.client.put("/campaign-definitions/mine", json=camp, headers=h)
    assert r.status_code == 200, r.text
    assert r.json()["summary"]["runs"] == 2
    svc.add_rig()
    r = svc.client.post("/campaigns", json={"campaign": "mine"}, headers=h)
    assert r.status_code == 202 and r.json()["runs"] == 2
    runs = svc.client.get(f"/runs?campaign_id={r.json()['id']}", headers=h).json()["items"]
    assert [x["scenario_name"] for x in runs] == ["tiny", "balance"]
    assert runs[0]["params"] == {} and runs[0]["seed"] == 0
    assert svc.client.delete("/scenarios/tiny", headers=h).status_code == 204
    assert svc.client.get("/scenarios/tiny", headers=h).status_code == 404


def test_builtin_paper_campaign_expands_to_fifteen_runs(svc: Service) -> None:
    r = svc.client.post("/campaigns", json={"campaign": "paper"}, headers=svc.h("operator"))
    assert r.status_code == 202 and r.json()["runs"] == 15


def test_pagination_and_filters(svc: Service) -> None:
    h = svc.h("viewer")
    ids = [svc.start() for _ in range(3)]
    page = svc.client.get("/campaigns?limit=2", headers=h).json()
    assert page["total"] == 3 and [c["id"] for c in page["items"]] == ids[::-1][:2]
    page = svc.client.get("/campaigns?limit=2&offset=2", headers=h).json()
    assert [c["id"] for c in page["items"]] == [ids[0]]
    runs = svc.client.get("/runs?controller=ribtc", headers=h).json()
    assert runs["total"] == 3 and {x["controller"] for x in runs["items"]} == {"ribtc"}
    runs = svc.client.get(f"/runs?campaign_id={ids[1]}&state=queued", headers=h).json()
    assert runs["total"] == 2
    svc.add_rig("a1", "native")
    svc.add_rig("a2", "virtual")
    rigs = svc.client.get("/rigs?backend=virtual", headers=h).json()
    assert [x["name"] for x in rigs["items"]] == ["a2"]
    assert rigs["items"][0]["state"] == "offline"  # never seen


def test_artifacts_upload_download_and_traversal(svc: Service) -> None:
    svc.add_rig()
    svc.start(dict(SHORT_CAMPAIGN, controllers=["pid"]))
    job = svc.claim()
    assert job is not None
    base = f"/runs/{job['run_id']}/attempts/1/artifacts"
    ha = {**svc.h("agent"), "Content-Type": "text/plain"}
    r = svc.client.put(f"{base}/trace/meta.json", content=b'{"a": 1}', headers=ha)
    assert r.status_code == 200
    again = svc.client.put(f"{base}/trace/meta.json", content=b'{"a": 1}', headers=ha)
    assert again.json() == r.json()
    for evil in ("..%2F..%2Fhil.sqlite3", "trace/..%2F..%2Fx", ".hidden"):
        assert svc.client.put(f"{base}/{evil}", content=b"x", headers=ha).status_code in (400, 404)
    svc.result(job, record_for(job, GOOD))
    # after the result, an attempt's artifacts are final
    assert (
        svc.client.put(f"{base}/trace/meta.json", content=b"other", headers=ha).status_code == 409
    )
    got = svc.client.get(
        f"/runs/{job['run_id']}/artifacts/trace/meta.json", headers=svc.h("viewer")
    )
    assert got.status_code == 200 and got.content == b'{"a": 1}'
    for evil in ("..%2F..%2Fhil.sqlite3", "trace%2F..%2F..%2F..%2Fhil.sqlite3", "%2Fetc%2Fpasswd"):
        r = svc.client.get(f"/runs/{job['run_id']}/artifacts/{evil}", headers=svc.h("viewer"))
        assert r.status_code in (400, 404) and b"SQLite" not in r.content
    cid = svc.client.get(f"/runs/{job['run_id']}", headers=svc.h("viewer")).json()["campaign_id"]
    r = svc.client.get(
        f"/campaigns/{cid}/report/..%2F..%2F..%2Fhil.sqlite3", headers=svc.h("viewer")
    )
    assert r.status_code in (400, 404) and b"SQLite" not in r.content


def test_rig_crud_and_conflicts(svc: Service) -> None:
    svc.add_rig("b1", "serial", port="/dev/ttyACM0")
    h = svc.h("admin")
    assert (
        svc.client.post("/rigs", json={"name": "b1", "backend": "serial"}, headers=h).status_code
        == 409
    )
    r = svc.client.post("/rigs", json={"name": "b2", "backend": "abacus"}, headers=h)
    assert any("backend" in x for x in _loc(r))
    r = svc.client.patch("/rigs/b1", json={"firmware_build": "abc123"}, headers=h)
    assert r.json()["firmware_build"] == "abc123" and r.json()["port"] == "/dev/ttyACM0"
    hello = svc.client.post("/agents/b1/hello", json={"agent": "host:1"}, headers=svc.h("agent"))
    assert hello.json()["state"] == "idle"
    svc.clock.advance(3600)
    assert svc.client.get("/rigs/b1", headers=h).json()["state"] == "offline"
    assert svc.client.delete("/rigs/b1", headers=h).status_code == 204
    assert svc.client.get("/rigs/b1", headers=h).status_code == 404
