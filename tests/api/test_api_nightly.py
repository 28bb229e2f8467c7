"""Nightly regression: a schedule fires on the injected clock, real native runs, baseline.

The runs are real (hil.runner on the native back-end, short), executed here the way an
agent would (claim → run_scenario → upload), so the RMSE compared is a measured one.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from api_helpers import Service


def _definition(theta_deg: float) -> dict[str, Any]:
    # 0.3 s of balance from a given initial lean: a larger lean gives a larger lean RMSE.
    return {
        "name": f"nightly-{theta_deg:g}",
        "scenarios": ["balance"],
        "controllers": ["pid"],
        "set": ["duration=0.3", f"initial.theta={theta_deg} deg"],
        "backend": "native",
    }


def _drain(svc: Service, tmp: Path) -> int:
    from hil.runner import run_scenario
    from hil.scenario import Scenario

    n = 0
    while (job := svc.claim()) is not None:
        rec = run_scenario(
            Scenario.model_validate(job["scenario"]),
            backend=job["backend"],
            mode=job["mode"],
            out_dir=tmp / f"r{job['run_id']}",
            plots=False,
        )
        data = rec.model_dump(mode="json") | {"run_id": job["case"], "trace_dir": None}
        r = svc.result(job, data)
        assert r.status_code == 200, r.text
        n += 1
    return n


def test_schedule_fires_and_regression_is_reported(svc: Service, tmp_path: Path) -> None:
    svc.clock.now = datetime(2026, 12, 1, 12, 0, tzinfo=UTC)
    svc.add_rig()
    ha, hv = svc.h("admin"), svc.h("viewer")
    good = svc.start(_definition(0.5))
    r = svc.client.post("/baselines", json={"name": "too-early", "campaign_id": good}, headers=ha)
    assert r.status_code == 422 and "finished" in r.text  # not finished yet
    assert _drain(svc, tmp_path) == 1
    r = svc.client.post(
        "/baselines",
        json={
            "name": "pid-good",
            "campaign_id": good,
            "tolerances": {
                "lean_rmse_deg": {"rel": 0.05, "direction": "lower_is_better"},
                "fell": {"abs": 0.5},
            },
        },
        headers=ha,
    )
    assert r.status_code == 201, r.text
    base = r.json()
    good_rmse = base["values"]["balance|pid"]["lean_rmse_deg"]
    assert good_rmse > 0

    bad_cron = svc.client.post(
        "/schedules",
        json={"name": "x", "cron": "every night", "campaign": {"definition": _definition(4)}},
        headers=ha,
    )
    assert any(d["loc"][-1] == "cron" for d in bad_cron.json()["detail"])
    r = svc.client.post(
        "/schedules",
        json={
            "name": "nightly",
            "cron": "0 2 * * *",
            "campaign": {"definition": _definition(4.0)},
            "baseline_id": base["id"],
        },
        headers=ha,
    )
    assert r.status_code == 201, r.text
    sch = r.json()
    assert sch["next_fire_at"].startswith("2026-12-02T02:00:00")

    assert svc.tick()["campaigns"] == []  # not yet
    svc.clock.now = datetime(2026, 12, 2, 2, 0, 1, tzinfo=UTC)
    fired = svc.tick()["campaigns"]
    assert len(fired) == 1
    assert svc.tick()["campaigns"] == []  # once per due time
    s2 = svc.client.get(f"/schedules/{sch['id']}", headers=hv).json()
    assert s2["next_fire_at"].startswith("2026-12-03T02:00:00")
    assert s2["last_fire_at"].startswith("2026-12-02T02:00:01")

    assert _drain(svc, tmp_path) == 1
    c = svc.client.get(f"/campaigns/{fired[0]}", headers=hv).json()
    assert c["state"] == "finished" and c["schedule_id"] == sch["id"]
    comp = c["comparison"]
    assert comp["baseline"] == "pid-good"
    regs = [x for x in comp["regressions"] if x["metric"] == "lean_rmse_deg"]
    assert len(regs) == 1 and regs[0]["controller"] == "pid" and regs[0]["scenario"] == "balance"
    assert regs[0]["current"] > regs[0]["baseline"] * 1.05
    assert comp["improvements"] == []
    html = svc.client.get(c["report"]["index.html"], headers=hv).text
    assert "Against baseline pid-good" in html and "Regressions (1)" in html

    # The next night the configuration is good again: within tolerance of the baseline;
    # the trend shows both nights.
    svc.client.patch(
        f"/schedules/{sch['id']}", json={"campaign": {"definition": _definition(0.5)}}, headers=ha
    )
    svc.clock.now = datetime(2026, 12, 3, 2, 0, 5, tzinfo=UTC)
    fired2 = svc.tick()["campaigns"]
    assert len(fired2) == 1 and _drain(svc, tmp_path) == 1
    c2 = svc.client.get(f"/campaigns/{fired2[0]}", headers=hv).json()
    assert c2["comparison"]["regressions"] == [] and c2["comparison"]["within_tolerance"] == 2

    t = svc.client.get(
        "/trends",
        params={"metric": "lean_rmse_deg", "scenario": "balance", "controller": "pid"},
        headers=hv,
    ).json()
    assert [p["campaign_id"] for p in t["points"]] == [fired[0], fired2[0]]  # scheduled only
    assert t["points"][0]["value"] == regs[0]["current"]
    assert abs(t["points"][1]["value"] - good_rmse) <= 0.05 * good_rmse
    everything = svc.client.get(
        "/trends",
        params={
            "metric": "lean_rmse_deg",
            "scenario": "balance",
            "controller": "pid",
            "scheduled_only": False,
        },
        headers=hv,
    ).json()
    assert [p["campaign_id"] for p in everything["points"]] == [good, fired[0], fired2[0]]
