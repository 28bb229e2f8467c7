"""Campaigns and runs through the REST API: start (202), claim, results, retries, cancel."""

from __future__ import annotations

from api_helpers import GOOD, SHORT_CAMPAIGN, Service, record_for


def test_campaign_lifecycle_with_results_and_report(svc: Service) -> None:
    svc.add_rig()
    cid = svc.start()
    c = svc.client.get(f"/campaigns/{cid}", headers=svc.h("viewer")).json()
    assert c["state"] == "queued" and c["progress"]["total"] == 2
    assert c["progress"]["by_state"] == {"queued": 2}

    job = svc.claim()
    assert job is not None and job["attempt"] == 1 and job["scenario"]["duration"] == 0.3
    # one run per rig at a time
    assert svc.claim() is None
    rig = svc.client.get("/rigs/r1", headers=svc.h("viewer")).json()
    assert rig["state"] == "busy" and rig["current_run_id"] == job["run_id"]

    r = svc.result(job, record_for(job, GOOD))
    assert r.status_code == 200 and r.json() == {
        "run_id": job["run_id"],
        "attempt": 1,
        "state": "passed",
        "duplicate": False,
    }
    bad = dict(GOOD, fell=True)
    job2 = svc.claim()
    assert job2 is not None and job2["run_id"] != job["run_id"]
    assert svc.result(job2, record_for(job2, bad)).json()["state"] == "failed"

    c = svc.client.get(f"/campaigns/{cid}", headers=svc.h("viewer")).json()
    assert c["state"] == "finished" and c["summary"] == {"passed": 1, "failed": 1}
    run2 = svc.client.get(f"/runs/{job2['run_id']}", headers=svc.h("viewer")).json()
    assert run2["state"] == "failed" and any("fell" in x for x in run2["reasons"])
    # the report exists and downloads
    rep = svc.client.get(c["report"]["junit.xml"], headers=svc.h("viewer"))
    assert rep.status_code == 200 and b"<testsuite" in rep.content
    html = svc.client.get(c["report"]["index.html"], headers=svc.h("viewer"))
    assert html.status_code == 200 and "short" in html.text


def test_result_upload_is_idempotent(svc: Service) -> None:
    svc.add_rig()
    svc.start()
    job = svc.claim()
    assert job is not None
    rec = record_for(job, GOOD)
    first = svc.result(job, rec)
    again = svc.result(job, rec)
    assert first.status_code == again.status_code == 200
    assert again.json()["duplicate"] is True and again.json()["state"] == "passed"
    run = svc.client.get(f"/runs/{job['run_id']}", headers=svc.h("viewer")).json()
    assert len(run["attempts"]) == 1
    # a different result for the same attempt is a conflict, not an overwrite
    other = svc.result(job, record_for(job, dict(GOOD, fell=True)))
    assert other.status_code == 409
    run = svc.client.get(f"/runs/{job['run_id']}", headers=svc.h("viewer")).json()
    assert run["state"] == "passed"


def test_error_is_retried_failed_is_not(svc: Service) -> None:
    svc.add_rig()
    svc.start(dict(SHORT_CAMPAIGN, controllers=["pid"]))
    job = svc.claim()
    assert job is not None
    assert svc.result(job, record_for(job, {}, error="port vanished")).json()["state"] == "queued"
    job_b = svc.claim()
    assert job_b is not None and job_b["run_id"] == job["run_id"] and job_b["attempt"] == 2
    # retries exhausted (max_error_retries=1): the second error is final
    assert svc.result(job_b, record_for(job_b, {}, error="again")).json()["state"] == "error"
    assert svc.claim() is None

    svc.start(dict(SHORT_CAMPAIGN, controllers=["pid"]))
    job_c = svc.claim()
    assert job_c is not None
    assert svc.result(job_c, record_for(job_c, dict(GOOD, fell=True))).json()["state"] == "failed"
    assert svc.claim() is None  # never retried


def test_lease_expiry_interrupts_and_requeues_once(svc: Service) -> None:
    svc.add_rig()
    svc.start(dict(SHORT_CAMPAIGN, controllers=["pid"]))
    job = svc.claim()
    assert job is not None
    svc.clock.advance(31)
    assert svc.tick()["interrupted"] == [job["run_id"]]
    run = svc.client.get(f"/runs/{job['run_id']}", headers=svc.h("viewer")).json()
    assert run["state"] == "queued" and run["attempts"][0]["outcome"] == "interrupted"
    # the lost agent's late renewal and late result are refused
    late = svc.client.post(
        f"/runs/{job['run_id']}/lease", json={"attempt": 1}, headers=svc.h("agent")
    )
    assert late.status_code == 409
    assert svc.result(job, record_for(job, GOOD)).status_code == 409
    job2 = svc.claim()
    assert job2 is not None and job2["attempt"] == 2
    svc.clock.advance(31)
    svc.tick()
    run = svc.client.get(f"/runs/{job['run_id']}", headers=svc.h("viewer")).json()
    assert run["state"] == "interrupted"  # re-queued once only
    assert [a["outcome"] for a in run["attempts"]] == ["interrupted", "interrupted"]


def test_renewal_keeps_the_run_and_relays_cancel(svc: Service) -> None:
    svc.add_rig()
    cid = svc.start(dict(SHORT_CAMPAIGN, controllers=["pid", "ribtc", "fuzzy"]))
    job = svc.claim()
    assert job is not None
    for _ in range(3):
        svc.clock.advance(20)
        ans = svc.client.post(
            f"/runs/{job['run_id']}/lease", json={"attempt": 1}, headers=svc.h("agent")
        ).json()
        assert ans["cancel"] is False
        assert svc.tick()["interrupted"] == []
    c = svc.client.post(f"/campaigns/{cid}/cancel", headers=svc.h("operator")).json()
    assert c["progress"]["by_state"] == {"running": 1, "aborted": 2}
    ans = svc.client.post(
        f"/runs/{job['run_id']}/lease", json={"attempt": 1}, headers=svc.h("agent")
    ).json()
    assert ans["cancel"] is True and ans["reason"] == "cancelled"
    from hil.agent.worker import _record_for

    svc.result(job, _record_for(job, aborted="cancelled"))
    c = svc.client.get(f"/campaigns/{cid}", headers=svc.h("viewer")).json()
    assert c["state"] == "cancelled" and c["progress"]["by_state"] == {"aborted": 3}


def test_priority_backend_compatibility_and_maintenance(svc: Service) -> None:
    svc.add_rig("nat", "native")
    svc.add_rig("virt", "virtual")
    low = svc.start(dict(SHORT_CAMPAIGN, controllers=["pid"]))
    high = svc.start(dict(SHORT_CAMPAIGN, controllers=["pid"]), priority=10)
    virt = svc.start(dict(SHORT_CAMPAIGN, controllers=["pid"], backend="virtual"))
    assert svc.claim("virt")["run_id"] == _first_run(svc, virt)  # type: ignore[index]
    svc.client.patch("/rigs/nat", json={"maintenance": True}, headers=svc.h("admin"))
    assert svc.claim("nat") is None
    rig = svc.client.get("/rigs/nat", headers=svc.h("viewer")).json()
    assert rig["state"] == "maintenance"
    svc.client.patch("/rigs/nat", json={"maintenance": False}, headers=svc.h("admin"))
    assert svc.claim("nat")["run_id"] == _first_run(svc, high)  # type: ignore[index]
    assert low < high


def _first_run(svc: Service, cid: int) -> int:
    runs = svc.client.get(f"/runs?campaign_id={cid}", headers=svc.h("viewer")).json()
    return int(runs["items"][0]["id"])
