"""Campaign files: a matrix of scenarios × controllers × sweeps × seeds (docs/campaigns.md)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from hil import controllers as ctl
from hil.criteria import Backend, Criterion, Mode
from hil.scenario import (
    ScenarioError,
    apply_overrides,
    parse_set,
    read_yaml,
    resolve_source,
    validate_document,
)

BUILTIN_DIR = Path(__file__).resolve().parent.parent / "campaigns"


def split_scoped(item: str) -> tuple[str | None, str]:
    """`name:dotted.key=value` -> (name, rest); unscoped -> (None, item).

    A scope lets one `set` reach a single scenario (lateral_disturbance's push time)
    where the same key would not validate on the others.
    """
    key, eq, _ = item.partition("=")
    scope, colon, _ = key.partition(":")
    if eq and colon and scope.strip():
        return scope.strip(), item[len(scope) + 1 :].lstrip()
    return None, item


class CampaignError(ValueError):
    """A campaign file that does not validate; the message names every field."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class ControllerChoice(_Model):
    """Replaces the scenario's whole `controller` block (its params belong to its law)."""

    name: str
    params: dict[str, float] = Field(default_factory=dict)
    initial_values: Literal["simulation", "experimental"] | None = None

    @model_validator(mode="before")
    @classmethod
    def _from_name(cls, data: Any) -> Any:
        return {"name": data} if isinstance(data, str) else data

    @field_validator("name")
    @classmethod
    def _known(cls, v: str) -> str:
        names = ctl.controller_names()
        if v not in names:
            raise ValueError(f"controller {v!r} unknown; known: {names}")
        return v

    def block(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "params": dict(self.params)}
        if self.initial_values is not None:
            out["initial_values"] = self.initial_values
        elif self.name == "ribtc":
            # Every paper comparison runs RIBTC on its experimental initial values.
            out["initial_values"] = "experimental"
        return out


class CriteriaOverride(_Model):
    """Per-campaign criteria: `replace` the scenario's list, then `drop` / `add`."""

    replace: list[Criterion] | None = None
    drop: list[str] = Field(default_factory=list, description="metric names to remove")
    add: list[Criterion] = Field(default_factory=list)

    def apply(self, criteria: Sequence[Criterion]) -> list[Criterion]:
        out = list(self.replace) if self.replace is not None else list(criteria)
        out = [c for c in out if c.metric not in self.drop]
        return out + list(self.add)


class EnvelopeSpec(_Model):
    """Bisection for the largest value of `parameter` each controller survives."""

    parameter: str = Field(min_length=1, description="dotted scenario key, e.g. events.0.magnitude")
    low: float = Field(description="expected to survive (verified)")
    high: float = Field(description="expected to fail (verified)")
    tolerance: float = Field(gt=0, description="stop when the bracket is this narrow")
    max_runs: int = Field(12, ge=3, le=200, description="per controller, bracket ends included")
    # all: the scenario's verdict; otherwise only criteria on these metrics decide.
    survive: Literal["all"] | list[str] = "all"
    unit: str = Field("", description="display unit of `parameter` for the report")

    @model_validator(mode="after")
    def _order(self) -> EnvelopeSpec:
        if not self.low < self.high:
            raise ValueError(f"high: must exceed low ({self.low:g})")
        return self


class Campaign(_Model):
    name: str = Field(min_length=1)
    description: str = ""
    kind: Literal["matrix", "envelope"] = "matrix"
    scenarios: list[str] = Field(min_length=1, description="built-in names or file paths")
    controllers: list[ControllerChoice] | None = None  # None: each scenario's own
    set: list[str] = Field(default_factory=list, description="--set overrides for every run")
    sweep: dict[str, list[Any]] = Field(default_factory=dict)
    seeds: list[int] | None = Field(None, min_length=1)
    repetitions: int = Field(1, ge=1, le=10_000)
    backend: Backend = "native"
    mode: Mode = "lockstep"
    criteria: CriteriaOverride | None = None
    comparison: Literal["paper_table1"] | None = None
    comparison_scenarios: list[str] | None = None
    envelope: EnvelopeSpec | None = None

    @field_validator("set")
    @classmethod
    def _sets(cls, v: list[str]) -> list[str]:
        for i, item in enumerate(v):
            try:
                parse_set(split_scoped(item)[1])
            except ScenarioError as e:
                raise ValueError(f"{i}: {e}") from None
        return v

    def sets_for(self, scenario: str) -> list[str]:
        """`set` entries that apply to `scenario` (unscoped ones and `scenario:...`)."""
        out = []
        for item in self.set:
            scope, rest = split_scoped(item)
            if scope is None or scope == scenario or scope == Path(scenario).stem:
                out.append(rest)
        return out

    @field_validator("sweep")
    @classmethod
    def _sweep(cls, v: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for k, vals in v.items():
            if not vals:
                raise ValueError(f"{k}: needs at least one value")
            try:
                parse_set(f"{k}=0")
            except ScenarioError as e:
                raise ValueError(f"{k}: {e}") from None
        return v

    @model_validator(mode="after")
    def _coherent(self) -> Campaign:
        if self.seeds is not None and self.repetitions != 1:
            raise ValueError("repetitions: give either seeds or repetitions")
        if self.kind == "envelope" and self.envelope is None:
            raise ValueError("envelope: an envelope campaign needs its search settings")
        if self.kind == "matrix" and self.envelope is not None:
            raise ValueError("envelope: only for kind: envelope")
        if self.envelope is not None and self.envelope.parameter in self.sweep:
            raise ValueError(f"sweep.{self.envelope.parameter}: is the envelope's parameter")
        for i, s in enumerate(self.scenarios):
            try:
                resolve_source(s)
            except ScenarioError as e:
                raise ValueError(f"scenarios.{i}: {e}") from None
        names = {*self.scenarios, *(Path(s).stem for s in self.scenarios)}
        for i, item in enumerate(self.set):
            scope = split_scoped(item)[0]
            if scope is not None and scope not in names:
                raise ValueError(f"set.{i}: scope {scope!r} is none of the scenarios")
        return self

    def comparison_spec(self) -> Any:
        from hil.report import ComparisonSpec

        if self.comparison == "paper_table1":
            return ComparisonSpec.paper_table1(self.comparison_scenarios)
        return None

    @classmethod
    def from_data(cls, data: Any, source: str = "campaign") -> Campaign:
        return validate_document(cls, data, source, "campaign", CampaignError)


def builtin_campaigns() -> dict[str, Path]:
    return {p.stem: p for p in sorted(BUILTIN_DIR.glob("*.yaml"))}


def load_campaign(source: str | Path, overrides: Sequence[str] = ()) -> Campaign:
    """A campaign from a file or a built-in name; `overrides` are `--set` on the campaign."""
    p = Path(source)
    if not (p.suffix in (".yaml", ".yml") or p.exists()):
        lib = builtin_campaigns()
        if str(source) not in lib:
            raise CampaignError(
                f"campaign {str(source)!r}: not a file nor a built-in ({sorted(lib)})"
            )
        p = lib[str(source)]
    if not p.exists():
        raise CampaignError(f"{p}: no such campaign file")
    try:
        data = read_yaml(p)
    except ScenarioError as e:
        raise CampaignError(str(e)) from None
    if overrides and isinstance(data, Mapping):
        data = apply_overrides(data, overrides)
    return Campaign.from_data(data, source=str(p))
