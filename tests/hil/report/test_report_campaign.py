from __future__ import annotations

from pathlib import Path

import pytest
from markupsafe import escape
from report_fixtures import decay_trace, rmse_of

from hil.report import (
    PAPER_TABLE1_RMSE_DEG,
    ComparisonSpec,
    RunRecord,
    comparison_table,
    plot_run,
    write_campaign_report,
)


def test_comparison_means_and_references(records: list[RunRecord]) -> None:
    scen, ctls, cells = comparison_table(records, ComparisonSpec.paper_table1(["balance"]))
    assert scen == ["balance"]  # errored/aborted runs say nothing about a controller
    assert ctls == ["ribtc", "pid"]
    pid = cells[("balance", "pid")]
    assert pid.n == 2 and pid.mean == pytest.approx(
        (rmse_of(records, "r2") + rmse_of(records, "r3")) / 2
    )
    assert pid.reference == PAPER_TABLE1_RMSE_DEG["pid"] == 0.4391
    assert cells[("balance", "ribtc")].reference == 0.3438


def test_html_report(tmp_path: Path, records: list[RunRecord]) -> None:
    plots = plot_run(decay_trace(), tmp_path / "runs" / "r1", stem="r1")
    records[0] = records[0].model_copy(update={"plots": plots})
    rep = write_campaign_report(tmp_path / "campaign", records, ComparisonSpec.paper_table1())
    html = rep.html.read_text()
    for r in records:
        assert f'id="run-{r.run_id}"' in html
    for word in ("passed", "failed", "error", "aborted", "0.4391", "0.3438", "not_applicable"):
        assert word in html
    failing = next(r for r in records if r.outcome == "failed")
    assert str(escape(failing.verdict.reasons[0])) in html
    assert 'src="../runs/r1/r1.png"' in html
    assert rep.junit.is_file()
