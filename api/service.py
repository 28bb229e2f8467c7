"""Service logic shared by the routes and the background loop (no HTTP here)."""

from __future__ import annotations

import html
import shutil
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from api import definitions, queue, regression, scheduler
from api.config import Settings
from api.definitions import DefinitionError
from api.models import Artifact, Baseline, Campaign, Run, RunAttempt, Schedule
from api.schemas import CampaignStart

Clock = Callable[[], datetime]


class Service:
    """What the app does; `clock` is injectable so tests can fire schedules at will."""

    def __init__(self, settings: Settings, clock: Clock) -> None:
        self.settings = settings
        self.clock = clock

    @property
    def data_dir(self) -> Path:
        return self.settings.data_dir

    # --- campaigns --------------------------------------------------------------------

    def start_campaign(
        self,
        session: Session,
        req: CampaignStart,
        *,
        created_by: str | None,
        schedule_id: int | None = None,
        field: str = "body",
    ) -> Campaign:
        if (req.campaign is None) == (req.definition is None):
            raise DefinitionError(f"{field}.campaign", "give exactly one of campaign, definition")
        if req.definition is not None:
            data = dict(req.definition)
            where = f"{field}.definition"
        else:
            assert req.campaign is not None
            data = definitions.campaign_data(session, req.campaign, f"{field}.campaign")
            where = f"{field}.campaign"
        if req.backend is not None:
            data["backend"] = req.backend
        if req.mode is not None:
            data["mode"] = req.mode
        limits = self.settings.limits
        camp_def = definitions.validate_campaign(session, self.data_dir, data, limits, where)
        plans = definitions.plan_campaign(camp_def, limits, where)
        if req.baseline_id is not None and session.get(Baseline, req.baseline_id) is None:
            raise DefinitionError(f"{field}.baseline_id", f"baseline {req.baseline_id} not found")
        return queue.create_campaign(
            session,
            name=camp_def.name,
            definition=data,
            plans=plans,
            backend=camp_def.backend,
            mode=camp_def.mode,
            priority=req.priority,
            timeout_s=req.timeout_s or self.settings.run_timeout_s,
            rig_pin=req.rig,
            schedule_id=schedule_id,
            baseline_id=req.baseline_id,
            created_by=created_by,
            now=self.clock(),
        )

    # --- background work ----------------------------------------------------------------

    def tick(self, session: Session) -> dict[str, list[int]]:
        """Expire lost leases and fire due schedules (run every `sweep_interval_s`)."""
        now = self.clock()
        interrupted = queue.sweep_expired(session, now=now)
        fired = scheduler.fire_due(session, now, self._start_scheduled)
        return {"interrupted": interrupted, "campaigns": fired}

    def _start_scheduled(self, session: Session, sch: Schedule) -> Campaign:
        req = CampaignStart.model_validate(sch.campaign)
        if sch.baseline_id is not None:
            req = req.model_copy(update={"baseline_id": sch.baseline_id})
        return self.start_campaign(
            session, req, created_by=f"schedule:{sch.name}", schedule_id=sch.id
        )

    # --- finishing a campaign: report + baseline comparison ------------------------------

    def on_campaign_finished(self, session: Session, camp: Campaign) -> None:
        runs = list(
            session.scalars(select(Run).where(Run.campaign_id == camp.id).order_by(Run.index))
        )
        if camp.baseline_id is not None:
            base = session.get(Baseline, camp.baseline_id)
            if base is not None:
                current = regression.cell_means(runs, base.tolerances)
                camp.comparison = {
                    "baseline_id": base.id,
                    "baseline": base.name,
                    **regression.compare(base.values, current, base.tolerances),
                }
        try:
            camp.report_dir = self._write_report(session, camp, runs)
        except Exception as e:  # a report failure must never lose the results
            camp.summary = {**camp.summary, "report_error": f"{type(e).__name__}: {e}"}

    def _write_report(self, session: Session, camp: Campaign, runs: list[Run]) -> str:
        from hil.campaign import Campaign as CampaignModel
        from hil.report import write_campaign_report

        rel = Path("campaigns") / str(camp.id) / "report"
        out = self.data_dir / rel
        if out.exists():
            shutil.rmtree(out)
        (out / "plots").mkdir(parents=True)
        records = [self._record(session, r, out) for r in runs]
        try:
            spec = CampaignModel.model_construct(**camp.definition).comparison_spec()
        except Exception:
            spec = None
        write_campaign_report(out, records, spec, title=f"campaign {camp.id}: {camp.name}")
        if camp.comparison is not None:
            _append_comparison(out / "index.html", camp.comparison)
        return rel.as_posix()

    def _record(self, session: Session, run: Run, out: Path) -> Any:
        from hil.criteria import RunContext, evaluate
        from hil.report import RunRecord
        from hil.scenario import Scenario

        att = session.scalar(
            select(RunAttempt)
            .where(RunAttempt.run_id == run.id, RunAttempt.result_digest.is_not(None))
            .order_by(RunAttempt.number.desc())
            .limit(1)
        )
        if att is not None and att.result is not None and run.state == att.outcome:
            data = dict(att.result)
            plots = []
            for a in session.scalars(
                select(Artifact).where(
                    Artifact.run_id == run.id,
                    Artifact.attempt == att.number,
                    Artifact.name.like("plots/%"),
                )
            ):
                dst = out / "plots" / f"run{run.id}-{Path(a.name).name}"
                shutil.copyfile(self.data_dir / a.path, dst)
                plots.append(dst)
            data.update(run_id=run.case, plots=plots, trace_dir=None)
            return RunRecord.model_validate(data)
        # No stored result (aborted before it started, interrupted twice): say so.
        scen = Scenario.model_validate(run.scenario)
        reason = "; ".join(str(x) for x in run.reasons) or run.state
        ctx = RunContext(
            backend=run.backend,  # type: ignore[arg-type]
            mode=run.mode,  # type: ignore[arg-type]
            aborted=reason if run.state == "aborted" else None,
            error=None if run.state == "aborted" else reason,
        )
        return RunRecord(
            run_id=run.case,
            scenario=run.scenario_name,
            controller=run.controller,
            backend=run.backend,
            mode=run.mode,
            seed=run.seed,  # type: ignore[arg-type]
            params=run.params,
            verdict=evaluate(scen.criteria, {}, ctx),
        )


def _append_comparison(index: Path, comparison: dict[str, Any]) -> None:
    """The baseline comparison as a section of the campaign page."""

    def rows(items: list[dict[str, Any]]) -> str:
        return "".join(
            "<tr>"
            + "".join(
                f"<td>{html.escape(_fmt(e.get(k)))}</td>"
                for k in (
                    "scenario",
                    "controller",
                    "metric",
                    "baseline",
                    "current",
                    "delta",
                    "tolerance",
                )
            )
            + "</tr>"
            for e in items
        )

    head = (
        "<tr><th>scenario</th><th>controller</th><th>metric</th><th>baseline</th>"
        "<th>current</th><th>Δ</th><th>tolerance</th></tr>"
    )
    name = html.escape(str(comparison.get("baseline")))
    section = (
        f'<section id="baseline"><h2>Against baseline {name}</h2>'
        f"<h3>Regressions ({len(comparison['regressions'])})</h3>"
        f"<table>{head}{rows(comparison['regressions'])}</table>"
        f"<h3>Improvements ({len(comparison['improvements'])})</h3>"
        f"<table>{head}{rows(comparison['improvements'])}</table>"
        f"<p>{comparison['within_tolerance']} comparisons within tolerance.</p></section>"
    )
    text = index.read_text(encoding="utf-8")
    if "</body>" in text:
        text = text.replace("</body>", section + "</body>", 1)
    else:
        text += section
    index.write_text(text, encoding="utf-8")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "—" if v is None else str(v)
