"""Reports: per-run plots, per-campaign HTML and JUnit."""

from hil.report.campaign import (
    CampaignReport,
    ComparisonCell,
    comparison_table,
    write_campaign_report,
)
from hil.report.junit import junit_tree, write_junit
from hil.report.plots import plot_run
from hil.report.records import PAPER_TABLE1_RMSE_DEG, ComparisonSpec, RunRecord

__all__ = [
    "PAPER_TABLE1_RMSE_DEG",
    "CampaignReport",
    "ComparisonCell",
    "ComparisonSpec",
    "RunRecord",
    "comparison_table",
    "junit_tree",
    "plot_run",
    "write_campaign_report",
    "write_junit",
]
