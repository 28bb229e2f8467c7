"""Scale-out over MQTT with real processes: `hil serve` (uvicorn, SQLite), three
`hil agent` processes, a real Mosquitto (the `mosquitto` fixture), native runs.

What is shown, in one campaign so the suite stays short:
- agents poll only every 60 s, yet the queued runs start: wake messages did it
  (each agent's log says it claimed after a wake, and no 60 s passed);
- the campaign spreads over the three rigs; presence is retained (a late subscriber
  sees `busy`/`online` of every rig);
- live telemetry of a running run reaches a subscriber, decimated per tick count;
- one agent is SIGKILLed mid-run: the broker publishes its will `lost` (keep-alive 2 s),
  the rig shows `lost`, its run is interrupted at once (not at lease expiry: the lease
  is 60 s here) and re-queued, and finished by another rig; every run ends with exactly
  one stored result.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from waiting import free_port, wait_for

from hil.mqtt import topics, watch
from hil.mqtt.payloads import (
    CampaignProgressPayload,
    PresencePayload,
    RunStatusPayload,
    TelemetryBatch,
    WakePayload,
)
from hil.mqtt.settings import MqttSettings
from hil.mqtt.telemetry import decimation
from hil.scenario import load_scenario

pytestmark = pytest.mark.slow

LEASE_S = 60.0  # far longer than the test's waits: only the will can interrupt in time
POLL_S = 60.0


class Recorder:
    """Every valid message under bicycle-hil/v1/# from a thread with its own loop."""

    def __init__(self, settings: MqttSettings, filters: list[str]) -> None:
        self.settings = settings
        self.filters = filters
        self.messages: list[tuple[Any, Any]] = []
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task[None] | None = None
        self._thread = threading.Thread(target=self._main, daemon=True)
        self._thread.start()
        assert self._ready.wait(15), "recorder did not subscribe"

    def _main(self) -> None:
        async def run() -> None:
            ready = asyncio.Event()
            self._loop = asyncio.get_running_loop()

            async def consume() -> None:
                async for topic, payload in watch(self.settings, self.filters, ready=ready):
                    self.messages.append((topic, payload))

            self._task = asyncio.create_task(consume())
            await ready.wait()
            self._ready.set()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

        asyncio.run(run())

    def of(self, cls: type) -> list[Any]:
        return [p for _, p in list(self.messages) if isinstance(p, cls)]

    def close(self) -> None:
        if self._loop is not None and self._task is not None:
            self._loop.call_soon_threadsafe(self._task.cancel)
        self._thread.join(10)


class Cluster:
    def __init__(self, tmp: Path, mqtt_url: str) -> None:
        self.tmp = tmp
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.mqtt_url = mqtt_url
        self.env = dict(
            os.environ,
            HIL_DATA_DIR=str(tmp / "data"),
            HIL_LEASE_SECONDS=str(LEASE_S),
            HIL_SWEEP_SECONDS="0.5",
            HIL_MAX_ERROR_RETRIES="0",
            HIL_MQTT_URL=mqtt_url,
        )
        self.env.pop("HIL_DATABASE_URL", None)
        self.procs: list[subprocess.Popen[bytes]] = []
        self.logs: dict[int, Path] = {}

    def hil(self, *args: str, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        path = self.tmp / f"{args[0]}-{len(self.procs)}.log"
        with open(path, "wb") as log:
            p = subprocess.Popen(
                [sys.executable, "-m", "hil.cli", *args],
                env=env or self.env,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        self.procs.append(p)
        self.logs[p.pid] = path
        return p

    def token(self, role: str) -> str:
        out = subprocess.run(
            [sys.executable, "-m", "hil.cli", "token", "create", "--role", role, "--name", role],
            env=self.env,
            check=True,
            capture_output=True,
            text=True,
        )
        return out.stdout.strip()

    def serve(self, rigs: list[str]) -> subprocess.Popen[bytes]:
        args = ["serve", "--no-agents", "--port", str(self.port)]
        for r in rigs:
            args += ["--rig", f"{r}:native"]
        p = self.hil(*args)
        wait_for(self.healthy, 60, "service up")
        return p

    def healthy(self) -> bool:
        try:
            return httpx.get(f"{self.url}/health", timeout=2).status_code == 200
        except httpx.TransportError:
            return False

    def agent(self, rig: str, token: str) -> subprocess.Popen[bytes]:
        return self.hil(
            "agent",
            "--url",
            self.url,
            "--rig",
            rig,
            "--poll",
            str(POLL_S),
            "--mqtt",
            self.mqtt_url,
            "--work-dir",
            str(self.tmp / f"work-{rig}"),
            "--keep-work",
            env=dict(self.env, HIL_TOKEN=token),
        )

    def log(self, p: subprocess.Popen[bytes]) -> str:
        return self.logs[p.pid].read_text(errors="replace")

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture
def cluster(tmp_path: Path, mosquitto: MqttSettings) -> Iterator[Cluster]:
    c = Cluster(tmp_path, f"mqtt://{mosquitto.host}:{mosquitto.port}?keepalive=2")
    try:
        yield c
    finally:
        c.close()


def test_campaign_scales_out_and_survives_a_lost_agent(
    cluster: Cluster, mosquitto: MqttSettings
) -> None:
    tag = f"so{os.getpid()}"  # the session broker keeps retained presence across tests
    rigs = [f"{tag}-a", f"{tag}-b", f"{tag}-c"]
    rec = Recorder(mosquitto, [topics.ALL])
    try:
        _scenario(cluster, mosquitto, rec, rigs)
    finally:
        rec.close()


def _scenario(cluster: Cluster, mosquitto: MqttSettings, rec: Recorder, rigs: list[str]) -> None:
    operator = cluster.token("operator")
    agent_token = cluster.token("agent")
    cluster.serve(rigs)
    h = {"Authorization": f"Bearer {operator}"}
    agents = {r: cluster.agent(r, agent_token) for r in rigs}

    def presence(rig: str) -> PresencePayload | None:
        ps = [p for p in rec.of(PresencePayload) if p.rig == rig]
        return ps[-1] if ps else None

    wait_for(
        lambda: all((p := presence(r)) is not None and p.state == "online" for r in rigs),
        60,
        "every agent online",
    )
    # Each agent made its first (empty) claim at start and now sleeps for 60 s.
    t_idle = time.monotonic()

    definition = {
        "name": "scaleout",
        "scenarios": ["balance"],
        "controllers": ["pid", "ribtc", "fuzzy", "tsfuzzy", "elman"],
        "set": ["duration=30"],
        "backend": "native",
    }
    r = httpx.post(f"{cluster.url}/campaigns", json={"definition": definition}, headers=h)
    assert r.status_code == 202, r.text
    cid = r.json()["id"]

    def runs() -> list[dict[str, Any]]:
        r = httpx.get(f"{cluster.url}/runs", params={"campaign_id": cid}, headers=h, timeout=10)
        return r.json()["items"]

    # 1. Woken, not polled: all three rigs are running within far less than POLL_S.
    def three_running() -> list[dict[str, Any]] | None:
        rs = [x for x in runs() if x["state"] == "running"]
        return rs if len({x["rig_name"] for x in rs}) == 3 else None

    running = wait_for(three_running, 45, "a run on each of the three rigs")
    assert time.monotonic() - t_idle < POLL_S, "started by the poll timer, not by a wake"
    for a in agents.values():
        assert "claiming after a wake message" in cluster.log(a)
    woken = {w.rig for w in rec.of(WakePayload)}
    assert set(rigs) <= woken

    # 2. Presence retained: a subscriber that arrives now sees every rig busy.
    late = Recorder(mosquitto, [topics.wildcard(topics.TopicKind.PRESENCE)])
    try:
        wait_for(
            lambda: {p.rig for p in late.of(PresencePayload) if p.rig in rigs} == set(rigs),
            15,
            "retained presence of every rig",
        )
        states = {p.rig: p.state for p in late.of(PresencePayload) if p.rig in rigs}
        assert set(states.values()) <= {"busy", "online"}
    finally:
        late.close()

    # 3. Live telemetry of a running run, decimated (one tick in `every`).
    victim = running[0]
    vid = str(victim["id"])
    batches = wait_for(
        lambda: [b for b in rec.of(TelemetryBatch) if b.run_id == vid and b.samples],
        30,
        "telemetry of the victim's run",
    )
    dt = load_scenario("balance").make_plant().params.dt
    b = batches[-1]
    assert b.every == decimation(dt, 50.0) > 1
    ts = [s.t for s in b.samples]
    if len(ts) > 1:  # consecutive samples are `every` ticks of plant time apart
        steps = {round((t1 - t0) / dt) for t0, t1 in itertools.pairwise(ts)}
        assert steps == {b.every}, steps

    # 4. SIGKILL the victim's agent mid-run: will `lost`, rig lost, run interrupted now.
    victim_rig = victim["rig_name"]
    assert victim["state"] == "running"
    agents[victim_rig].send_signal(signal.SIGKILL)
    agents[victim_rig].wait()
    wait_for(
        lambda: (p := presence(victim_rig)) is not None and p.state == "lost",
        15,
        "the broker's will: lost",
    )

    def interrupted() -> dict[str, Any] | None:
        x = next(x for x in runs() if x["id"] == victim["id"])
        return x if x["attempts"] and x["attempts"][0]["outcome"] == "interrupted" else None

    after = wait_for(interrupted, 15, "the lost agent's run interrupted")
    assert "MQTT last-will" in (after["attempts"][0]["reason"] or "")
    rig = httpx.get(f"{cluster.url}/rigs/{victim_rig}", headers=h, timeout=10).json()
    assert rig["state"] == "lost"
    statuses = [s.state for s in rec.of(RunStatusPayload) if s.run_id == vid]
    assert "queued" in statuses[1:]  # queued (created), running, queued again (re-queued)

    # 5. The campaign finishes on the two remaining rigs; one stored result per run.
    def finished() -> bool:
        c = httpx.get(f"{cluster.url}/campaigns/{cid}", headers=h, timeout=10).json()
        return c["state"] == "finished"

    wait_for(finished, 120, "the campaign finishes")
    final = runs()
    assert len(final) == 5
    for x in final:
        assert x["state"] in ("passed", "failed"), x
        stored = [a for a in x["attempts"] if a["outcome"] in ("passed", "failed")]
        assert len(stored) == 1, x["attempts"]
    v = next(x for x in final if x["id"] == victim["id"])
    assert [a["outcome"] for a in v["attempts"]] == ["interrupted", v["state"]]
    assert v["attempts"][1]["rig_name"] != victim_rig

    # The trace meta of a finished run carries the live view's accounting.
    done = next(x for x in final if x["id"] != victim["id"])
    meta = httpx.get(
        f"{cluster.url}/runs/{done['id']}/artifacts/trace/run.json", headers=h, timeout=10
    )
    assert meta.status_code == 200, meta.text
    tele = meta.json()["telemetry"]
    assert tele["offered"] > 0
    assert tele["offered"] == tele["published"] + tele["dropped"]
    progress = [
        p
        for p in rec.of(CampaignProgressPayload)
        if p.campaign_id == str(cid) and p.state == "finished"
    ]
    assert progress and progress[-1].done == 5
