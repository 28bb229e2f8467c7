"""The dashboard in a real browser (Debian's chromium, driven by Playwright) against a
real `hil serve` (uvicorn subprocess, SQLite temp dir, a local agent on `native`).

Screenshots land in each test's tmp dir (`*.png`)."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from served import Served, live_events

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="no /usr/bin/chromium (apt-get install chromium)"
    ),
]
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright not installed")

CHROME_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
PAGE_TIMEOUT_MS = 60_000  # generous: a shared 2-core machine; never a pass/fail threshold


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    s = Served(tmp_path_factory.mktemp("served"))
    try:
        yield s
    finally:
        s.close()


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    profile = tmp_path_factory.mktemp("chromium-profile")
    sync_api.expect.set_options(timeout=PAGE_TIMEOUT_MS)
    with sync_api.sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            str(profile),
            executable_path=str(CHROMIUM),
            args=CHROME_ARGS,
            headless=True,
            viewport={"width": 1280, "height": 900},
        )
        try:
            yield ctx
        finally:
            ctx.close()
    shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture
def page(browser: Any, served: Served) -> Iterator[Any]:
    p = browser.new_page()
    p.set_default_timeout(PAGE_TIMEOUT_MS)
    errors: list[str] = []
    p.on("pageerror", lambda e: errors.append(str(e)))
    p.errors = errors
    # Every tab starts without a token: sessionStorage is per tab.
    yield p
    p.close()


def login(page: Any, served: Served, role: str) -> None:
    page.goto(served.url + "/ui")
    page.fill("#token", served.tokens[role])
    page.click("#token-form button[type=submit]")
    page.wait_for_load_state("load")
    sync_api.expect(page.locator("#whoami")).to_have_text("token set for this tab")


def test_operator_starts_a_campaign_and_reads_a_run(page: Any, served: Served, tmp_path: Path):
    login(page, served, "operator")
    sync_api.expect(page.locator("#rigs tbody tr[data-rig=n1]")).to_be_visible()
    page.check("input[name=what][value=scenario]")
    page.select_option("#start-scenario", "balance")
    page.check("input[name=controller][value=pid]")
    page.check("input[name=controller][value=ribtc]")
    page.fill("#start-set", "duration=2 s")
    page.select_option("#start-backend", "native")
    page.screenshot(path=str(tmp_path / "overview.png"), full_page=True)
    page.click("#start-submit")
    page.wait_for_url("**/ui/campaigns/*")
    cid = int(page.url.rsplit("/", 1)[1])

    sync_api.expect(page.locator("#c-state")).to_have_text("finished")
    sync_api.expect(page.locator("#c-progress-text")).to_have_text("2 / 2 runs done")
    rows = page.locator("#c-runs tbody tr[data-run]")
    sync_api.expect(rows).to_have_count(2)
    page.screenshot(path=str(tmp_path / "campaign.png"), full_page=True)

    # The UI really made the campaign, as the operator, with what the form said.
    camp = served.get(f"/campaigns/{cid}")
    assert camp["created_by"] == "ui-operator" and camp["backend"] == "native"
    runs = served.get(f"/runs?campaign_id={cid}")["items"]
    assert sorted(r["controller"] for r in runs) == ["pid", "ribtc"]
    assert all(r["state"] in ("passed", "failed") for r in runs)

    run = runs[0]
    page.click(f"#c-runs tbody tr[data-run='{run['id']}'] a")
    page.wait_for_url(f"**/ui/runs/{run['id']}")
    crit = page.locator("#criteria tbody tr")
    sync_api.expect(crit).to_have_count(len(run["verdict"]["results"]))
    first = run["verdict"]["results"][0]
    sync_api.expect(crit.first.locator("td").nth(0)).to_have_text(first["name"])
    sync_api.expect(crit.first.locator("td").nth(5)).to_have_text(first["status"].replace("_", " "))
    statuses = {r["status"] for r in run["verdict"]["results"]}
    assert page.locator("#criteria tbody tr.c-not_applicable").count() == sum(
        1 for r in run["verdict"]["results"] if r["status"] == "not_applicable"
    )
    assert "not_applicable" in statuses  # native: the timing criteria do not apply
    failing = [r["reason"] for r in run["verdict"]["results"] if r["status"] == "fail"]
    for reason in failing:
        sync_api.expect(page.locator("#reasons")).to_contain_text(reason)

    img = page.locator("#plots img.plot").first
    sync_api.expect(img).to_be_visible()
    page.wait_for_function(
        "() => { const i = document.querySelector('#plots img.plot');"
        " return i && i.complete && i.naturalWidth > 100; }"
    )
    sync_api.expect(page.locator("#live-status")).to_have_text("stored trace")
    # The lean/effort canvas has the trace drawn in the lean colour (#1f5fbf).
    blue = page.evaluate(
        """() => { const c = document.getElementById('live');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let n = 0;
        for (let i = 0; i < d.length; i += 4)
          if (d[i] === 31 && d[i+1] === 95 && d[i+2] === 191) n++;
        return n; }"""
    )
    assert blue > 200, "the lean trace was not drawn on the canvas"
    page.screenshot(path=str(tmp_path / "run.png"), full_page=True)
    assert page.errors == []


def test_viewer_reads_every_page_and_may_not_start(page: Any, served: Served, tmp_path: Path):
    login(page, served, "viewer")
    camps = served.get("/campaigns")["items"]
    any_run = served.get("/runs?limit=1")["items"]
    paths = ["/ui", "/ui/rigs", "/ui/campaigns", "/ui/trends"]
    if camps:
        paths.append(f"/ui/campaigns/{camps[0]['id']}")
    if any_run:
        paths.append(f"/ui/runs/{any_run[0]['id']}")
    for path in paths:
        page.goto(served.url + path)
        page.wait_for_load_state("networkidle")
        assert page.locator("#flash.error:not([hidden])").count() == 0, (
            path,
            page.locator("#flash").text_content(),
        )
        name = path.strip("/").replace("/", "_") or "root"
        page.screenshot(path=str(tmp_path / f"viewer_{name}.png"), full_page=True)
    page.goto(served.url + "/ui/rigs")
    sync_api.expect(page.locator("#rigs tbody tr[data-rig=n1] td").nth(1)).to_have_text("native")

    # Trend of balance × pid over every campaign (none are scheduled here).
    page.goto(served.url + "/ui/trends")
    page.wait_for_selector("#t-controller option", state="attached")
    page.select_option("#t-scenario", "balance")
    page.select_option("#t-controller", "pid")
    page.uncheck("#t-scheduled")
    page.click("#trend-form button[type=submit]")
    want = served.get(
        "/trends?metric=lean_rmse_deg&scenario=balance&controller=pid&scheduled_only=false"
    )["points"]
    sync_api.expect(page.locator("#trend-points tbody tr")).to_have_count(max(len(want), 1))
    dots = sum(1 for p in want if p["value"] is not None)
    sync_api.expect(page.locator("#trend circle.dot")).to_have_count(dots)
    page.screenshot(path=str(tmp_path / "viewer_trend_all.png"), full_page=True)

    page.goto(served.url + "/ui")
    page.wait_for_selector("#start-campaign option", state="attached")
    n_before = served.get("/campaigns")["total"]
    page.click("#start-submit")
    sync_api.expect(page.locator("#flash")).to_contain_text("may not do this")
    assert served.get("/campaigns")["total"] == n_before
    assert page.errors == []


def test_without_token_the_pages_ask_for_one_and_show_no_data(page: Any, served: Served):
    page.goto(served.url + "/ui/campaigns")
    sync_api.expect(page.locator("#flash")).to_contain_text("Enter an API token")
    page.wait_for_load_state("networkidle")
    assert page.locator("#campaigns tbody tr[data-campaign]").count() == 0


def test_data_is_escaped_not_interpreted(page: Any, served: Served, tmp_path: Path):
    hostile = '<img src=x onerror="window.__xss = 1">'
    served.post(
        "/campaigns",
        {
            "definition": {
                "name": hostile,
                "scenarios": ["balance"],
                "controllers": ["pid"],
                "set": ["duration=1 s"],
            },
            "backend": "virtual",  # no virtual rig here: stays queued, nothing runs
        },
    )
    login(page, served, "viewer")
    page.goto(served.url + "/ui/campaigns")
    cell = page.locator("#campaigns tbody tr[data-campaign] td").nth(1)
    sync_api.expect(cell).to_have_text(hostile)
    page.wait_for_load_state("networkidle")
    assert page.evaluate("() => window.__xss") is None
    assert page.locator("#campaigns img").count() == 0


def test_live_stream_follows_a_run_to_its_end(served: Served) -> None:
    # A virtual-back-end run waits in the queue (no virtual rig): the stream reports it
    # queued, keeps going, and ends when the run is cancelled.
    created = served.post(
        "/campaigns",
        {
            "definition": {"name": "live", "scenarios": ["balance"], "controllers": ["pid"]},
            "backend": "virtual",
        },
    )
    run = served.get(f"/runs?campaign_id={created['id']}")["items"][0]
    ev = live_events(
        served,
        run["id"],
        "end",
        lambda: served.post(f"/runs/{run['id']}/cancel", {}),
    )
    kinds = [k for k, _ in ev]
    assert kinds[0] == "state" and ev[0][1]["state"] == "queued"
    assert ev[-1] == ("end", {"state": "aborted"})
    assert ("state", "aborted") in [(k, d.get("state")) for k, d in ev[1:]]

    # A finished run's stream carries its stored trace, decimated.
    done = [r for r in served.get("/runs?limit=500")["items"] if r["state"] in ("passed", "failed")]
    if not done:
        pytest.skip("no finished run in this module's service (run the whole module)")
    ev = live_events(served, done[0]["id"], "end", lambda: None)
    series = dict(ev)["series"]
    assert series["n"] > 0 and len(series["t"]) == len(series["theta_deg"]) > 10
    assert len(series["t"]) <= 1500
