"""The rig agent against a real service: a real native run, cancel, timeout, artifacts."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import httpx
from agent_helpers import Live

from hil.agent import Agent, AgentSettings


def _setup(live: Live, sets: list[str], controllers: list[str], **start: Any) -> int:
    with live.client("admin") as c:
        assert c.post("/rigs", json={"name": "n1", "backend": "native"}).status_code == 201
        r = c.post(
            "/campaigns",
            json={
                "definition": {
                    "name": "agent-test",
                    "scenarios": ["balance"],
                    "controllers": controllers,
                    "set": sets,
                    "backend": "native",
                },
                **start,
            },
        )
        assert r.status_code == 202, r.text
        return int(r.json()["id"])


def _agent(live: Live, tmp_path: Path) -> Agent:
    return Agent(
        AgentSettings(
            url=live.url,
            token=live.tokens["agent"],
            rig="n1",
            poll_s=0.1,
            work_dir=tmp_path / "work",
        )
    )


def test_agent_runs_a_native_scenario_and_uploads_everything(live: Live, tmp_path: Path) -> None:
    cid = _setup(live, ["duration=0.5"], ["pid"])
    agent = _agent(live, tmp_path)
    assert agent.run_once() is True
    assert agent.run_once() is False  # nothing left
    with live.client("viewer") as c:
        run = c.get("/runs", params={"campaign_id": cid}).json()["items"][0]
        assert run["state"] in ("passed", "failed")
        assert run["metrics"]["ticks"] == round(0.5 / 0.0015)
        assert run["verdict"]["outcome"] == run["state"]
        names = {a["name"] for a in run["artifacts"]}
        assert any(n.startswith("trace/") for n in names)
        assert {n for n in names if n.startswith("plots/")}
        for a in run["artifacts"]:
            got = c.get(a["url"])
            assert got.status_code == 200 and len(got.content) == a["size"]
        camp = c.get(f"/campaigns/{cid}").json()
        assert camp["state"] == "finished"
        html = c.get(camp["report"]["index.html"])
        assert html.status_code == 200 and "plots/run" in html.text
    assert not any((tmp_path / "work").iterdir())  # local files cleaned after upload


def _cancel_when_running(live: Live, cid: int) -> threading.Thread:
    def go() -> None:
        with live.client("operator") as c:
            for _ in range(400):
                runs = c.get("/runs", params={"campaign_id": cid, "state": "running"}).json()
                if runs["total"]:
                    time.sleep(0.3)
                    c.post(f"/campaigns/{cid}/cancel")
                    return
                time.sleep(0.05)

    th = threading.Thread(target=go)
    th.start()
    return th


def test_cancel_stops_the_running_run(live: Live, tmp_path: Path) -> None:
    cid = _setup(live, ["duration=600"], ["pid", "ribtc"])
    th = _cancel_when_running(live, cid)
    t0 = time.monotonic()
    assert _agent(live, tmp_path).run_once() is True
    th.join()
    assert time.monotonic() - t0 < 60  # it did not run 600 s of plant time to the end
    with live.client("viewer") as c:
        camp = c.get(f"/campaigns/{cid}").json()
        assert camp["state"] == "cancelled"
        assert camp["progress"]["by_state"] == {"aborted": 2}
        runs = c.get("/runs", params={"campaign_id": cid}).json()["items"]
        assert any("cancelled" in " ".join(r["reasons"]) for r in runs)


def test_per_run_timeout_is_an_error(live: Live, tmp_path: Path) -> None:
    cid = _setup(live, ["duration=600"], ["pid"], timeout_s=1.0)
    assert _agent(live, tmp_path).run_once() is True
    with live.client("viewer") as c:
        run = c.get("/runs", params={"campaign_id": cid}).json()["items"][0]
    assert run["state"] == "error"
    assert "timeout" in run["reasons"][0]


def test_agent_refuses_without_a_valid_token(live: Live, tmp_path: Path) -> None:
    _setup(live, ["duration=0.5"], ["pid"])
    bad = Agent(AgentSettings(url=live.url, token="hil_wrong", rig="n1", work_dir=tmp_path))
    try:
        bad.run_once()
    except Exception as e:
        assert "401" in str(e)
    else:
        raise AssertionError("claim with a bad token succeeded")
    viewer = Agent(
        AgentSettings(url=live.url, token=live.tokens["viewer"], rig="n1", work_dir=tmp_path)
    )
    try:
        viewer.run_once()
    except Exception as e:
        assert "403" in str(e)
    else:
        raise AssertionError("claim with a viewer token succeeded")
    assert httpx.get(f"{live.url}/health").status_code == 200
