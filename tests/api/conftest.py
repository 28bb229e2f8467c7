"""Service fixtures: the real app on a real database (SQLite file and PostgreSQL)."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from api_helpers import FakeClock, Service
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text

from api import auth, db
from api.app import create_app
from api.config import Settings

PG_ADMIN_URL = os.environ.get(
    "HIL_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
)


@pytest.fixture(scope="session")
def pg_url() -> Iterator[str]:
    """A throwaway PostgreSQL database for this session (dropped at the end), else skip."""
    try:
        admin = create_engine(
            PG_ADMIN_URL, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 3}
        )
        with admin.connect() as c:
            c.execute(text("select 1"))
    except Exception as e:
        pytest.skip(f"PostgreSQL not reachable at {PG_ADMIN_URL} ({type(e).__name__}: {e})")
    name = f"hil_test_{uuid.uuid4().hex[:10]}"
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    url = PG_ADMIN_URL.rsplit("/", 1)[0] + f"/{name}"
    try:
        yield url
    finally:
        with admin.connect() as c:
            c.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


_TABLES = (
    "artifacts",
    "run_attempts",
    "runs",
    "baselines",
    "schedules",
    "campaigns",
    "campaign_defs",
    "scenario_defs",
    "rigs",
    "api_tokens",
)


def _clean_pg(url: str) -> None:
    eng = db.make_engine(url)
    db.migrate(eng)
    with eng.begin() as c:
        c.execute(text(f"TRUNCATE {', '.join(_TABLES)} RESTART IDENTITY CASCADE"))
    eng.dispose()


@pytest.fixture(params=["sqlite", "postgresql"])
def database_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'hil.sqlite3'}"
    url = request.getfixturevalue("pg_url")
    _clean_pg(url)
    return url


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def settings(tmp_path: Path, database_url: str) -> Settings:
    return Settings(
        data_dir=tmp_path / "data", database_url=database_url, lease_s=30, max_error_retries=1
    )


@pytest.fixture
def svc(settings: Settings, clock: FakeClock) -> Iterator[Service]:
    app = create_app(settings, clock=clock, background=False)
    with TestClient(app) as client:
        tokens = {}
        with db.transaction(app.state.sessions) as s:
            for role in auth.ROLES:
                tokens[role] = auth.create_token(s, name=f"t-{role}", role=role)[1]  # type: ignore[arg-type]
        yield Service(app, client, clock, tokens)
