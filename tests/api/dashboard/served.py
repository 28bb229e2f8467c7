"""A real `hil serve` (uvicorn subprocess, SQLite temp dir, one local `native` agent)
for the dashboard tests, with tokens of every role."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
from waiting import free_port, wait_for

HIL = (sys.executable, "-m", "hil.cli")


class Served:
    def __init__(self, tmp: Path, mqtt_url: str | None = None) -> None:
        self.tmp = tmp
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = dict(os.environ, HIL_DATA_DIR=str(tmp / "data"), HIL_SWEEP_SECONDS="0.2")
        self.env.pop("HIL_DATABASE_URL", None)
        self.env.pop("HIL_MQTT_URL", None)
        if mqtt_url is not None:
            self.env["HIL_MQTT_URL"] = mqtt_url
        self.tokens = {r: self._token(r) for r in ("viewer", "operator", "admin")}
        self.log = open(tmp / "serve.log", "wb")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [*HIL, "serve", "--rig", "n1:native", "--port", str(self.port)],
            env=self.env,
            stdout=self.log,
            stderr=subprocess.STDOUT,
        )
        wait_for(self._healthy, 60, "hil serve up")

    def _token(self, role: str) -> str:
        out = subprocess.run(
            [*HIL, "token", "create", "--role", role, "--name", f"ui-{role}"],
            env=self.env,
            check=True,
            capture_output=True,
            text=True,
        )
        return out.stdout.strip()

    def _healthy(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"hil serve exited: {(self.tmp / 'serve.log').read_text()}")
        try:
            return httpx.get(f"{self.url}/health", timeout=2).status_code == 200
        except httpx.TransportError:
            return False

    def get(self, path: str, role: str = "viewer") -> Any:
        r = httpx.get(
            self.url + path, headers={"Authorization": f"Bearer {self.tokens[role]}"}, timeout=10
        )
        r.raise_for_status()
        return r.json()

    def post(self, path: str, body: Any, role: str = "operator") -> Any:
        r = httpx.post(
            self.url + path,
            json=body,
            headers={"Authorization": f"Bearer {self.tokens[role]}"},
            timeout=10,
        )
        assert r.status_code < 300, r.text
        return r.json()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


def live_events(
    served: Served,
    run_id: int,
    until: str,
    on_first: Callable[[], None],
    on_event: Callable[[str, Any], None] | None = None,
) -> list:
    """The run's server-sent events until one of kind `until`; `on_first` runs once
    the stream has delivered its first event (so the caller acts on a live stream),
    `on_event(kind, data)` after every event."""
    out: list[tuple[str, Any]] = []
    headers = {"Authorization": f"Bearer {served.tokens['viewer']}"}
    url = f"{served.url}/ui/api/runs/{run_id}/live?poll_s=0.2"
    with httpx.stream("GET", url, headers=headers, timeout=30) as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        event = None
        for line in r.iter_lines():
            if line.startswith("event: "):
                event = line[7:]
            elif line.startswith("data: "):
                out.append((event, json.loads(line[6:])))
                if len(out) == 1:
                    on_first()
                if on_event is not None:
                    on_event(str(event), out[-1][1])
                if event == until:
                    return out
    return out
