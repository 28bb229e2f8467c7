"""A real service (uvicorn on a free loopback port, SQLite) for the agent to talk to."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import uvicorn
from agent_helpers import Live, free_port

from api import auth, db
from api.app import create_app
from api.config import Settings


@pytest.fixture
def live(tmp_path: Path) -> Iterator[Live]:
    settings = Settings(
        data_dir=tmp_path / "data", lease_s=1.5, sweep_interval_s=0.2, max_error_retries=0
    )
    app = create_app(settings)
    tokens = {}
    with db.transaction(app.state.sessions) as s:
        for role in ("admin", "agent", "operator", "viewer"):
            tokens[role] = auth.create_token(s, name=role, role=role)[1]  # type: ignore[arg-type]
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline:
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.02)
    try:
        yield Live(f"http://127.0.0.1:{port}", tokens, settings.data_dir)
    finally:
        server.should_exit = True
        th.join(10)
