"""The FastAPI application: `create_app(settings, clock=...)`."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from datetime import UTC, datetime

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from api import db
from api.config import Settings
from api.definitions import DefinitionError
from api.queue import QueueError
from api.service import Clock, Service

log = logging.getLogger("api")

TAGS = [
    {"name": "campaigns", "description": "Start (202), follow, cancel; reports."},
    {"name": "runs", "description": "Individual runs: state, metrics, verdict, artifacts."},
    {"name": "rigs", "description": "Registered benches and their state."},
    {"name": "definitions", "description": "Stored scenarios and campaigns."},
    {"name": "agents", "description": "What rig agents call: claim, lease, results."},
    {"name": "schedules", "description": "Cron schedules that start campaigns."},
    {"name": "baselines", "description": "Pinned results; regressions; trends."},
    {"name": "tokens", "description": "API tokens (admin)."},
    {"name": "service", "description": "Health."},
]


def utc_clock() -> datetime:
    return datetime.now(UTC)


def create_app(
    settings: Settings | None = None,
    *,
    clock: Clock = utc_clock,
    background: bool = True,
    migrate: bool = True,
) -> FastAPI:
    """The app on `settings` (from the environment by default).

    background: run the sweep loop (lease expiry, schedules) every `sweep_interval_s`;
    tests that drive time themselves turn it off and call `app.state.service.tick`.
    """
    settings = settings or Settings.from_env()
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    engine = db.make_engine(settings.db_url)
    if migrate:
        db.migrate(engine)
    service = Service(settings, clock)
    sessions = db.session_factory(engine)
    sessions.configure(info={"on_campaign_finished": service.on_campaign_finished})

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await app.state.mqtt.start()  # no-op without HIL_MQTT_URL
        task = asyncio.create_task(_sweeper(app)) if background else None
        try:
            yield
        finally:
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            await app.state.mqtt.stop()
            engine.dispose()

    app = FastAPI(
        title="bicycle-hil service",
        version="1",
        description=(
            "REST-triggered HIL campaigns on rig agents, nightly regression against "
            "baselines. Authenticate with `Authorization: Bearer <token>` "
            "(`hil token create`)."
        ),
        openapi_tags=TAGS,
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.engine = engine
    app.state.sessions = sessions
    app.state.service = service
    from api import mqtt_bridge

    mqtt_bridge.install(app, settings.mqtt_url)

    @app.exception_handler(DefinitionError)
    async def _definition_error(_req: Request, exc: DefinitionError) -> JSONResponse:
        loc = exc.field.split(".")
        return JSONResponse(
            status_code=422,
            content={"detail": [{"loc": loc, "msg": exc.message, "type": "value_error"}]},
        )

    @app.exception_handler(QueueError)
    async def _queue_error(_req: Request, exc: QueueError) -> JSONResponse:
        return JSONResponse(status_code=exc.status, content={"detail": exc.detail})

    from api.routes import router

    app.include_router(router)
    from api.metrics import router as metrics_router

    app.include_router(metrics_router)

    from api.dashboard import router as dashboard_router

    app.include_router(dashboard_router)
    return app


async def _sweeper(app: FastAPI) -> None:
    service: Service = app.state.service
    while True:
        try:
            await asyncio.to_thread(_tick, app)
        except Exception:  # keep sweeping: one bad tick must not stop lease expiry
            log.exception("sweep failed")
        await asyncio.sleep(service.settings.sweep_interval_s)


def _tick(app: FastAPI) -> dict[str, list[int]]:
    with db.transaction(app.state.sessions) as s:
        return app.state.service.tick(s)
