"""REST routes. Every write names its required role (`api.auth.require`)."""

from __future__ import annotations

import hashlib
import mimetypes
import re
from datetime import datetime
from pathlib import Path
from typing import Annotated, Any, TypeVar

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response, status
from fastapi.responses import FileResponse
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from api import auth, definitions, queue, regression, scheduler
from api.auth import Principal, require
from api.db import transaction
from api.definitions import DefinitionError
from api.models import (
    ApiToken,
    Artifact,
    Baseline,
    Campaign,
    CampaignDef,
    Rig,
    Run,
    RunAttempt,
    ScenarioDef,
    Schedule,
)
from api.schemas import (
    AgentHello,
    ArtifactOut,
    AttemptOut,
    BaselineIn,
    BaselineOut,
    CampaignCreated,
    CampaignOut,
    CampaignProgress,
    CampaignStart,
    ClaimIn,
    ClaimOut,
    DefinitionOut,
    LeaseIn,
    LeaseOut,
    Page,
    ResultIn,
    ResultOut,
    RigIn,
    RigOut,
    RigPatch,
    RunOut,
    ScheduleIn,
    ScheduleOut,
    SchedulePatch,
    TokenCreated,
    TokenIn,
    TokenOut,
    Trend,
    TrendPoint,
)
from api.service import Service

router = APIRouter()

Viewer = Annotated[Principal, Depends(require("viewer"))]
Operator = Annotated[Principal, Depends(require("operator"))]
Admin = Annotated[Principal, Depends(require("admin"))]
Agent = Annotated[Principal, Depends(require("agent"))]

_ARTIFACT_PART = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}$")


def _svc(request: Request) -> Service:
    return request.app.state.service


def _tx(request: Request) -> Any:
    return transaction(request.app.state.sessions)


def _page_args(request: Request, limit: int, offset: int) -> tuple[int, int]:
    mx = _svc(request).settings.limits.max_page_size
    if limit > mx:
        raise DefinitionError("query.limit", f"{limit} is over the maximum page size {mx}")
    return limit, offset


Limit = Annotated[int, Query(ge=1, description="page size")]
Offset = Annotated[int, Query(ge=0)]


def _page(session: Session, q: Any, limit: int, offset: int, conv: Any) -> dict[str, Any]:
    total = session.scalar(select(func.count()).select_from(q.order_by(None).subquery())) or 0
    items = [conv(x) for x in session.scalars(q.limit(limit).offset(offset))]
    return {"items": items, "total": int(total), "limit": limit, "offset": offset}


_M = TypeVar("_M")


def _404(what: str) -> HTTPException:
    return HTTPException(status.HTTP_404_NOT_FOUND, f"{what} not found")


def _get_or_404(s: Session, model: type[_M], key: object, what: str) -> _M:
    """The row with primary key `key`, or a 404 naming `what`."""
    row = s.get(model, key)
    if row is None:
        raise _404(what)
    return row


# --- service --------------------------------------------------------------------------------


@router.get("/health", tags=["service"])
def health(request: Request) -> dict[str, Any]:
    with _tx(request) as s:
        s.execute(select(1))
    return {"status": "ok", "database": request.app.state.engine.dialect.name}


# --- rigs -----------------------------------------------------------------------------------


def _rig_out(session: Session, rig: Rig, svc: Service) -> RigOut:
    cur = queue.rig_current_run(session, rig.name)
    now = svc.clock()
    if rig.maintenance:
        state = "maintenance"
    elif cur is not None:
        state = "busy"
    elif (rig.agent_info or {}).get("presence") == "lost":  # its agent's MQTT will
        state = "lost"
    elif (
        rig.last_seen_at is None
        or (now - rig.last_seen_at).total_seconds() > svc.settings.offline_after_s
    ):
        state = "offline"
    else:
        state = "idle"
    return RigOut(
        name=rig.name,
        backend=rig.backend,  # type: ignore[arg-type]
        port=rig.port,
        options=rig.options,
        firmware_build=rig.firmware_build,
        state=state,  # type: ignore[arg-type]
        current_run_id=cur.id if cur else None,
        last_seen_at=rig.last_seen_at,
        created_at=rig.created_at,
    )


@router.get("/rigs", tags=["rigs"], response_model=Page[RigOut])
def list_rigs(
    request: Request,
    _p: Viewer,
    limit: Limit = 50,
    offset: Offset = 0,
    backend: str | None = None,
    state: str | None = None,
) -> dict[str, Any]:
    limit, offset = _page_args(request, limit, offset)
    svc = _svc(request)
    with _tx(request) as s:
        q = select(Rig).order_by(Rig.name)
        if backend:
            q = q.where(Rig.backend == backend)
        rows = [_rig_out(s, r, svc) for r in s.scalars(q)]
    if state:
        rows = [r for r in rows if r.state == state]
    return {
        "items": rows[offset : offset + limit],
        "total": len(rows),
        "limit": limit,
        "offset": offset,
    }


@router.post("/rigs", tags=["rigs"], status_code=201, response_model=RigOut)
def create_rig(request: Request, body: RigIn, _p: Admin) -> RigOut:
    with _tx(request) as s:
        if s.scalar(select(Rig).where(Rig.name == body.name)) is not None:
            raise HTTPException(409, f"rig {body.name!r} already exists")
        rig = Rig(**body.model_dump())
        s.add(rig)
        s.flush()
        return _rig_out(s, rig, _svc(request))


@router.get("/rigs/{name}", tags=["rigs"], response_model=RigOut)
def get_rig(request: Request, name: str, _p: Viewer) -> RigOut:
    with _tx(request) as s:
        rig = s.scalar(select(Rig).where(Rig.name == name))
        if rig is None:
            raise _404(f"rig {name!r}")
        return _rig_out(s, rig, _svc(request))


@router.patch("/rigs/{name}", tags=["rigs"], response_model=RigOut)
def patch_rig(request: Request, name: str, body: RigPatch, _p: Admin) -> RigOut:
    with _tx(request) as s:
        rig = s.scalar(select(Rig).where(Rig.name == name))
        if rig is None:
            raise _404(f"rig {name!r}")
        for k, v in body.model_dump(exclude_unset=True).items():
            setattr(rig, k, v)
        s.flush()
        return _rig_out(s, rig, _svc(request))


@router.delete("/rigs/{name}", tags=["rigs"], status_code=204)
def delete_rig(request: Request, name: str, _p: Admin) -> Response:
    with _tx(request) as s:
        rig = s.scalar(select(Rig).where(Rig.name == name))
        if rig is None:
            raise _404(f"rig {name!r}")
        if queue.rig_current_run(s, name) is not None:
            raise HTTPException(409, f"rig {name!r} is running a run; cancel it first")
        s.delete(rig)
    return Response(status_code=204)


# --- stored definitions -----------------------------------------------------------------------


def _def_out(row: ScenarioDef | CampaignDef, summary: dict[str, Any]) -> DefinitionOut:
    return DefinitionOut(
        name=row.name,
        data=row.data,
        summary=summary,
        created_at=row.created_at,
        updated_at=row.updated_at,
    )


def _scen_out(row: ScenarioDef) -> DefinitionOut:
    from hil.scenario import Scenario

    return _def_out(row, definitions.scenario_summary(Scenario.model_validate(row.data)))


@router.get("/scenarios", tags=["definitions"], response_model=Page[DefinitionOut])
def list_scenarios(
    request: Request,
    _p: Viewer,
    limit: Limit = 50,
    offset: Offset = 0,
    tag: str | None = None,
) -> dict[str, Any]:
    limit, offset = _page_args(request, limit, offset)
    with _tx(request) as s:
        q = select(ScenarioDef).order_by(ScenarioDef.name)
        if tag:
            rows = [r for r in s.scalars(q) if tag in (r.data.get("tags") or [])]
            return {
                "items": [_scen_out(r) for r in rows[offset : offset + limit]],
                "total": len(rows),
                "limit": limit,
                "offset": offset,
            }
        return _page(s, q, limit, offset, _scen_out)


@router.put(
    "/scenarios/{name}",
    tags=["definitions"],
    response_model=DefinitionOut,
    openapi_extra={
        "requestBody": {
            "content": {
                "application/json": {
                    "example": {
                        "name": "short_balance",
                        "duration": 2.0,
                        "controller": {"name": "pid"},
                        "initial": {"theta": "1.5 deg"},
                        "criteria": [{"metric": "fell", "op": "==", "limit": False}],
                    }
                }
            }
        }
    },
)
def put_scenario(request: Request, name: str, body: dict[str, Any], _p: Operator) -> DefinitionOut:
    """Store (create or replace) a scenario; validated exactly like a scenario file."""
    if body.get("name") != name:
        raise DefinitionError("body.name", f"must equal the URL's name {name!r}")
    scen = definitions.validate_scenario(body, _svc(request).settings.limits)
    data = scen.to_data()
    with _tx(request) as s:
        row = s.scalar(select(ScenarioDef).where(ScenarioDef.name == name))
        now = _svc(request).clock()
        if row is None:
            row = ScenarioDef(name=name, data=data, created_at=now, updated_at=now)
            s.add(row)
        else:
            row.data, row.updated_at = data, now
        s.flush()
        return _def_out(row, definitions.scenario_summary(scen))


@router.get("/scenarios/{name}", tags=["definitions"], response_model=DefinitionOut)
def get_scenario(request: Request, name: str, _p: Viewer) -> DefinitionOut:
    with _tx(request) as s:
        row = s.scalar(select(ScenarioDef).where(ScenarioDef.name == name))
        if row is None:
            raise _404(f"scenario {name!r}")
        return _scen_out(row)


@router.delete("/scenarios/{name}", tags=["definitions"], status_code=204)
def delete_scenario(request: Request, name: str, _p: Operator) -> Response:
    with _tx(request) as s:
        row = s.scalar(select(ScenarioDef).where(ScenarioDef.name == name))
        if row is None:
            raise _404(f"scenario {name!r}")
        s.delete(row)
    return Response(status_code=204)


def _camp_def_out(request: Request, s: Session, row: CampaignDef) -> DefinitionOut:
    camp = definitions.validate_campaign(
        s, _svc(request).data_dir, row.data, _svc(request).settings.limits
    )
    return _def_out(row, definitions.campaign_summary(camp))


@router.get("/campaign-definitions", tags=["definitions"], response_model=Page[DefinitionOut])
def list_campaign_defs(
    request: Request, _p: Viewer, limit: Limit = 50, offset: Offset = 0
) -> dict[str, Any]:
    limit, offset = _page_args(request, limit, offset)
    with _tx(request) as s:
        q = select(CampaignDef).order_by(CampaignDef.name)
        return _page(s, q, limit, offset, lambda r: _camp_def_out(request, s, r))


@router.put("/campaign-definitions/{name}", tags=["definitions"], response_model=DefinitionOut)
def put_campaign_def(
    request: Request, name: str, body: dict[str, Any], _p: Operator
) -> DefinitionOut:
    """Store a campaign; validated like a campaign file (its matrix is expanded to check)."""
    if body.get("name") != name:
        raise DefinitionError("body.name", f"must equal the URL's name {name!r}")
    svc = _svc(request)
    with _tx(request) as s:
        camp = definitions.validate_campaign(s, svc.data_dir, body, svc.settings.limits, "body")
        if camp.kind == "matrix":
            definitions.plan_campaign(camp, svc.settings.limits, "body")
        row = s.scalar(select(CampaignDef).where(CampaignDef.name == name))
        now = svc.clock()
        if row is None:
            row = CampaignDef(name=name, data=dict(body), created_at=now, updated_at=now)
            s.add(row)
        else:
            row.data, row.updated_at = dict(body), now
        s.flush()
        return _def_out(row, definitions.campaign_summary(camp))


@router.get("/campaign-definitions/{name}", tags=["definitions"], response_model=DefinitionOut)
def get_campaign_def(request: Request, name: str, _p: Viewer) -> DefinitionOut:
    with _tx(request) as s:
        row = s.scalar(select(CampaignDef).where(CampaignDef.name == name))
        if row is None:
            raise _404(f"campaign definition {name!r}")
        return _camp_def_out(request, s, row)


@router.delete("/campaign-definitions/{name}", tags=["definitions"], status_code=204)
def delete_campaign_def(request: Request, name: str, _p: Operator) -> Response:
    with _tx(request) as s:
        row = s.scalar(select(CampaignDef).where(CampaignDef.name == name))
        if row is None:
            raise _404(f"campaign definition {name!r}")
        s.delete(row)
    return Response(status_code=204)


# --- campaigns ----------------------------------------------------------------------------------


def _camp_out(s: Session, c: Campaign) -> CampaignOut:
    by_state = queue.progress(s, c.id)
    total = sum(by_state.values())
    done = sum(n for st, n in by_state.items() if st in queue.TERMINAL_RUN_STATES)
    report = None
    if c.report_dir:
        report = {
            "index.html": f"/campaigns/{c.id}/report/index.html",
            "junit.xml": f"/campaigns/{c.id}/report/junit.xml",
        }
    return CampaignOut(
        id=c.id,
        name=c.name,
        state=c.state,
        priority=c.priority,  # type: ignore[arg-type]
        backend=c.backend,
        mode=c.mode,  # type: ignore[arg-type]
        schedule_id=c.schedule_id,
        baseline_id=c.baseline_id,
        created_by=c.created_by,
        created_at=c.created_at,
        finished_at=c.finished_at,
        progress=CampaignProgress(total=total, done=done, by_state=by_state),
        summary=c.summary,
        comparison=c.comparison,
        report=report,
    )


@router.post("/campaigns", tags=["campaigns"], status_code=202, response_model=CampaignCreated)
def start_campaign(request: Request, body: CampaignStart, p: Operator) -> CampaignCreated:
    """Queue a campaign; returns at once. Follow it at `url`."""
    with _tx(request) as s:
        camp = _svc(request).start_campaign(s, body, created_by=p.name)
        n = len(camp.runs)
        return CampaignCreated(id=camp.id, runs=n, url=f"/campaigns/{camp.id}")


@router.get("/campaigns", tags=["campaigns"], response_model=Page[CampaignOut])
def list_campaigns(
    request: Request,
    _p: Viewer,
    limit: Limit = 50,
    offset: Offset = 0,
    state: str | None = None,
    name: str | None = None,
    schedule_id: int | None = None,
) -> dict[str, Any]:
    limit, offset = _page_args(request, limit, offset)
    with _tx(request) as s:
        q = select(Campaign).order_by(Campaign.id.desc())
        if state:
            q = q.where(Campaign.state == state)
        if name:
            q = q.where(Campaign.name == name)
        if schedule_id is not None:
            q = q.where(Campaign.schedule_id == schedule_id)
        return _page(s, q, limit, offset, lambda c: _camp_out(s, c))


@router.get("/campaigns/{campaign_id}", tags=["campaigns"], response_model=CampaignOut)
def get_campaign(request: Request, campaign_id: int, _p: Viewer) -> CampaignOut:
    with _tx(request) as s:
        c = _get_or_404(s, Campaign, campaign_id, f"campaign {campaign_id}")
        return _camp_out(s, c)


@router.post("/campaigns/{campaign_id}/cancel", tags=["campaigns"], response_model=CampaignOut)
def cancel_campaign(request: Request, campaign_id: int, _p: Operator) -> CampaignOut:
    """Queued runs are aborted now; running ones stop at their agent's next renewal."""
    with _tx(request) as s:
        c = _get_or_404(s, Campaign, campaign_id, f"campaign {campaign_id}")
        queue.cancel_campaign(s, c, now=_svc(request).clock())
        return _camp_out(s, c)


def _safe_file(root: Path, rel: str) -> Path:
    """`root/rel`, refusing anything that resolves outside `root` (path traversal)."""
    if not rel or "\\" in rel or any(p in ("", ".", "..") for p in rel.split("/")):
        raise HTTPException(400, f"path {rel!r}: not a plain relative path")
    base = root.resolve()
    p = (base / rel).resolve()
    if not p.is_relative_to(base):
        raise HTTPException(400, f"path {rel!r}: outside the allowed directory")
    if not p.is_file():
        raise _404(f"file {rel!r}")
    return p


@router.get(
    "/campaigns/{campaign_id}/report/{path:path}", tags=["campaigns"], response_class=FileResponse
)
def campaign_report(request: Request, campaign_id: int, path: str, _p: Viewer) -> FileResponse:
    """The campaign's HTML report, JUnit XML and plots (once it has finished)."""
    with _tx(request) as s:
        c = _get_or_404(s, Campaign, campaign_id, f"campaign {campaign_id}")
        if not c.report_dir:
            raise _404(f"report of campaign {campaign_id} (state {c.state})")
        root = _svc(request).data_dir / c.report_dir
    f = _safe_file(root, path)
    return FileResponse(f, media_type=mimetypes.guess_type(f.name)[0] or "application/octet-stream")


# --- runs -----------------------------------------------------------------------------------


def _run_out(s: Session, r: Run) -> RunOut:
    atts = list(
        s.scalars(select(RunAttempt).where(RunAttempt.run_id == r.id).order_by(RunAttempt.number))
    )
    arts = list(
        s.scalars(
            select(Artifact)
            .where(Artifact.run_id == r.id)
            .order_by(Artifact.attempt, Artifact.name)
        )
    )
    return RunOut(
        id=r.id,
        campaign_id=r.campaign_id,
        index=r.index,
        case=r.case,
        scenario_name=r.scenario_name,
        controller=r.controller,
        seed=r.seed,
        params=r.params,
        backend=r.backend,
        mode=r.mode,
        priority=r.priority,  # type: ignore[arg-type]
        state=r.state,
        attempt=r.attempt,
        rig_name=r.rig_name,  # type: ignore[arg-type]
        started_at=r.started_at,
        finished_at=r.finished_at,
        metrics=r.metrics,
        verdict=r.verdict,
        reasons=r.reasons,
        attempts=[
            AttemptOut(
                number=a.number,
                rig_name=a.rig_name,
                started_at=a.started_at,
                ended_at=a.ended_at,
                outcome=a.outcome,
                reason=a.reason,
            )
            for a in atts
        ],
        artifacts=[
            ArtifactOut(
                name=a.name,
                attempt=a.attempt,
                size=a.size,
                sha256=a.sha256,
                content_type=a.content_type,
                url=f"/runs/{r.id}/artifacts/{a.name}?attempt={a.attempt}",
            )
            for a in arts
        ],
    )


@router.get("/runs", tags=["runs"], response_model=Page[RunOut])
def list_runs(
    request: Request,
    _p: Viewer,
    limit: Limit = 50,
    offset: Offset = 0,
    campaign_id: int | None = None,
    state: str | None = None,
    scenario: str | None = None,
    controller: str | None = None,
    rig: str | None = None,
) -> dict[str, Any]:
    limit, offset = _page_args(request, limit, offset)
    with _tx(request) as s:
        q = select(Run).order_by(Run.id)
        for col, val in (
            (Run.campaign_id, campaign_id),
            (Run.state, state),
            (Run.scenario_name, scenario),
            (Run.controller, controller),
            (Run.rig_name, rig),
        ):
            if val is not None:
                q = q.where(col == val)
        return _page(s, q, limit, offset, lambda r: _run_out(s, r))


@router.get("/runs/{run_id}", tags=["runs"], response_model=RunOut)
def get_run(request: Request, run_id: int, _p: Viewer) -> RunOut:
    with _tx(request) as s:
        r = _get_or_404(s, Run, run_id, f"run {run_id}")
        return _run_out(s, r)


@router.post("/runs/{run_id}/cancel", tags=["runs"], response_model=RunOut)
def cancel_run(request: Request, run_id: int, _p: Operator) -> RunOut:
    with _tx(request) as s:
        r = _get_or_404(s, Run, run_id, f"run {run_id}")
        queue.cancel_run(s, r, now=_svc(request).clock())
        return _run_out(s, r)


@router.get("/runs/{run_id}/artifacts/{name:path}", tags=["runs"], response_class=FileResponse)
def download_artifact(
    request: Request, run_id: int, name: str, _p: Viewer, attempt: int | None = None
) -> FileResponse:
    """An artifact of the run (latest attempt that has it unless `attempt` is given)."""
    _check_artifact_name(name)
    with _tx(request) as s:
        q = select(Artifact).where(Artifact.run_id == run_id, Artifact.name == name)
        if attempt is not None:
            q = q.where(Artifact.attempt == attempt)
        a = s.scalar(q.order_by(Artifact.attempt.desc()).limit(1))
        if a is None:
            raise _404(f"artifact {name!r} of run {run_id}")
        path, ctype = a.path, a.content_type
    f = _safe_file(_svc(request).data_dir, path)
    return FileResponse(f, media_type=ctype, filename=Path(name).name)


def _check_artifact_name(name: str) -> None:
    parts = name.split("/")
    if len(parts) > 4 or not all(_ARTIFACT_PART.match(p) for p in parts):
        raise HTTPException(
            400,
            f"artifact name {name!r}: plain relative names only "
            "(letters, digits, '_', '-', '.'; no '..')",
        )


# --- agents ---------------------------------------------------------------------------------


def _agent_rig(s: Session, rig: str) -> Rig:
    row = s.scalar(select(Rig).where(Rig.name == rig))
    if row is None:
        raise _404(f"rig {rig!r}")
    return row


@router.post("/agents/{rig}/hello", tags=["agents"], response_model=RigOut)
def agent_hello(request: Request, rig: str, body: AgentHello, _p: Agent) -> RigOut:
    """An agent (re)started for `rig`: any run still marked running there is interrupted."""
    svc = _svc(request)
    with _tx(request) as s:
        row = _agent_rig(s, rig)
        now = svc.clock()
        queue.agent_restarted(s, rig, now=now)
        row.last_seen_at = now
        row.agent_info = {"agent": body.agent, **body.info}
        if body.firmware_build:
            row.firmware_build = body.firmware_build
        s.flush()
        return _rig_out(s, row, svc)


@router.post(
    "/agents/{rig}/claim",
    tags=["agents"],
    response_model=ClaimOut,
    responses={204: {"description": "nothing to run"}},
)
def agent_claim(request: Request, rig: str, body: ClaimIn, _p: Agent) -> Any:
    """Lease the next run this rig can take (priority, then age); 204 when there is none."""
    svc = _svc(request)
    with _tx(request) as s:
        row = _agent_rig(s, rig)
        run = queue.claim(s, rig, now=svc.clock(), lease_s=svc.settings.lease_s)
        if run is None:
            return Response(status_code=204)
        assert run.lease_expires_at is not None
        return ClaimOut(
            run_id=run.id,
            attempt=run.attempt,
            lease_s=svc.settings.lease_s,
            lease_expires_at=run.lease_expires_at,
            timeout_s=run.timeout_s,
            backend=run.backend,
            mode=run.mode,  # type: ignore[arg-type]
            port=row.port,
            options=row.options,
            scenario=run.scenario,
            case=run.case,
        )


@router.post("/runs/{run_id}/lease", tags=["agents"], response_model=LeaseOut)
def renew_lease(request: Request, run_id: int, body: LeaseIn, _p: Agent) -> LeaseOut:
    """Keep the run; the answer says whether to stop (cancelled, or over its timeout)."""
    svc = _svc(request)
    with _tx(request) as s:
        run, reason = queue.renew(
            s, run_id, body.attempt, now=svc.clock(), lease_s=svc.settings.lease_s
        )
        assert run.lease_expires_at is not None
        out = LeaseOut(
            lease_expires_at=run.lease_expires_at, cancel=reason is not None, reason=reason
        )
    return out


@router.put(
    "/runs/{run_id}/attempts/{attempt}/artifacts/{name:path}",
    tags=["agents"],
    response_model=ArtifactOut,
    openapi_extra={"requestBody": {"content": {"application/octet-stream": {}}}},
)
async def upload_artifact(
    request: Request, run_id: int, attempt: int, name: str, _p: Agent
) -> ArtifactOut:
    """Idempotent: the same bytes again answer 200; different bytes after the result, 409."""
    _check_artifact_name(name)
    svc = _svc(request)
    body = await request.body()
    if len(body) > svc.settings.limits.max_artifact_bytes:
        raise DefinitionError("body", f"{len(body)} bytes is over the artifact size limit")
    ctype = request.headers.get("content-type") or mimetypes.guess_type(name)[0]
    import asyncio

    return await asyncio.to_thread(
        _store_artifact,
        request,
        run_id,
        attempt,
        name,
        body,
        ctype or "application/octet-stream",
    )


def _store_artifact(
    request: Request, run_id: int, attempt: int, name: str, body: bytes, ctype: str
) -> ArtifactOut:
    svc = _svc(request)
    sha = hashlib.sha256(body).hexdigest()
    with _tx(request) as s:
        att = s.scalar(
            select(RunAttempt).where(RunAttempt.run_id == run_id, RunAttempt.number == attempt)
        )
        if att is None:
            raise _404(f"run {run_id} attempt {attempt}")
        a = s.scalar(
            select(Artifact).where(
                Artifact.run_id == run_id, Artifact.attempt == attempt, Artifact.name == name
            )
        )
        if a is not None and a.sha256 == sha:
            return _art_out(run_id, a)
        if att.outcome != "running":
            raise HTTPException(
                409, f"run {run_id} attempt {attempt} is {att.outcome}; its artifacts are final"
            )
        rel = Path("artifacts") / "runs" / str(run_id) / str(attempt) / name
        dst = svc.data_dir / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = dst.with_name(dst.name + ".part")
        tmp.write_bytes(body)
        tmp.replace(dst)  # atomic: a reader never sees half a file
        if a is None:
            a = Artifact(run_id=run_id, attempt=attempt, name=name)
            s.add(a)
        a.path, a.size, a.sha256, a.content_type = rel.as_posix(), len(body), sha, ctype
        a.created_at = svc.clock()
        s.flush()
        return _art_out(run_id, a)


def _art_out(run_id: int, a: Artifact) -> ArtifactOut:
    return ArtifactOut(
        name=a.name,
        attempt=a.attempt,
        size=a.size,
        sha256=a.sha256,
        content_type=a.content_type,
        url=f"/runs/{run_id}/artifacts/{a.name}?attempt={a.attempt}",
    )


@router.put("/runs/{run_id}/attempts/{attempt}/result", tags=["agents"], response_model=ResultOut)
def upload_result(
    request: Request, run_id: int, attempt: int, body: ResultIn, _p: Agent
) -> ResultOut:
    """Idempotent on (run, attempt): a retried identical upload never duplicates a result."""
    from pydantic import ValidationError

    from hil.report import RunRecord

    try:
        rec = RunRecord.model_validate(body.record)
    except ValidationError as e:
        first = e.errors()[0]
        raise DefinitionError(
            "body.record." + ".".join(str(x) for x in first["loc"]), first["msg"]
        ) from None
    svc = _svc(request)
    with _tx(request) as s:
        run, dup = queue.complete(
            s,
            run_id,
            attempt,
            outcome=rec.outcome.value,
            record=rec.model_dump(mode="json"),
            now=svc.clock(),
            max_error_retries=svc.settings.max_error_retries,
        )
        return ResultOut(
            run_id=run.id,
            attempt=attempt,
            state=run.state,  # type: ignore[arg-type]
            duplicate=dup,
        )


# --- schedules --------------------------------------------------------------------------------


def _sched_out(x: Schedule) -> ScheduleOut:
    return ScheduleOut(
        id=x.id,
        name=x.name,
        cron=x.cron,
        campaign=x.campaign,
        baseline_id=x.baseline_id,
        enabled=x.enabled,
        next_fire_at=x.next_fire_at,
        last_fire_at=x.last_fire_at,
        created_at=x.created_at,
    )


def _check_schedule(
    s: Session, svc: Service, cron: str | None, camp: CampaignStart | None, baseline_id: int | None
) -> None:
    if cron is not None:
        try:
            scheduler.check_cron(cron)
        except ValueError as e:
            raise DefinitionError("body.cron", str(e)) from None
    if camp is not None:
        # Validate now, not at 2 a.m.: build the campaign's runs and throw them away.
        if camp.definition is not None:
            d = camp.definition
        elif camp.campaign is not None:
            d = definitions.campaign_data(s, camp.campaign, "body.campaign.campaign")
        else:
            raise DefinitionError("body.campaign", "give campaign or definition")
        d = dict(d) | {k: v for k, v in (("backend", camp.backend), ("mode", camp.mode)) if v}
        c = definitions.validate_campaign(s, svc.data_dir, d, svc.settings.limits, "body.campaign")
        definitions.plan_campaign(c, svc.settings.limits, "body.campaign")
    if baseline_id is not None and s.get(Baseline, baseline_id) is None:
        raise DefinitionError("body.baseline_id", f"baseline {baseline_id} not found")


@router.post("/schedules", tags=["schedules"], status_code=201, response_model=ScheduleOut)
def create_schedule(request: Request, body: ScheduleIn, _p: Admin) -> ScheduleOut:
    svc = _svc(request)
    with _tx(request) as s:
        if s.scalar(select(Schedule).where(Schedule.name == body.name)) is not None:
            raise HTTPException(409, f"schedule {body.name!r} already exists")
        _check_schedule(s, svc, body.cron, body.campaign, body.baseline_id)
        now = svc.clock()
        x = Schedule(
            name=body.name,
            cron=body.cron,
            campaign=body.campaign.model_dump(exclude_none=True),
            baseline_id=body.baseline_id,
            enabled=body.enabled,
            next_fire_at=scheduler.next_fire(body.cron, now),
            created_at=now,
        )
        s.add(x)
        s.flush()
        return _sched_out(x)


@router.get("/schedules", tags=["schedules"], response_model=Page[ScheduleOut])
def list_schedules(
    request: Request,
    _p: Viewer,
    limit: Limit = 50,
    offset: Offset = 0,
    enabled: bool | None = None,
) -> dict[str, Any]:
    limit, offset = _page_args(request, limit, offset)
    with _tx(request) as s:
        q = select(Schedule).order_by(Schedule.id)
        if enabled is not None:
            q = q.where(Schedule.enabled == enabled)
        return _page(s, q, limit, offset, _sched_out)


@router.get("/schedules/{schedule_id}", tags=["schedules"], response_model=ScheduleOut)
def get_schedule(request: Request, schedule_id: int, _p: Viewer) -> ScheduleOut:
    with _tx(request) as s:
        x = _get_or_404(s, Schedule, schedule_id, f"schedule {schedule_id}")
        return _sched_out(x)


@router.patch("/schedules/{schedule_id}", tags=["schedules"], response_model=ScheduleOut)
def patch_schedule(
    request: Request, schedule_id: int, body: SchedulePatch, _p: Admin
) -> ScheduleOut:
    svc = _svc(request)
    with _tx(request) as s:
        x = _get_or_404(s, Schedule, schedule_id, f"schedule {schedule_id}")
        _check_schedule(s, svc, body.cron, body.campaign, body.baseline_id)
        upd = body.model_dump(exclude_unset=True)
        if "cron" in upd and body.cron is not None:
            x.cron = body.cron
            x.next_fire_at = scheduler.next_fire(body.cron, svc.clock())
        if body.campaign is not None:
            x.campaign = body.campaign.model_dump(exclude_none=True)
        if "baseline_id" in upd:
            x.baseline_id = body.baseline_id
        if body.enabled is not None:
            x.enabled = body.enabled
        s.flush()
        return _sched_out(x)


@router.delete("/schedules/{schedule_id}", tags=["schedules"], status_code=204)
def delete_schedule(request: Request, schedule_id: int, _p: Admin) -> Response:
    with _tx(request) as s:
        x = _get_or_404(s, Schedule, schedule_id, f"schedule {schedule_id}")
        s.delete(x)
    return Response(status_code=204)


# --- baselines and trends ---------------------------------------------------------------------


def _base_out(b: Baseline) -> BaselineOut:
    return BaselineOut(
        id=b.id,
        name=b.name,
        campaign_id=b.campaign_id,
        tolerances=b.tolerances,  # type: ignore[arg-type]
        values=b.values,
        created_at=b.created_at,
    )


@router.post("/baselines", tags=["baselines"], status_code=201, response_model=BaselineOut)
def create_baseline(request: Request, body: BaselineIn, _p: Admin) -> BaselineOut:
    """Pin a finished campaign's per-(scenario, controller) metric means."""
    with _tx(request) as s:
        c = s.get(Campaign, body.campaign_id)
        if c is None:
            raise DefinitionError("body.campaign_id", f"campaign {body.campaign_id} not found")
        if c.state != "finished":
            raise DefinitionError(
                "body.campaign_id", f"campaign {c.id} is {c.state}; pin a finished campaign"
            )
        if s.scalar(select(Baseline).where(Baseline.name == body.name)) is not None:
            raise HTTPException(409, f"baseline {body.name!r} already exists")
        tol = {k: v.model_dump() for k, v in body.tolerances.items()}
        runs = list(s.scalars(select(Run).where(Run.campaign_id == c.id)))
        b = Baseline(
            name=body.name,
            campaign_id=c.id,
            tolerances=tol,
            values=regression.cell_means(runs, tol),
            created_at=_svc(request).clock(),
        )
        s.add(b)
        s.flush()
        return _base_out(b)


@router.get("/baselines", tags=["baselines"], response_model=Page[BaselineOut])
def list_baselines(
    request: Request, _p: Viewer, limit: Limit = 50, offset: Offset = 0
) -> dict[str, Any]:
    limit, offset = _page_args(request, limit, offset)
    with _tx(request) as s:
        return _page(s, select(Baseline).order_by(Baseline.id), limit, offset, _base_out)


@router.get("/baselines/{baseline_id}", tags=["baselines"], response_model=BaselineOut)
def get_baseline(request: Request, baseline_id: int, _p: Viewer) -> BaselineOut:
    with _tx(request) as s:
        b = _get_or_404(s, Baseline, baseline_id, f"baseline {baseline_id}")
        return _base_out(b)


@router.delete("/baselines/{baseline_id}", tags=["baselines"], status_code=204)
def delete_baseline(request: Request, baseline_id: int, _p: Admin) -> Response:
    with _tx(request) as s:
        b = _get_or_404(s, Baseline, baseline_id, f"baseline {baseline_id}")
        for sch in s.scalars(select(Schedule).where(Schedule.baseline_id == b.id)):
            sch.baseline_id = None
        s.delete(b)
    return Response(status_code=204)


@router.get("/trends", tags=["baselines"], response_model=Trend)
def trend(
    request: Request,
    _p: Viewer,
    metric: str,
    scenario: str,
    controller: str,
    schedule_id: int | None = None,
    scheduled_only: bool = True,
    limit: Limit = 100,
) -> Trend:
    """A metric's history (mean per campaign) for one scenario × controller, oldest first."""
    limit, _ = _page_args(request, limit, 0)
    with _tx(request) as s:
        q = select(Campaign).where(Campaign.state == "finished")
        if schedule_id is not None:
            q = q.where(Campaign.schedule_id == schedule_id)
        elif scheduled_only:
            q = q.where(Campaign.schedule_id.is_not(None))
        camps = list(s.scalars(q.order_by(Campaign.created_at.desc()).limit(limit)))
        points = []
        for c in reversed(camps):
            runs = list(
                s.scalars(
                    select(Run).where(
                        Run.campaign_id == c.id,
                        Run.scenario_name == scenario,
                        Run.controller == controller,
                    )
                )
            )
            if not runs:
                continue
            cell = regression.cell_means(runs, [metric]).get(
                regression.cell_key(scenario, controller), {}
            )
            n = sum(
                1
                for r in runs
                if r.state in regression.JUDGED_STATES
                and isinstance(r.metrics.get(metric), int | float)
            )
            points.append(
                TrendPoint(
                    campaign_id=c.id,
                    schedule_id=c.schedule_id,
                    created_at=c.created_at,
                    value=cell.get(metric),
                    n=n,
                )
            )
    return Trend(metric=metric, scenario=scenario, controller=controller, points=points)


# --- tokens -----------------------------------------------------------------------------------


def _token_out(t: ApiToken) -> TokenOut:
    return TokenOut(
        id=t.id,
        name=t.name,
        role=t.role,
        created_at=t.created_at,
        last_used_at=t.last_used_at,
        revoked=t.revoked,
    )


@router.get("/tokens", tags=["tokens"], response_model=Page[TokenOut])
def list_tokens(
    request: Request, _p: Admin, limit: Limit = 50, offset: Offset = 0
) -> dict[str, Any]:
    limit, offset = _page_args(request, limit, offset)
    with _tx(request) as s:
        return _page(s, select(ApiToken).order_by(ApiToken.id), limit, offset, _token_out)


@router.post("/tokens", tags=["tokens"], status_code=201, response_model=TokenCreated)
def create_token(request: Request, body: TokenIn, _p: Admin) -> TokenCreated:
    """A new token; its value is in this answer only (the service keeps its SHA-256)."""
    with _tx(request) as s:
        try:
            row, token = auth.create_token(s, name=body.name, role=body.role)
        except ValueError as e:
            raise HTTPException(409, str(e)) from None
        return TokenCreated(**_token_out(row).model_dump(), token=token)


@router.delete("/tokens/{token_id}", tags=["tokens"], status_code=204)
def revoke_token(request: Request, token_id: int, _p: Admin) -> Response:
    with _tx(request) as s:
        t = _get_or_404(s, ApiToken, token_id, f"token {token_id}")
        t.revoked = True
    return Response(status_code=204)


_ = datetime  # (used in annotations of the schemas)
