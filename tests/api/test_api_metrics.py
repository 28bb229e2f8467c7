"""/metrics: Prometheus text parsed back with prometheus_client's own parser."""

from __future__ import annotations

from typing import Any

from api_helpers import GOOD, Service, record_for
from prometheus_client.parser import text_string_to_metric_families

ALLOWED_LABELS = {"state", "backend", "le"}


def scrape(svc: Service) -> dict[str, Any]:
    r = svc.client.get("/metrics", headers=svc.h("viewer"))
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("text/plain")
    fams = {f.name: f for f in text_string_to_metric_families(r.text)}
    for f in fams.values():
        for smp in f.samples:
            assert set(smp.labels) <= ALLOWED_LABELS, (smp.name, smp.labels)
    return fams


def value(fams: dict[str, Any], sample: str, **labels: str) -> float:
    base = sample.removesuffix("_total").removesuffix("_bucket").removesuffix("_count")
    base = base.removesuffix("_sum")
    for smp in fams[base].samples:
        if smp.name == sample and smp.labels == labels:
            return float(smp.value)
    raise AssertionError(f"no sample {sample}{labels}")


def test_metrics_follow_the_queue(svc: Service) -> None:
    assert svc.client.get("/metrics").status_code == 401
    svc.add_rig("r1")
    svc.add_rig("v1", backend="virtual")
    svc.start()  # SHORT_CAMPAIGN: 2 native runs

    m = scrape(svc)
    assert value(m, "hil_runs", state="queued") == 2
    assert value(m, "hil_queue_depth", backend="native") == 2
    assert value(m, "hil_queue_depth", backend="virtual") == 0
    assert value(m, "hil_runs_finished_total", state="passed") == 0
    assert value(m, "hil_campaigns", state="queued") == 1
    assert value(m, "hil_run_duration_seconds_count") == 0

    job = svc.claim("r1")
    assert job is not None
    m = scrape(svc)
    assert value(m, "hil_runs", state="running") == 1
    assert value(m, "hil_queue_depth", backend="native") == 1
    assert value(m, "hil_rigs", state="busy") == 1

    svc.clock.advance(12.0)  # claim -> result: 12 s of the injected clock
    r = svc.result(job, record_for(job, {**GOOD, "host_lateness_p99_s": 0.0007}))
    assert r.status_code == 200, r.text
    m = scrape(svc)
    assert value(m, "hil_runs_finished_total", state="passed") == 1
    assert value(m, "hil_runs", state="passed") == 1
    assert value(m, "hil_rigs", state="idle") == 1
    assert value(m, "hil_run_duration_seconds_count") == 1
    assert value(m, "hil_run_duration_seconds_sum") == 12.0
    assert value(m, "hil_run_duration_seconds_bucket", le="10.0") == 0
    assert value(m, "hil_run_duration_seconds_bucket", le="30.0") == 1
    lat = "hil_run_tick_lateness_p99_seconds_bucket"
    assert value(m, lat, le="0.0005") == 0
    assert value(m, lat, le="0.001") == 1
    assert value(m, lat, le="+Inf") == 1
    assert value(m, "hil_mqtt_published_total") == 0  # no broker configured
