"""Restart safety with real processes: `hil serve` (uvicorn) and `hil agent`, kill -9 each.

Runs on the `native` back-end (real runs, a few seconds each). The agent is killed in
the middle of a run: its lease expires, the run is marked interrupted and re-queued once,
finished results stay. Then the service is killed and restarted on the same data
directory: nothing finished is lost and the queued runs go on to the end.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from waiting import free_port, wait_for

pytestmark = pytest.mark.slow

LEASE_S = 4.0


class Procs:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.data = tmp / "data"
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = dict(
            os.environ,
            HIL_DATA_DIR=str(self.data),
            HIL_LEASE_SECONDS=str(LEASE_S),
            HIL_SWEEP_SECONDS="0.2",
            HIL_MAX_ERROR_RETRIES="0",
        )
        self.env.pop("HIL_DATABASE_URL", None)
        self.procs: list[subprocess.Popen[bytes]] = []

    def hil(self, *args: str, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        log = open(self.tmp / f"{args[0]}-{len(self.procs)}.log", "wb")  # noqa: SIM115
        p = subprocess.Popen(
            [sys.executable, "-m", "hil.cli", *args],
            env=env or self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        self.procs.append(p)
        return p

    def token(self, role: str) -> str:
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "hil.cli",
                "token",
                "create",
                "--role",
                role,
                "--name",
                f"kill9-{role}",
            ],
            env=self.env,
            check=True,
            capture_output=True,
            text=True,
        )
        return out.stdout.strip()

    def serve(self) -> subprocess.Popen[bytes]:
        p = self.hil("serve", "--no-agents", "--rig", "n1:native", "--port", str(self.port))
        wait_for(lambda: _health(self.url), 60, "service up")
        return p

    def agent(self, token: str) -> subprocess.Popen[bytes]:
        return self.hil(
            "agent",
            "--url",
            self.url,
            "--rig",
            "n1",
            "--poll",
            "0.2",
            "--work-dir",
            str(self.tmp / "work"),
            env=dict(self.env, HIL_TOKEN=token),
        )

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait()


def _health(url: str) -> bool:
    try:
        return httpx.get(f"{url}/health", timeout=2).status_code == 200
    except httpx.TransportError:
        return False


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    p = Procs(tmp_path)
    try:
        yield p
    finally:
        p.close()


def test_kill9_agent_then_service(procs: Procs) -> None:
    operator = procs.token("operator")
    agent_token = procs.token("agent")
    service = procs.serve()
    h = {"Authorization": f"Bearer {operator}"}

    def runs() -> list[dict[str, Any]]:
        r = httpx.get(f"{procs.url}/runs", params={"campaign_id": cid}, headers=h, timeout=10)
        return r.json()["items"]

    definition = {
        "name": "kill9",
        "scenarios": ["balance"],
        "controllers": ["pid", "ribtc", "fuzzy", "tsfuzzy", "elman"],
        "set": ["duration=25"],
        "backend": "native",
    }
    r = httpx.post(f"{procs.url}/campaigns", json={"definition": definition}, headers=h)
    assert r.status_code == 202, r.text
    cid = r.json()["id"]

    # 1. kill -9 the agent in the middle of a run (after at least one result is stored)
    agent_a = procs.agent(agent_token)

    def one_done_one_running() -> dict[str, Any] | None:
        rs = runs()
        done = [x for x in rs if x["state"] in ("passed", "failed")]
        running = [x for x in rs if x["state"] == "running"]
        return running[0] if done and running else None

    victim = wait_for(one_done_one_running, 120, "a finished run and a running one")
    agent_a.send_signal(signal.SIGKILL)
    agent_a.wait()
    finished = {x["id"]: x for x in runs() if x["state"] in ("passed", "failed")}

    def requeued() -> dict[str, Any] | None:
        x = next(x for x in runs() if x["id"] == victim["id"])
        return x if x["state"] == "queued" else None

    after = wait_for(requeued, LEASE_S + 10, "the lost run re-queued after its lease")
    assert [a["outcome"] for a in after["attempts"]] == ["interrupted"]
    assert "lease expired" in (after["attempts"][0]["reason"] or "")
    for x in runs():
        if x["id"] in finished:
            assert (
                x["metrics"] == finished[x["id"]]["metrics"]
                and x["state"] == (finished[x["id"]]["state"])
            )

    # 2. a new agent takes the re-queued run; then kill -9 the service mid-campaign
    procs.agent(agent_token)

    def victim_done_and_next_running() -> bool:
        rs = runs()
        v = next(x for x in rs if x["id"] == victim["id"])
        return v["state"] in ("passed", "failed") and any(x["state"] == "running" for x in rs)

    wait_for(victim_done_and_next_running, 120, "the re-queued run finished, another running")
    before_kill = {x["id"]: x for x in runs() if x["state"] in ("passed", "failed")}
    service.send_signal(signal.SIGKILL)
    service.wait()
    procs.serve()  # same data directory: SQLite file and artifacts

    def campaign_over() -> bool:
        c = httpx.get(f"{procs.url}/campaigns/{cid}", headers=h, timeout=10).json()
        return c["state"] == "finished"

    wait_for(campaign_over, 180, "the campaign finishes after the restart")
    final = {x["id"]: x for x in runs()}
    assert len(final) == 5
    for rid, x in before_kill.items():  # nothing lost, nothing rewritten
        assert final[rid]["state"] == x["state"] and final[rid]["metrics"] == x["metrics"]
        assert final[rid]["attempts"] == x["attempts"]
    assert final[victim["id"]]["state"] in ("passed", "failed")
    assert all(x["state"] in ("passed", "failed", "interrupted") for x in final.values())
    for x in final.values():  # at most one stored result per run
        assert sum(a["outcome"] in ("passed", "failed") for a in x["attempts"]) == 1 or (
            x["state"] == "interrupted"
        )
