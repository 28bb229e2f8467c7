"""Dashboard pages, its static files and the two data routes the REST API lacks: a run's
decimated series (for the lean/effort plot) and a live stream of a running run."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import jinja2
import numpy as np
from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.responses import HTMLResponse, Response, StreamingResponse
from sqlalchemy import select

from api.db import transaction
from api.models import Artifact, Run
from api.routes import Viewer, _safe_file
from api.schemas import TERMINAL_RUN_STATES

HERE = Path(__file__).resolve().parent
STATIC_DIR = HERE / "static"
TRACE_ARTIFACT = "trace/trace.npz"

# Only these files are served: no directory listing, no path handling at all.
STATIC_FILES: dict[str, str] = {
    "dashboard.js": "text/javascript; charset=utf-8",
    "dashboard.css": "text/css; charset=utf-8",
}

_env = jinja2.Environment(
    loader=jinja2.FileSystemLoader(str(HERE / "templates")),
    autoescape=True,  # every page: data never reaches HTML unescaped
    undefined=jinja2.StrictUndefined,
)

# Pages and static files are public shells (like /docs) and stay out of the OpenAPI
# document; the data routes are in it, so tests/api/test_api_auth.py covers them too.
router = APIRouter(prefix="/ui")
PAGE = {"response_class": HTMLResponse, "include_in_schema": False}

PAGES: dict[str, tuple[str, str]] = {
    "overview": ("overview.html", "Overview"),
    "rigs": ("rigs.html", "Rigs"),
    "campaigns": ("campaigns.html", "Campaigns"),
    "campaign": ("campaign.html", "Campaign"),
    "run": ("run.html", "Run"),
    "trends": ("trends.html", "Trends and regressions"),
}


def _page(page: str, **ids: int) -> HTMLResponse:
    template, title = PAGES[page]
    html = _env.get_template(template).render(page=page, title=title, ids=ids)
    # The pages hold no data, but a framed dashboard could still be click-jacked into
    # pressing "cancel"; scripts only from here (no inline script anywhere).
    headers = {
        "Content-Security-Policy": (
            "default-src 'self'; img-src 'self' blob: data:; style-src 'self'; "
            "script-src 'self'; frame-ancestors 'none'"
        ),
        "X-Content-Type-Options": "nosniff",
        "Cache-Control": "no-store",
    }
    return HTMLResponse(html, headers=headers)


@router.get("", **PAGE)
@router.get("/", **PAGE)
def overview() -> HTMLResponse:
    return _page("overview")


@router.get("/rigs", **PAGE)
def rigs_page() -> HTMLResponse:
    return _page("rigs")


@router.get("/campaigns", **PAGE)
def campaigns_page() -> HTMLResponse:
    return _page("campaigns")


@router.get("/campaigns/{campaign_id}", **PAGE)
def campaign_page(campaign_id: int) -> HTMLResponse:
    return _page("campaign", campaign_id=campaign_id)


@router.get("/runs/{run_id}", **PAGE)
def run_page(run_id: int) -> HTMLResponse:
    return _page("run", run_id=run_id)


@router.get("/trends", **PAGE)
def trends_page() -> HTMLResponse:
    return _page("trends")


@router.get("/static/{name}", include_in_schema=False)
def static_file(name: str) -> Response:
    ctype = STATIC_FILES.get(name)
    if ctype is None:
        raise HTTPException(404, f"static file {name!r} not found")
    return Response((STATIC_DIR / name).read_bytes(), media_type=ctype)


# --- data ---------------------------------------------------------------------------------


@router.get("/api/catalog", tags=["dashboard"])
def catalog(_p: Viewer) -> dict[str, Any]:
    """What the "start" form offers: built-in matrix campaigns, scenarios, controllers."""
    from hil.campaign.model import builtin_campaigns, load_campaign
    from hil.controllers import controller_names
    from hil.scenario import builtin_scenarios

    camps = []
    for name in builtin_campaigns():
        c = load_campaign(name)
        if c.kind == "matrix":  # the service refuses envelope campaigns
            camps.append({"name": name, "description": c.description})
    return {
        "campaigns": camps,
        "scenarios": sorted(builtin_scenarios()),
        "controllers": list(controller_names()),
        "backends": ["native", "virtual", "serial"],
    }


def _finite(xs: np.ndarray, scale: float = 1.0) -> list[float | None]:
    return [float(v) * scale if math.isfinite(float(v)) else None for v in xs]


def load_series(data_dir: Path, rel_path: str, points: int) -> dict[str, Any]:
    """t, lean (deg), lean setpoint (deg) and flywheel duty, decimated to ≤ `points`."""
    f = _safe_file(data_dir, rel_path)
    with np.load(f, allow_pickle=False) as z:
        n = len(z["t"])
        step = max(1, math.ceil(n / points))
        deg = 180.0 / math.pi
        out: dict[str, Any] = {
            "n": n,
            "every": step,
            "t": _finite(z["t"][::step]),
            "theta_deg": _finite(z["theta"][::step], deg),
            "duty_lean": _finite(z["duty_lean"][::step]),
        }
        if "theta_ref" in z.files:
            out["theta_ref_deg"] = _finite(z["theta_ref"][::step], deg)
    return out


def _trace_path(request: Request, run_id: int) -> str | None:
    with transaction(request.app.state.sessions) as s:
        a = s.scalar(
            select(Artifact)
            .where(Artifact.run_id == run_id, Artifact.name == TRACE_ARTIFACT)
            .order_by(Artifact.attempt.desc())
            .limit(1)
        )
        return None if a is None else a.path


@router.get("/api/runs/{run_id}/series", tags=["dashboard"])
def run_series(
    request: Request,
    run_id: int,
    _p: Viewer,
    points: int = Query(1500, ge=10, le=20000),
) -> dict[str, Any]:
    """The run's trace (latest attempt) decimated for plotting."""
    rel = _trace_path(request, run_id)
    if rel is None:
        raise HTTPException(404, f"trace of run {run_id} not found (not finished yet?)")
    return load_series(request.app.state.service.data_dir, rel, points)


def _run_state(request: Request, run_id: int) -> dict[str, Any] | None:
    with transaction(request.app.state.sessions) as s:
        r = s.get(Run, run_id)
        if r is None:
            return None
        return {
            "id": r.id,
            "state": r.state,
            "attempt": r.attempt,
            "rig": r.rig_name,
            "started_at": r.started_at.isoformat() if r.started_at else None,
            "duration_s": _duration(r),
        }


def _duration(r: Run) -> float | None:
    # The stored scenario is SI data already (validated when the campaign started).
    d = r.scenario.get("duration") if isinstance(r.scenario, dict) else None
    return float(d) if isinstance(d, int | float) else None


def _sse(event: str, data: Any) -> bytes:
    return f"event: {event}\ndata: {json.dumps(data, allow_nan=False)}\n\n".encode()


async def _telemetry(request: Request, run_id: int, out: asyncio.Queue[dict[str, Any]]) -> None:
    """Forward the agents' MQTT telemetry of the run through the service's MQTT bridge
    (one subscription per viewer; ends at once when the service has no broker)."""
    deg = 180.0 / math.pi
    async for payload in request.app.state.mqtt.subscribe_run(run_id):
        await out.put(
            {
                "seq": payload.seq,
                "t": [s.t for s in payload.samples],
                "theta_deg": [None if s.theta is None else s.theta * deg for s in payload.samples],
                "duty_lean": [s.duty_lean for s in payload.samples],
            }
        )


@router.get("/api/runs/{run_id}/live", tags=["dashboard"])
async def run_live(
    request: Request,
    run_id: int,
    _p: Viewer,
    poll_s: float = Query(0.5, ge=0.1, le=10.0),
) -> StreamingResponse:
    """Server-sent events: `state` on every change of the run, `samples` for each MQTT
    telemetry batch (when the service has a broker), then `series` (the stored trace,
    decimated) and `end` once the run is over."""
    first = await asyncio.to_thread(_run_state, request, run_id)
    if first is None:
        raise HTTPException(404, f"run {run_id} not found")

    async def stream() -> AsyncIterator[bytes]:
        samples: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=256)
        tele = asyncio.create_task(_telemetry(request, run_id, samples))
        last: dict[str, Any] | None = None
        try:
            while True:
                st = await asyncio.to_thread(_run_state, request, run_id)
                if st is None:
                    yield _sse("end", {"state": "deleted"})
                    return
                if st != last:
                    yield _sse("state", st)
                    last = st
                while not samples.empty():
                    yield _sse("samples", samples.get_nowait())
                if st["state"] in TERMINAL_RUN_STATES:
                    rel = await asyncio.to_thread(_trace_path, request, run_id)
                    if rel is not None:
                        data_dir = request.app.state.service.data_dir
                        series = await asyncio.to_thread(load_series, data_dir, rel, 1500)
                        yield _sse("series", series)
                    yield _sse("end", {"state": st["state"]})
                    return
                if await request.is_disconnected():
                    return
                yield b": keep-alive\n\n"
                await asyncio.sleep(poll_s)
        finally:
            tele.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await tele

    return StreamingResponse(
        stream(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"},
    )
