"""Several agent processes claiming at once from one database never share a run.

Each process is a separate OS process with its own engine and connection pool, running
the service's real claim code (api.queue.claim) against the real database: PostgreSQL
(FOR UPDATE SKIP LOCKED) and SQLite (BEGIN IMMEDIATE), both parametrised.
"""

from __future__ import annotations

import multiprocessing as mp
from datetime import UTC, datetime
from typing import Any

from api_helpers import SHORT_CAMPAIGN, Service

N_AGENTS = 4


def claim_worker(url: str, rig: str, barrier: Any, out: Any) -> None:
    from api import db, queue

    engine = db.make_engine(url)
    sessions = db.session_factory(engine)
    got: list[tuple[int, int]] = []
    barrier.wait()
    while True:
        now = datetime.now(UTC)
        with db.transaction(sessions) as s:
            run = queue.claim(s, rig, now=now, lease_s=60)
            if run is None:
                break
            got.append((run.id, run.attempt))
            rid, att = run.id, run.attempt
        with db.transaction(sessions) as s:
            queue.complete(
                s,
                rid,
                att,
                outcome="passed",
                now=now,
                max_error_retries=0,
                record={"metrics": {"by": rig}, "verdict": {"reasons": []}},
            )
    engine.dispose()
    out.put((rig, got))


def test_concurrent_agents_never_claim_the_same_run(svc: Service) -> None:
    for i in range(N_AGENTS):
        svc.add_rig(f"c{i}", "native")
    svc.start(dict(SHORT_CAMPAIGN, seeds=list(range(15))))  # 2 controllers x 15 seeds
    svc.start(dict(SHORT_CAMPAIGN, seeds=list(range(15))))
    url = svc.app.state.settings.db_url
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(N_AGENTS)
    out = ctx.Queue()
    procs = [
        ctx.Process(target=claim_worker, args=(url, f"c{i}", barrier, out)) for i in range(N_AGENTS)
    ]
    for p in procs:
        p.start()
    results = dict(out.get(timeout=120) for _ in procs)
    for p in procs:
        p.join(30)
        assert p.exitcode == 0
    claimed = [rid for got in results.values() for rid, _att in got]
    assert len(claimed) == 60 and len(set(claimed)) == 60  # every run once, none twice
    assert all(att == 1 for got in results.values() for _rid, att in got)
    runs = svc.client.get("/runs?limit=100", headers=svc.h("viewer")).json()["items"]
    assert {r["state"] for r in runs} == {"passed"}
    for r in runs:  # the stored result is the claimer's, and only one attempt exists
        assert len(r["attempts"]) == 1 and r["metrics"]["by"] == r["rig_name"]
