"""Pass/fail criteria over run metrics, and the verdict of a run.

A criterion reads like an OpenHTF measurement: a metric name, a comparison, a limit and
a unit (`Criterion.at_most("lean_rmse_deg", 0.5, "deg")`). Criteria are pydantic models,
so scenario files (YAML/JSON) load them with errors that name the offending field.

Applicability is explicit. Wall-clock timing (host tick lateness) means nothing in
lockstep or on the in-process `native` back-end; firmware timing (compute cycles, round
trip, deadline misses, bad frames) means nothing on `native`, which has no firmware
clock and no wire. Such criteria come out `not_applicable` and the verdict lists them,
so nothing passes silently.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from enum import StrEnum
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, model_validator

from hil.metrics import MetricValue, metric_unit

Backend = Literal["serial", "virtual", "native"]
Mode = Literal["realtime", "lockstep"]
Op = Literal["<=", "<", ">=", ">", "==", "in"]
Status = Literal["pass", "fail", "not_applicable", "missing"]


class Outcome(StrEnum):
    PASSED = "passed"
    FAILED = "failed"
    ERROR = "error"  # the rig or infrastructure broke: never a verdict on the controller
    ABORTED = "aborted"


# Metric-name prefixes whose meaning depends on where the run happened.
WALL_CLOCK_PREFIXES: tuple[str, ...] = ("host_lateness_",)
FIRMWARE_TIMING_PREFIXES: tuple[str, ...] = ("fw_cycles_", "rtt_", "deadline_misses", "bad_frames")

_UNIT_SYMBOL = {"deg": "°", "deg/s": "°/s", "%": "%", "bool": "", "count": "", "fraction": ""}


class RunContext(BaseModel):
    """Where and how the run happened, and whether the run itself broke."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    backend: Backend
    mode: Mode
    error: str | None = None  # reason when the rig/infrastructure failed
    aborted: str | None = None  # reason when someone stopped the run


class Condition(BaseModel):
    """Matches a context when every field given equals the context's."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    backend: Backend | None = None
    mode: Mode | None = None

    def matches(self, ctx: RunContext) -> bool:
        return (self.backend is None or self.backend == ctx.backend) and (
            self.mode is None or self.mode == ctx.mode
        )

    def describe(self) -> str:
        parts = [f"{k} = {v}" for k, v in (("mode", self.mode), ("backend", self.backend)) if v]
        return " and ".join(parts) or "always"


def builtin_not_applicable(metric: str) -> tuple[Condition, ...]:
    """The conditions under which a metric is meaningless, by what it measures."""
    if metric.startswith(WALL_CLOCK_PREFIXES):
        return (Condition(mode="lockstep"), Condition(backend="native"))
    if metric.startswith(FIRMWARE_TIMING_PREFIXES):
        return (Condition(backend="native"),)
    return ()


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "NaN"
        return f"{v:.4g}"
    return str(v)


def _with_unit(v: Any, unit: str | None) -> str:
    sym = _UNIT_SYMBOL.get(unit, unit) if unit else ""
    return f"{_fmt(v)} {sym}".rstrip() if sym else _fmt(v)


class Criterion(BaseModel):
    """`<metric> <op> <limit>`; `in` takes a closed range `[low, high]`."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    metric: str = Field(min_length=1)
    op: Op
    limit: bool | int | float | tuple[float, float]
    unit: str | None = None  # must equal the metric's unit when both are known
    name: str | None = None  # display name; defaults to the metric
    not_applicable_when: tuple[Condition, ...] = ()
    # What an undefined value (metric is None: never settled, never measured) means.
    when_undefined: Literal["fail", "not_applicable"] = "fail"

    @model_validator(mode="after")
    def _check(self) -> Criterion:
        if self.op == "in":
            if not isinstance(self.limit, tuple):
                raise ValueError(f"limit: op 'in' needs [low, high], got {self.limit!r}")
            if self.limit[0] > self.limit[1]:
                raise ValueError(f"limit: range low {self.limit[0]} > high {self.limit[1]}")
        elif isinstance(self.limit, tuple):
            raise ValueError(f"limit: op {self.op!r} needs a single number, got a range")
        elif isinstance(self.limit, bool) and self.op != "==":
            raise ValueError(f"limit: a boolean limit needs op '==', got {self.op!r}")
        known = metric_unit(self.metric)
        if self.unit is not None and known is not None and self.unit != known:
            raise ValueError(
                f"unit: metric {self.metric!r} is in {known!r}, criterion says {self.unit!r}"
            )
        return self

    # OpenHTF-style constructors.
    @classmethod
    def at_most(cls, metric: str, limit: float, unit: str | None = None, **kw: Any) -> Criterion:
        return cls(metric=metric, op="<=", limit=limit, unit=unit, **kw)

    @classmethod
    def at_least(cls, metric: str, limit: float, unit: str | None = None, **kw: Any) -> Criterion:
        return cls(metric=metric, op=">=", limit=limit, unit=unit, **kw)

    @classmethod
    def equals(cls, metric: str, limit: bool | int | float, **kw: Any) -> Criterion:
        return cls(metric=metric, op="==", limit=limit, **kw)

    @classmethod
    def in_range(
        cls, metric: str, low: float, high: float, unit: str | None = None, **kw: Any
    ) -> Criterion:
        return cls(metric=metric, op="in", limit=(low, high), unit=unit, **kw)

    @property
    def label(self) -> str:
        return self.name or self.metric

    @property
    def effective_unit(self) -> str | None:
        return self.unit or metric_unit(self.metric)

    def limit_text(self) -> str:
        u = self.effective_unit
        if isinstance(self.limit, tuple):
            return f"in [{_fmt(self.limit[0])}, {_fmt(self.limit[1])}]" + (
                f" {_UNIT_SYMBOL.get(u, u)}".rstrip() if u else ""
            )
        return f"{self.op} {_with_unit(self.limit, u)}"

    def check(self, value: MetricValue) -> bool:
        """True when a defined value meets the limit (NaN never does)."""
        if value is None:
            raise ValueError("check() needs a defined value")
        if isinstance(value, float) and math.isnan(value):
            return False
        lim = self.limit
        if self.op == "==":
            return value == lim
        if isinstance(value, bool) or isinstance(lim, bool):
            return False  # ordering booleans is meaningless; the validator keeps limits sane
        if isinstance(lim, tuple):
            return lim[0] <= value <= lim[1]
        return {
            "<=": value <= lim,
            "<": value < lim,
            ">=": value >= lim,
            ">": value > lim,
        }[self.op]


_NEGATED = {"<=": ">", "<": ">=", ">=": "<", ">": "<=", "==": "!=", "in": "not in"}


class CriterionResult(BaseModel):
    model_config = ConfigDict(frozen=True)

    name: str
    metric: str
    op: Op
    limit: bool | int | float | tuple[float, float]
    unit: str | None
    value: MetricValue
    status: Status
    reason: str | None = None  # why it failed / is missing / does not apply


class Verdict(BaseModel):
    model_config = ConfigDict(frozen=True)

    outcome: Outcome
    results: list[CriterionResult]
    reasons: list[str]  # human-readable: run error first, then every failing criterion
    error: str | None = None

    @property
    def failing(self) -> list[CriterionResult]:
        return [r for r in self.results if r.status in ("fail", "missing")]

    @property
    def not_applicable(self) -> list[CriterionResult]:
        return [r for r in self.results if r.status == "not_applicable"]


def _judge(c: Criterion, metrics: Mapping[str, MetricValue], ctx: RunContext) -> CriterionResult:
    base = {
        "name": c.label,
        "metric": c.metric,
        "op": c.op,
        "limit": c.limit,
        "unit": c.effective_unit,
    }
    for cond in (*builtin_not_applicable(c.metric), *c.not_applicable_when):
        if cond.matches(ctx):
            return CriterionResult(
                **base,
                value=metrics.get(c.metric),
                status="not_applicable",
                reason=f"{c.label}: not applicable ({cond.describe()})",
            )
    if c.metric not in metrics:
        return CriterionResult(
            **base,
            value=None,
            status="missing",
            reason=f"{c.label}: metric {c.metric!r} missing from the run's metrics",
        )
    value = metrics[c.metric]
    if value is None:
        if c.when_undefined == "not_applicable":
            return CriterionResult(
                **base,
                value=None,
                status="not_applicable",
                reason=f"{c.label}: undefined for this run (treated as not applicable)",
            )
        return CriterionResult(
            **base,
            value=None,
            status="fail",
            reason=f"{c.label}: undefined for this run (never reached/measured), "
            f"limit {c.limit_text()}",
        )
    if c.check(value):
        return CriterionResult(**base, value=value, status="pass")
    u = c.effective_unit
    if isinstance(c.limit, tuple):
        why = f"{c.label} = {_with_unit(value, u)} not {c.limit_text()}"
    else:
        why = f"{c.label} = {_with_unit(value, u)} {_NEGATED[c.op]} limit {_with_unit(c.limit, u)}"
    return CriterionResult(**base, value=value, status="fail", reason=why)


def evaluate(
    criteria: Iterable[Criterion], metrics: Mapping[str, MetricValue], context: RunContext
) -> Verdict:
    """Judge every criterion; a run error or abort decides the outcome over any result."""
    results = [_judge(c, metrics, context) for c in criteria]
    failing = [r for r in results if r.status in ("fail", "missing")]
    reasons = [r.reason for r in failing if r.reason]
    if context.error is not None:
        outcome = Outcome.ERROR
        reasons.insert(0, f"run error: {context.error}")
    elif context.aborted is not None:
        outcome = Outcome.ABORTED
        reasons.insert(0, f"run aborted: {context.aborted}")
    else:
        outcome = Outcome.FAILED if failing else Outcome.PASSED
    return Verdict(
        outcome=outcome, results=results, reasons=reasons, error=context.error or context.aborted
    )


_CRITERIA_LIST = TypeAdapter(list[Criterion])


def parse_criteria(data: Any) -> list[Criterion]:
    """Criteria from plain data (a list of mappings, or `{"criteria": [...]}`)."""
    if isinstance(data, Mapping) and "criteria" in data:
        data = data["criteria"]
    return _CRITERIA_LIST.validate_python(data)


def load_criteria(path: str | Path) -> list[Criterion]:
    """Criteria from a `.yaml`/`.yml`/`.json` file."""
    p = Path(path)
    text = p.read_text(encoding="utf-8")
    data = json.loads(text) if p.suffix == ".json" else yaml.safe_load(text)
    return parse_criteria(data)
