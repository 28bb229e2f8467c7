"""The service's MQTT side: state-change events out, rig presence in (docs/mqtt.md).

Out: every committed change of a run's state is published as a ``RunStatusPayload``;
a run that becomes ``queued`` wakes the rigs that could take it (``WakePayload``); a
campaign whose runs changed gets its retained ``CampaignProgressPayload``. The changes
are collected from the ORM itself (``after_flush``: attribute history of ``Run.state``,
new ``RunAttempt`` rows = claims) and handed to the bridge only ``after_commit`` — a
rolled-back transaction publishes nothing, and an agent woken by a message always finds
the committed run. The service code calls nothing: one ``install`` in ``create_app``.

In: the bridge watches every rig's retained presence. A ``lost`` will from the agent of
record of a rig (same pid as its last hello) marks the rig ``lost`` and interrupts its
in-flight run at once, with the queue's own rule (re-queued once, then final), instead
of waiting for the lease to expire. A stale ``lost`` of an older agent is ignored.

The database stays the state of record: messages are QoS 1 but may be lost (broker
down) or duplicated; no result depends on them. Without ``HIL_MQTT_URL`` nothing here
runs and nothing is listened to.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

import aiomqtt
from sqlalchemy import event, inspect, select
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.orm.util import identity_key

from api import db, queue
from api.models import Campaign, Rig, Run, RunAttempt
from api.schemas import TERMINAL_RUN_STATES
from hil.mqtt import topics
from hil.mqtt.bus import MqttBus, watch
from hil.mqtt.payloads import (
    CampaignProgressPayload,
    PresencePayload,
    RunStatusPayload,
    TelemetryBatch,
    WakePayload,
)
from hil.mqtt.settings import MqttSettings
from hil.mqtt.topics import TopicKind

log = logging.getLogger("api.mqtt")

_PENDING = "mqtt_pending"
_VERDICT = {"passed": "pass", "failed": "fail", "error": "error"}


@dataclass(frozen=True)
class RunChange:
    """One committed change of a run's state, as the bridge publishes it."""

    run_id: int
    state: str
    attempt: int | None
    rig: str | None
    campaign_id: int | None
    backend: str | None
    rig_pin: str | None
    detail: str | None


class MqttBridge:
    """``app.state.mqtt``: publishes the service's events, follows rig presence.

    Public for other parts (the dashboard): :meth:`subscribe_run`, :attr:`presence`,
    :attr:`enabled`, and the counters in :meth:`stats`.
    """

    def __init__(self, mqtt: MqttSettings, sessions: sessionmaker[Session], service: Any) -> None:
        self.mqtt = mqtt
        self.sessions = sessions
        self.service = service
        self.presence: dict[str, PresencePayload] = {}  # rig -> last presence seen
        self.published = 0
        self.publish_errors = 0
        self.wakes_sent = 0
        self.lost_interrupts = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._queue: asyncio.Queue[list[RunChange | int]] | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._bus: MqttBus | None = None
        self.presence_ready = asyncio.Event()
        if self.enabled:
            event.listen(sessions, "after_flush", self._after_flush)
            event.listen(sessions, "after_commit", self._after_commit)
            event.listen(sessions, "after_rollback", self._after_rollback)

    @property
    def enabled(self) -> bool:
        return self.mqtt.enabled

    def stats(self) -> dict[str, int]:
        return {
            "published": self.published,
            "publish_errors": self.publish_errors,
            "wakes_sent": self.wakes_sent,
            "lost_interrupts": self.lost_interrupts,
        }

    # ---- lifecycle (the app's lifespan) -----------------------------------------------

    async def start(self) -> None:
        if not self.enabled or self._tasks:
            return
        self._loop = asyncio.get_running_loop()
        self._queue = asyncio.Queue()
        self._bus = MqttBus(self.mqtt, "service")
        await self._bus.__aenter__()
        self._tasks = [
            asyncio.create_task(self._publisher(), name="mqtt-publisher"),
            asyncio.create_task(self._watch_presence(), name="mqtt-presence"),
        ]
        log.info("mqtt bridge: %s", self.mqtt.redacted_url())

    async def stop(self) -> None:
        tasks, self._tasks = self._tasks, []
        if self._queue is not None and tasks:
            # Publish what was committed before the stop (bounded: the broker may be away).
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._queue.join(), 2.0)
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
                await t
        if self._bus is not None:
            await self._bus.__aexit__(None, None, None)
            self._bus = None
        self._loop = None

    # ---- collecting changes (ORM events, any thread) ----------------------------------

    def _after_flush(self, session: Session, _ctx: Any) -> None:
        pending: list[RunChange | int] = session.info.setdefault(_PENDING, [])
        for obj in list(session.new) + list(session.dirty):
            if isinstance(obj, Run):
                hist = inspect(obj).attrs.state.history
                if obj in session.new or hist.added:
                    pending.append(_change(obj))
                    pending.append(obj.campaign_id)
            elif isinstance(obj, RunAttempt) and obj in session.new:
                # A claim: the run's UPDATE bypassed the ORM; its attempt row did not.
                run = session.identity_map.get(identity_key(Run, obj.run_id))
                pending.append(
                    RunChange(
                        run_id=obj.run_id,
                        state="running",
                        attempt=obj.number,
                        rig=obj.rig_name,
                        campaign_id=getattr(run, "campaign_id", None),
                        backend=None,
                        rig_pin=None,
                        detail=None,
                    )
                )
                if run is not None:
                    pending.append(run.campaign_id)
            elif isinstance(obj, Campaign) and inspect(obj).attrs.state.history.added:
                pending.append(obj.id)

    def _after_commit(self, session: Session) -> None:
        pending = session.info.pop(_PENDING, None)
        if pending:
            self._submit(pending)

    def _after_rollback(self, session: Session) -> None:
        session.info.pop(_PENDING, None)

    def _submit(self, items: list[RunChange | int]) -> None:
        loop, q = self._loop, self._queue
        if loop is None or q is None or loop.is_closed():
            return  # not started (no lifespan): the database has it all anyway
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(q.put_nowait, items)

    # ---- publishing ------------------------------------------------------------------

    async def _publisher(self) -> None:
        assert self._queue is not None
        while True:
            items = await self._queue.get()
            try:
                await self._publish_batch(items)
            except Exception:  # one bad batch must not stop the bridge
                log.exception("mqtt bridge: publishing failed")
            finally:
                self._queue.task_done()

    async def _send(self, payload: Any) -> None:
        assert self._bus is not None
        try:
            await self._bus.publish(payload)
            self.published += 1
        except aiomqtt.MqttError as e:
            self.publish_errors += 1
            log.warning("mqtt bridge: not published (%s): %s", e, type(payload).__name__)

    async def _publish_batch(self, items: list[RunChange | int]) -> None:
        changes = [c for c in items if isinstance(c, RunChange)]
        campaigns = sorted({c for c in items if isinstance(c, int) and not isinstance(c, bool)})
        wakes: dict[str, int] = {}
        queued = [c for c in changes if c.state == "queued"]
        if queued:
            wakes = await asyncio.to_thread(self._wake_targets, queued)
        for c in changes:
            await self._send(
                RunStatusPayload(
                    run_id=str(c.run_id),
                    state=c.state,  # type: ignore[arg-type]
                    rig=c.rig,
                    attempt=c.attempt,
                    campaign_id=None if c.campaign_id is None else str(c.campaign_id),
                    detail=c.detail,
                    verdict=_VERDICT.get(c.state),  # type: ignore[arg-type]
                )
            )
        for rig, run_id in wakes.items():
            await self._send(WakePayload(rig=rig, reason="work", run_id=str(run_id)))
            self.wakes_sent += 1
        if campaigns:
            for p in await asyncio.to_thread(self._progress, campaigns):
                await self._send(p)

    def _wake_targets(self, queued: list[RunChange]) -> dict[str, int]:
        """Rig name -> a queued run it can take (backend, pin, not in maintenance)."""
        out: dict[str, int] = {}
        with db.transaction(self.sessions) as s:
            rigs = list(s.scalars(select(Rig).where(Rig.maintenance.is_(False))))
            for c in queued:
                backend, pin = c.backend, c.rig_pin
                if backend is None:
                    run = s.get(Run, c.run_id)
                    if run is None:
                        continue
                    backend, pin = run.backend, run.rig_pin
                for r in rigs:
                    if r.backend == backend and (pin is None or pin == r.name):
                        out.setdefault(r.name, c.run_id)
        return out

    def _progress(self, campaign_ids: list[int]) -> list[CampaignProgressPayload]:
        out = []
        with db.transaction(self.sessions) as s:
            for cid in campaign_ids:
                camp = s.get(Campaign, cid)
                if camp is None:
                    continue
                counts = queue.progress(s, cid)
                done = sum(n for st, n in counts.items() if st in TERMINAL_RUN_STATES)
                out.append(
                    CampaignProgressPayload(
                        campaign_id=str(cid),
                        state=camp.state,  # type: ignore[arg-type]
                        total=sum(counts.values()),
                        done=done,
                        failed=done - counts.get("passed", 0),
                        running=counts.get("running", 0),
                    )
                )
        return out

    # ---- presence --------------------------------------------------------------------

    async def _watch_presence(self) -> None:
        async for topic, payload in watch(
            self.mqtt, [topics.wildcard(TopicKind.PRESENCE)], ready=self.presence_ready
        ):
            if not isinstance(payload, PresencePayload):
                continue
            self.presence[topic.id] = payload
            try:
                await asyncio.to_thread(self.apply_presence, payload)
            except Exception:
                log.exception("mqtt bridge: presence of %s not applied", topic.id)

    def apply_presence(self, p: PresencePayload) -> list[int]:
        """Record a rig's presence; on ``lost`` interrupt its run. Ids interrupted."""
        with db.transaction(self.sessions) as s:
            rig = s.scalar(select(Rig).where(Rig.name == p.rig))
            if rig is None:
                return []
            info = dict(rig.agent_info or {})
            if info.get("pid") is not None and info.get("pid") != p.pid:
                return []  # an older agent's retained message: not this rig's agent now
            if info.get("presence") == p.state and info.get("presence_ts") == p.ts:
                return []  # the same retained message again (reconnect)
            rig.agent_info = {**info, "presence": p.state, "presence_ts": p.ts}
            if p.state != "lost":
                return []
            now = self.service.clock()
            runs = list(s.scalars(select(Run).where(Run.rig_name == p.rig, Run.state == "running")))
            for run in runs:
                queue.interrupt(s, run, now=now, reason="agent lost (MQTT last-will)")
            self.lost_interrupts += len(runs)
            if runs:
                log.warning("rig %s lost: interrupted runs %s", p.rig, [r.id for r in runs])
            return [r.id for r in runs]

    # ---- for live views (dashboard) --------------------------------------------------

    async def subscribe_run(self, run_id: int | str) -> AsyncIterator[TelemetryBatch]:
        """Live telemetry batches of one run, as they arrive (one broker subscription
        per call; ends at the run's ``final`` batch; at once when MQTT is disabled).

        ``async for batch in request.app.state.mqtt.subscribe_run(42): ...``
        """
        if not self.enabled:
            return
        async for _topic, payload in watch(self.mqtt, [topics.telemetry(str(run_id))], qos=0):
            if isinstance(payload, TelemetryBatch):
                yield payload
                if payload.final:
                    return


def _change(run: Run) -> RunChange:
    detail = "; ".join(str(x) for x in (run.reasons or [])) or None
    return RunChange(
        run_id=run.id,
        state=run.state,
        attempt=run.attempt or None,
        rig=run.rig_name,
        campaign_id=run.campaign_id,
        backend=run.backend,
        rig_pin=run.rig_pin,
        detail=detail[:2000] if detail else None,
    )


def install(app: Any, mqtt_url: str | None) -> MqttBridge:
    """Create the app's bridge (``app.state.mqtt``); a no-op bridge without a URL."""
    bridge = MqttBridge(MqttSettings.from_url(mqtt_url), app.state.sessions, app.state.service)
    app.state.mqtt = bridge
    return bridge
