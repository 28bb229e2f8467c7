"""What the campaign layer hands to the report writers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from hil.criteria import Backend, Mode, Outcome, Verdict
from hil.metrics import MetricValue

# Paper Table 1 (balance control, RMSE of the lean in degrees), by firmware `ctl_name`.
PAPER_TABLE1_RMSE_DEG: dict[str, float] = {
    "ribtc": 0.3438,
    "tsfuzzy": 0.3893,
    "fuzzy": 0.3647,
    "pid": 0.4391,
    "elman": 0.5533,
}


class RunRecord(BaseModel):
    """One finished (or broken) run, as the reports need it."""

    model_config = ConfigDict(extra="forbid")

    run_id: str = Field(min_length=1)
    scenario: str
    controller: str
    backend: Backend
    mode: Mode
    seed: int | None = None
    params: dict[str, Any] = Field(default_factory=dict)
    verdict: Verdict
    metrics: dict[str, MetricValue] = Field(default_factory=dict)
    trace_dir: Path | None = None
    plots: list[Path] = Field(default_factory=list)  # PNG/SVG files of this run
    wall_time_s: float | None = Field(default=None, ge=0)

    @property
    def outcome(self) -> Outcome:
        return self.verdict.outcome

    def case_name(self) -> str:
        """`controller/seed=N/k=v...`: unique within a scenario, stable across reruns."""
        parts = [self.controller]
        if self.seed is not None:
            parts.append(f"seed={self.seed}")
        parts += [f"{k}={self.params[k]}" for k in sorted(self.params)]
        return "/".join(parts)


class ComparisonSpec(BaseModel):
    """A metric tabulated per scenario × controller, optionally beside published values."""

    model_config = ConfigDict(extra="forbid")

    metric: str = "lean_rmse_deg"
    title: str = "Lean RMSE (deg, paper eq. 60)"
    # controller -> published value; applies to `reference_scenarios` (all when None).
    reference: dict[str, float] | None = None
    reference_label: str = "paper Table 1"
    reference_scenarios: list[str] | None = None

    @classmethod
    def paper_table1(cls, scenarios: list[str] | None = None) -> ComparisonSpec:
        return cls(reference=dict(PAPER_TABLE1_RMSE_DEG), reference_scenarios=scenarios)
