"""Campaign report: an HTML page (jinja2) and a JUnit file from a list of run records."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jinja2

from hil.criteria import CriterionResult, Outcome
from hil.report.junit import write_junit
from hil.report.records import ComparisonSpec, RunRecord
from hil.report.templates import CAMPAIGN_HTML

KEY_METRICS = ("lean_rmse_deg", "settling_time_s", "lean_max_abs_deg", "fell")


@dataclass(frozen=True)
class ComparisonCell:
    mean: float | None
    n: int  # runs with a defined value
    failed: int  # runs of this cell whose value is undefined (None)
    reference: float | None


@dataclass(frozen=True)
class CampaignReport:
    html: Path
    junit: Path


def _fmt(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "NaN" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def _limit_text(c: CriterionResult) -> str:
    if isinstance(c.limit, tuple):
        return f"in [{_fmt(c.limit[0])}, {_fmt(c.limit[1])}]"
    return f"{c.op} {_fmt(c.limit)}"


def comparison_table(
    runs: Sequence[RunRecord], spec: ComparisonSpec
) -> tuple[list[str], list[str], dict[tuple[str, str], ComparisonCell]]:
    """(scenarios, controllers, cells): mean of `spec.metric` over each pair's runs.

    Errored and aborted runs are left out: they say nothing about the controller.
    """
    scenarios: list[str] = []
    controllers: list[str] = []
    values: dict[tuple[str, str], list[float | None]] = {}
    for r in runs:
        if r.outcome in (Outcome.ERROR, Outcome.ABORTED):
            continue
        if r.scenario not in scenarios:
            scenarios.append(r.scenario)
        if r.controller not in controllers:
            controllers.append(r.controller)
        v = r.metrics.get(spec.metric)
        values.setdefault((r.scenario, r.controller), []).append(
            None if v is None or isinstance(v, bool) else float(v)
        )
    cells = {}
    for (sc, ctl), vs in values.items():
        defined = [v for v in vs if v is not None]
        ref = None
        if spec.reference and (spec.reference_scenarios is None or sc in spec.reference_scenarios):
            ref = spec.reference.get(ctl)
        cells[(sc, ctl)] = ComparisonCell(
            mean=sum(defined) / len(defined) if defined else None,
            n=len(defined),
            failed=len(vs) - len(defined),
            reference=ref,
        )
    return scenarios, controllers, cells


def write_campaign_report(
    out_dir: str | Path,
    runs: Sequence[RunRecord],
    comparison: ComparisonSpec | None = None,
    *,
    title: str = "bicycle-hil campaign",
) -> CampaignReport:
    """Write `index.html` and `junit.xml` into `out_dir`; plots are linked relatively."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined)
    template = env.from_string(CAMPAIGN_HTML)
    scenarios, controllers, cells = (
        comparison_table(runs, comparison) if comparison else ([], [], {})
    )
    counts = {o.value: sum(1 for r in runs if r.outcome is o) for o in Outcome}

    def rel(p: Path) -> str:
        return Path(os.path.relpath(Path(p).resolve(), out.resolve())).as_posix()

    html = template.render(
        title=title,
        runs=list(runs),
        counts={k: v for k, v in counts.items() if v},
        key_metrics=KEY_METRICS,
        comparison=comparison,
        comparison_scenarios=scenarios,
        comparison_controllers=controllers,
        comparison_cells=cells,
        fmt=_fmt,
        limit_text=_limit_text,
        rel=rel,
    )
    html_path = out / "index.html"
    html_path.write_text(html, encoding="utf-8")
    junit_path = write_junit(out / "junit.xml", runs, suite_name=title)
    return CampaignReport(html=html_path, junit=junit_path)
