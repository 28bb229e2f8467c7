"""The run queue: claims with leases, results, retries, interruptions, cancellation.

State machine of a run (docs/service.md):
  queued --claim--> running --result--> passed | failed | aborted | error
  error with retries left --> queued (a new attempt);   failed is never retried
  running, lease expired or agent restarted --> interrupted, re-queued once, then final
  queued --cancel--> aborted;   running --cancel--> (agent told at its next renewal)

Safety with several agents at once: a claim locks the rig row and picks the run with
`FOR UPDATE SKIP LOCKED` on PostgreSQL (two claims never see the same row); on SQLite
the whole claim is one `BEGIN IMMEDIATE` transaction (api.db), so claims are serial.
On both, the state change itself is a conditional UPDATE (`... WHERE state='queued'`)
whose row count must be 1, so a lost race can never hand one run out twice.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from api.models import Campaign, Rig, Run, RunAttempt
from api.schemas import TERMINAL_RUN_STATES


class QueueError(Exception):
    """A request the queue cannot honour; `status` is the HTTP status to answer with."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail


@dataclass(frozen=True)
class RunPlan:
    """One run of an expanded campaign, as stored."""

    case: str
    scenario_name: str
    controller: str
    seed: int | None
    params: dict[str, Any]
    scenario: dict[str, Any]  # validated scenario data (Scenario.to_data())


def digest(payload: Any) -> str:
    return hashlib.sha256(
        json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()
    ).hexdigest()


def create_campaign(
    session: Session,
    *,
    name: str,
    definition: dict[str, Any],
    plans: list[RunPlan],
    backend: str,
    mode: str,
    priority: int,
    timeout_s: float,
    rig_pin: str | None = None,
    schedule_id: int | None = None,
    baseline_id: int | None = None,
    created_by: str | None = None,
    now: datetime,
) -> Campaign:
    camp = Campaign(
        name=name,
        definition=definition,
        state="queued",
        priority=priority,
        backend=backend,
        mode=mode,
        schedule_id=schedule_id,
        baseline_id=baseline_id,
        created_by=created_by,
        created_at=now,
        summary={},
    )
    session.add(camp)
    session.flush()
    for i, p in enumerate(plans):
        session.add(
            Run(
                campaign_id=camp.id,
                index=i,
                case=p.case,
                scenario_name=p.scenario_name,
                controller=p.controller,
                seed=p.seed,
                params=p.params,
                scenario=p.scenario,
                backend=backend,
                mode=mode,
                rig_pin=rig_pin,
                priority=priority,
                timeout_s=timeout_s,
                state="queued",
                created_at=now,
            )
        )
    session.flush()
    return camp


def rig_current_run(session: Session, rig_name: str) -> Run | None:
    return session.scalar(
        select(Run).where(Run.rig_name == rig_name, Run.state == "running").limit(1)
    )


def claim(session: Session, rig_name: str, *, now: datetime, lease_s: float) -> Run | None:
    """The highest-priority queued run this rig can take, now leased to it; or None."""
    pg = session.bind is not None and session.bind.dialect.name == "postgresql"
    rig_q = select(Rig).where(Rig.name == rig_name)
    if pg:
        # Serialises claims of one rig (one run per rig), leaves other rigs alone.
        rig_q = rig_q.with_for_update()
    rig = session.scalar(rig_q)
    if rig is None:
        raise QueueError(404, f"rig {rig_name!r} is not registered")
    rig.last_seen_at = now
    if rig.maintenance:
        return None
    if rig_current_run(session, rig_name) is not None:
        return None
    for _ in range(8):  # only loops when a conditional UPDATE lost a race
        q = (
            select(Run.id)
            .where(
                Run.state == "queued",
                Run.backend == rig.backend,
                (Run.rig_pin.is_(None)) | (Run.rig_pin == rig_name),
            )
            .order_by(Run.priority.desc(), Run.id)
            .limit(1)
        )
        if pg:
            q = q.with_for_update(skip_locked=True)
        run_id = session.scalar(q)
        if run_id is None:
            return None
        res = session.execute(
            update(Run)
            .where(Run.id == run_id, Run.state == "queued")
            .values(
                state="running",
                attempt=Run.attempt + 1,
                rig_name=rig_name,
                lease_expires_at=now + timedelta(seconds=lease_s),
                started_at=now,
                finished_at=None,
            )
            .execution_options(synchronize_session=False)
        )
        if res.rowcount == 1:  # type: ignore[attr-defined]
            run = session.get(Run, run_id, populate_existing=True)
            assert run is not None
            session.add(
                RunAttempt(run_id=run.id, number=run.attempt, rig_name=rig_name, started_at=now)
            )
            camp = session.get(Campaign, run.campaign_id)
            if camp is not None and camp.state == "queued":
                camp.state = "running"
            session.flush()
            return run
    return None


def _current_attempt(session: Session, run: Run) -> RunAttempt | None:
    return session.scalar(
        select(RunAttempt).where(RunAttempt.run_id == run.id, RunAttempt.number == run.attempt)
    )


def _held(session: Session, run_id: int, attempt: int, rig_name: str | None) -> Run:
    run = session.get(Run, run_id, with_for_update=_is_pg(session))
    if run is None:
        raise QueueError(404, f"run {run_id} does not exist")
    if run.attempt != attempt or run.state != "running":
        raise QueueError(
            409,
            f"run {run_id} attempt {attempt} is no longer running (state {run.state}, "
            f"current attempt {run.attempt})",
        )
    if rig_name is not None and run.rig_name != rig_name:
        raise QueueError(409, f"run {run_id} is held by rig {run.rig_name!r}, not {rig_name!r}")
    return run


def _is_pg(session: Session) -> bool:
    return session.bind is not None and session.bind.dialect.name == "postgresql"


def renew(
    session: Session,
    run_id: int,
    attempt: int,
    *,
    now: datetime,
    lease_s: float,
    rig_name: str | None = None,
) -> tuple[Run, str | None]:
    """Extend the lease; returns (run, reason to stop) — cancel or the run's timeout."""
    run = _held(session, run_id, attempt, rig_name)
    if run.lease_expires_at is not None and run.lease_expires_at < now:
        # Too late: the sweep may already count it lost; be consistent and refuse.
        interrupt(session, run, now=now, reason="lease expired before renewal")
        raise QueueError(409, f"run {run_id} attempt {attempt}: lease expired")
    run.lease_expires_at = now + timedelta(seconds=lease_s)
    rig = session.scalar(select(Rig).where(Rig.name == run.rig_name))
    if rig is not None:
        rig.last_seen_at = now
    reason = None
    if run.cancel_requested:
        reason = "cancelled"
    elif run.started_at is not None and (now - run.started_at).total_seconds() > run.timeout_s:
        reason = f"timeout: over {run.timeout_s:g} s"
    return run, reason


def interrupt(session: Session, run: Run, *, now: datetime, reason: str) -> None:
    """The holder of a running run is gone: mark the attempt interrupted; re-queue once."""
    att = _current_attempt(session, run)
    if att is not None and att.outcome == "running":
        att.outcome = "interrupted"
        att.reason = reason
        att.ended_at = now
    run.lease_expires_at = None
    if run.cancel_requested:
        run.state = "aborted"
        run.reasons = [f"run aborted: cancelled ({reason})"]
        run.finished_at = now
    elif run.interruptions < 1:
        run.interruptions += 1
        run.state = "queued"
        run.rig_name = None
        run.started_at = None
    else:
        run.state = "interrupted"
        run.reasons = [f"interrupted twice: {reason}"]
        run.finished_at = now
    session.flush()
    _maybe_finish(session, run.campaign_id, now=now)


def sweep_expired(session: Session, *, now: datetime) -> list[int]:
    """Interrupt every running run whose lease has expired; their ids."""
    q = select(Run).where(Run.state == "running", Run.lease_expires_at < now)
    if _is_pg(session):
        q = q.with_for_update(skip_locked=True)
    runs = list(session.scalars(q))
    for run in runs:
        interrupt(session, run, now=now, reason="lease expired (agent lost)")
    return [r.id for r in runs]


def agent_restarted(session: Session, rig_name: str, *, now: datetime) -> list[int]:
    """An agent (re)started for this rig: nothing can still be running there."""
    runs = list(
        session.scalars(select(Run).where(Run.rig_name == rig_name, Run.state == "running"))
    )
    for run in runs:
        interrupt(session, run, now=now, reason="agent restarted")
    return [r.id for r in runs]


def complete(
    session: Session,
    run_id: int,
    attempt: int,
    *,
    outcome: str,
    record: dict[str, Any],
    now: datetime,
    max_error_retries: int,
    rig_name: str | None = None,
) -> tuple[Run, bool]:
    """Store an attempt's result; (run, duplicate). A retried identical upload is a no-op."""
    d = digest(record)
    att = session.scalar(
        select(RunAttempt).where(RunAttempt.run_id == run_id, RunAttempt.number == attempt)
    )
    if att is not None and att.result_digest is not None:
        if att.result_digest == d:
            run = session.get(Run, run_id)
            assert run is not None
            return run, True
        raise QueueError(409, f"run {run_id} attempt {attempt} already has a different result")
    run = _held(session, run_id, attempt, rig_name)
    if att is None:  # claimed before attempts were recorded: cannot happen, but be exact
        att = RunAttempt(run_id=run.id, number=attempt, rig_name=run.rig_name or "?")
        session.add(att)
    att.outcome = outcome
    att.result = record
    att.result_digest = d
    att.ended_at = now
    verdict = record.get("verdict") or {}
    att.reason = "; ".join(verdict.get("reasons") or []) or None
    run.lease_expires_at = None
    run.metrics = record.get("metrics") or {}
    run.verdict = verdict or None
    run.reasons = list(verdict.get("reasons") or [])
    if outcome == "error" and run.error_retries < max_error_retries and not run.cancel_requested:
        run.error_retries += 1
        run.state = "queued"
        run.rig_name = None
        run.started_at = None
    else:
        run.state = outcome
        run.finished_at = now
    session.flush()
    _maybe_finish(session, run.campaign_id, now=now)
    return run, False


def cancel_run(session: Session, run: Run, *, now: datetime) -> None:
    if run.state in TERMINAL_RUN_STATES:
        return
    run.cancel_requested = True
    if run.state == "queued":
        run.state = "aborted"
        run.reasons = ["run aborted: cancelled before it started"]
        run.finished_at = now
    session.flush()
    _maybe_finish(session, run.campaign_id, now=now)


def cancel_campaign(session: Session, camp: Campaign, *, now: datetime) -> None:
    for run in session.scalars(select(Run).where(Run.campaign_id == camp.id)):
        cancel_run(session, run, now=now)
    session.flush()
    _maybe_finish(session, camp.id, now=now, cancelled=True)


def progress(session: Session, campaign_id: int) -> dict[str, int]:
    rows = session.execute(
        select(Run.state, func.count()).where(Run.campaign_id == campaign_id).group_by(Run.state)
    ).all()
    return {state: int(n) for state, n in rows}


def _maybe_finish(
    session: Session, campaign_id: int, *, now: datetime, cancelled: bool = False
) -> None:
    camp = session.get(Campaign, campaign_id)
    if camp is None or camp.state in ("finished", "cancelled"):
        return
    counts = progress(session, campaign_id)
    if any(s not in TERMINAL_RUN_STATES for s in counts):
        if cancelled:
            camp.state = "running"
        return
    camp.state = "cancelled" if cancelled or _any_cancelled(session, campaign_id) else "finished"
    camp.finished_at = now
    camp.summary = counts
    session.flush()
    # The app puts its report writer / baseline comparison in the session's info.
    hook = session.info.get("on_campaign_finished")
    if hook is not None:
        hook(session, camp)


def _any_cancelled(session: Session, campaign_id: int) -> bool:
    return (
        session.scalar(
            select(func.count()).where(Run.campaign_id == campaign_id, Run.cancel_requested)
        )
        or 0
    ) > 0
