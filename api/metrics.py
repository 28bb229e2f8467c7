"""``GET /metrics``: Prometheus text format, computed from the database at each scrape.

The database is the state of record (several processes write it: the service, its
sweeper, a restarted service), so nothing here counts in memory except the MQTT
bridge's own message counters. Every value is recomputed per scrape:

- ``hil_runs{state}`` gauge: runs now in each state; ``hil_runs_finished_total{state}``
  counter: runs that reached a terminal state (runs are never deleted, so it only grows);
- ``hil_queue_depth{backend}`` gauge: queued runs per back-end;
- ``hil_rigs{state}`` gauge: rigs per state (idle, busy, offline, maintenance, lost);
- ``hil_campaigns{state}`` gauge;
- ``hil_run_duration_seconds`` histogram: claim to result of every finished attempt
  that ran (runs that never started are not in it);
- ``hil_run_tick_lateness_p99_seconds`` histogram: ONE observation per finished
  run that measured host lateness (real-time runs; lockstep runs report none): that
  run's p99 host tick lateness (its metric ``host_lateness_p99_s``). Percentiles of
  different runs cannot be merged into a per-tick distribution, so this is a
  distribution of per-run p99s: "how many runs had a p99 above 1 ms", not "how many
  ticks were late".
- ``hil_mqtt_*_total``: messages the bridge published / failed to publish, wake-ups
  sent, runs interrupted by a ``lost`` will (this process since it started).

Labels are bounded sets only (states, back-ends): never a run, rig or campaign id.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request, Response
from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import (
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
    Metric,
)
from prometheus_client.registry import Collector
from sqlalchemy import func, select

from api import db
from api.auth import Principal, require
from api.models import Campaign, Rig, Run, RunAttempt
from api.schemas import TERMINAL_RUN_STATES, RunState

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
RUN_STATES: tuple[str, ...] = RunState.__args__  # type: ignore[attr-defined]
RIG_STATES = ("idle", "busy", "offline", "maintenance", "lost")
CAMPAIGN_STATES = ("queued", "running", "finished", "cancelled")
DURATION_BUCKETS_S = (1.0, 2.0, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1800.0, 3600.0)
LATENESS_BUCKETS_S = (50e-6, 100e-6, 250e-6, 500e-6, 1e-3, 2.5e-3, 5e-3, 10e-3, 25e-3, 50e-3)

router = APIRouter()
Viewer = Annotated[Principal, Depends(require("viewer"))]


def histogram(
    name: str, doc: str, values: list[float], buckets: tuple[float, ...]
) -> HistogramMetricFamily:
    """A histogram family from raw observations (cumulative buckets, +Inf, sum)."""
    vs = sorted(values)
    out: list[tuple[str, float]] = []
    i = 0
    for b in buckets:
        while i < len(vs) and vs[i] <= b:
            i += 1
        out.append((_le(b), float(i)))
    out.append(("+Inf", float(len(vs))))
    return HistogramMetricFamily(name, doc, buckets=out, sum_value=float(sum(vs)))


def _le(b: float) -> str:
    return repr(float(b))


class ServiceCollector(Collector):
    def __init__(self, app: Any) -> None:
        self.app = app

    def collect(self) -> Iterator[Metric]:
        app = self.app
        with db.transaction(app.state.sessions) as s:
            by_state = dict(s.execute(select(Run.state, func.count()).group_by(Run.state)).all())
            depth = dict(
                s.execute(
                    select(Run.backend, func.count())
                    .where(Run.state == "queued")
                    .group_by(Run.backend)
                ).all()
            )
            camps = dict(
                s.execute(select(Campaign.state, func.count()).group_by(Campaign.state)).all()
            )
            from api.routes import _rig_out  # the one place a rig's state is decided

            rig_states: dict[str, int] = dict.fromkeys(RIG_STATES, 0)
            for rig in s.scalars(select(Rig)):
                st = _rig_out(s, rig, app.state.service).state
                rig_states[st] = rig_states.get(st, 0) + 1
            durations = [
                (end - start).total_seconds()
                for start, end in s.execute(
                    select(RunAttempt.started_at, RunAttempt.ended_at).where(
                        RunAttempt.result_digest.is_not(None), RunAttempt.ended_at.is_not(None)
                    )
                ).all()
            ]
            p99s = []
            for (metrics,) in s.execute(
                select(Run.metrics).where(Run.state.in_(sorted(TERMINAL_RUN_STATES)))
            ).all():
                v = (metrics or {}).get("host_lateness_p99_s")
                if isinstance(v, int | float) and not isinstance(v, bool) and v == v:
                    p99s.append(float(v))

        g = GaugeMetricFamily("hil_runs", "Runs now in each state.", labels=["state"])
        for st in RUN_STATES:
            g.add_metric([st], float(by_state.get(st, 0)))
        yield g
        c = CounterMetricFamily(
            "hil_runs_finished", "Runs that reached a terminal state.", labels=["state"]
        )
        for st in RUN_STATES:
            if st in TERMINAL_RUN_STATES:
                c.add_metric([st], float(by_state.get(st, 0)))
        yield c
        q = GaugeMetricFamily("hil_queue_depth", "Queued runs per back-end.", labels=["backend"])
        for b in ("native", "virtual", "serial"):
            q.add_metric([b], float(depth.get(b, 0)))
        yield q
        r = GaugeMetricFamily("hil_rigs", "Registered rigs in each state.", labels=["state"])
        for st, n in rig_states.items():
            r.add_metric([st], float(n))
        yield r
        cg = GaugeMetricFamily("hil_campaigns", "Campaigns in each state.", labels=["state"])
        for st in CAMPAIGN_STATES:
            cg.add_metric([st], float(camps.get(st, 0)))
        yield cg
        yield histogram(
            "hil_run_duration_seconds",
            "Wall-clock time from claim to stored result, per finished attempt.",
            durations,
            DURATION_BUCKETS_S,
        )
        yield histogram(
            "hil_run_tick_lateness_p99_seconds",
            "Per finished real-time run: its p99 host tick lateness (one observation a run).",
            p99s,
            LATENESS_BUCKETS_S,
        )
        bridge = getattr(app.state, "mqtt", None)
        st = bridge.stats() if bridge is not None else {}
        for key, doc in (
            ("published", "MQTT messages the service published."),
            ("publish_errors", "MQTT messages the service could not publish."),
            ("wakes_sent", "Wake messages sent to rigs."),
            ("lost_interrupts", "Runs interrupted because their agent's will said lost."),
        ):
            m = CounterMetricFamily(f"hil_mqtt_{key}", doc)
            m.add_metric([], float(st.get(key, 0)))
            yield m


def registry_for(app: Any) -> CollectorRegistry:
    reg = CollectorRegistry(auto_describe=False)
    reg.register(ServiceCollector(app))
    return reg


@router.get("/metrics", tags=["service"], response_class=Response)
def metrics(request: Request, _p: Viewer) -> Response:
    """Prometheus text exposition (scrape with a viewer token as bearer)."""
    reg = getattr(request.app.state, "metrics_registry", None)
    if reg is None:
        reg = request.app.state.metrics_registry = registry_for(request.app)
    return Response(generate_latest(reg), media_type=CONTENT_TYPE)
