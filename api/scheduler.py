"""Cron schedules: each due schedule creates a campaign. The clock is injected."""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, datetime

from croniter import croniter
from sqlalchemy import select
from sqlalchemy.orm import Session

from api.models import Campaign, Schedule


def check_cron(expr: str) -> None:
    if not croniter.is_valid(expr):
        raise ValueError(f"{expr!r} is not a valid cron expression (e.g. '0 2 * * *')")


def next_fire(expr: str, after: datetime) -> datetime:
    """First firing time strictly after `after` (UTC)."""
    nxt = croniter(expr, after.astimezone(UTC)).get_next(datetime)
    return nxt if nxt.tzinfo else nxt.replace(tzinfo=UTC)


def fire_due(
    session: Session,
    now: datetime,
    start: Callable[[Session, Schedule], Campaign],
) -> list[int]:
    """Start a campaign for each enabled schedule whose time has come; their ids.

    A schedule that was due several times while the service was down fires once: a
    nightly regression wants the latest night, not a backlog.
    """
    q = select(Schedule).where(Schedule.enabled, Schedule.next_fire_at <= now)
    if session.bind is not None and session.bind.dialect.name == "postgresql":
        q = q.with_for_update(skip_locked=True)  # two services never fire one schedule twice
    fired = []
    for sch in session.scalars(q):
        camp = start(session, sch)
        sch.last_fire_at = now
        sch.next_fire_at = next_fire(sch.cron, now)
        fired.append(camp.id)
    session.flush()
    return fired
