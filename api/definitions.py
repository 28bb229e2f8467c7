"""Stored scenario and campaign definitions, validated exactly like the CLI's files.

The service never re-implements validation or matrix expansion: scenarios go through
`hil.scenario.Scenario.from_data`, campaigns through `hil.campaign.Campaign.from_data`
and `hil.campaign.expand`. A campaign may name built-in scenarios or scenarios stored
in the service; stored ones are written to `<data>/definitions/scenarios/NAME.yaml`
and the campaign's copy points at that file, so `load_scenario` reads them like any
file. File paths are refused over the API (a request must not read the server's disk).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml
from sqlalchemy import select
from sqlalchemy.orm import Session

from api.config import Limits
from api.models import CampaignDef, ScenarioDef
from api.queue import RunPlan
from hil.campaign import Campaign, CampaignError, builtin_campaigns, expand
from hil.scenario import Scenario, ScenarioError, builtin_scenarios


class DefinitionError(ValueError):
    """Invalid definition; `field` is the request field it concerns (for the 422 body)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


def validate_scenario(data: Any, limits: Limits, field: str = "body") -> Scenario:
    try:
        scen = Scenario.from_data(data, source="scenario")
    except ScenarioError as e:
        raise DefinitionError(field, str(e)) from None
    check_scenario_limits(scen, limits, field)
    return scen


def check_scenario_limits(scen: Scenario, limits: Limits, field: str) -> None:
    if scen.duration > limits.max_duration_s:
        raise DefinitionError(
            f"{field}.duration",
            f"{scen.duration:g} s is over the service limit of {limits.max_duration_s:g} s",
        )
    for i, ev in enumerate(scen.events):
        for key in ("magnitude", "value", "std"):
            v = getattr(ev, key, None)
            if isinstance(v, int | float) and abs(v) > limits.max_disturbance_nm:
                raise DefinitionError(
                    f"{field}.events.{i}.{key}",
                    f"|{v:g}| is over the service limit of {limits.max_disturbance_nm:g}",
                )


def scenario_summary(scen: Scenario) -> dict[str, Any]:
    return {
        "description": scen.description,
        "duration_s": scen.duration,
        "variant": scen.plant.variant,
        "controller": scen.controller.name,
        "criteria": len(scen.criteria),
    }


def scenario_files_dir(data_dir: Path) -> Path:
    return data_dir / "definitions" / "scenarios"


def write_scenario_file(data_dir: Path, name: str, data: Mapping[str, Any]) -> Path:
    d = scenario_files_dir(data_dir)
    d.mkdir(parents=True, exist_ok=True)
    p = d / f"{name}.yaml"
    tmp = p.with_suffix(".tmp")
    tmp.write_text(yaml.safe_dump(dict(data), sort_keys=False), encoding="utf-8")
    tmp.replace(p)
    return p


def _resolve_scenarios(
    session: Session, data_dir: Path, data: Mapping[str, Any], field: str
) -> dict[str, Any]:
    """A copy of campaign data whose stored scenario names point at their files."""
    out = dict(data)
    names = data.get("scenarios")
    if not isinstance(names, list):
        return out
    builtins = builtin_scenarios()
    resolved = []
    for i, name in enumerate(names):
        if not isinstance(name, str):
            resolved.append(name)
            continue
        row = session.scalar(select(ScenarioDef).where(ScenarioDef.name == name))
        if row is not None:
            resolved.append(str(write_scenario_file(data_dir, name, row.data)))
        elif name in builtins:
            resolved.append(name)
        else:
            raise DefinitionError(
                f"{field}.scenarios.{i}",
                f"{name!r} is neither a stored nor a built-in scenario "
                f"(built-ins: {sorted(builtins)}); file paths are not accepted here",
            )
    out["scenarios"] = resolved
    return out


def matrix_size(data: Mapping[str, Any]) -> int:
    def n(key: str, default: int = 1) -> int:
        v = data.get(key)
        return len(v) if isinstance(v, list) and v else default

    sweep = data.get("sweep") or {}
    points = math.prod(len(v) for v in sweep.values() if isinstance(v, list)) if sweep else 1
    seeds = n("seeds", 0) or int(data.get("repetitions") or 1)
    return n("scenarios") * n("controllers") * max(points, 1) * seeds


def campaign_data(session: Session, name: str, field: str = "campaign") -> dict[str, Any]:
    """A stored campaign definition's data, else a built-in's file data."""
    row = session.scalar(select(CampaignDef).where(CampaignDef.name == name))
    if row is not None:
        return dict(row.data)
    lib = builtin_campaigns()
    if name in lib:
        data = yaml.safe_load(lib[name].read_text(encoding="utf-8"))
        return dict(data)
    raise DefinitionError(
        field, f"campaign {name!r} is neither stored nor built-in (built-ins: {sorted(lib)})"
    )


def validate_campaign(
    session: Session, data_dir: Path, data: Any, limits: Limits, field: str = "definition"
) -> Campaign:
    if not isinstance(data, Mapping):
        raise DefinitionError(field, "expected a mapping (the campaign file's data)")
    size = matrix_size(data)
    if size > limits.max_campaign_runs:
        raise DefinitionError(
            field,
            f"the matrix (scenarios × controllers × sweep × seeds) has {size} runs, over "
            f"the service limit of {limits.max_campaign_runs}",
        )
    resolved = _resolve_scenarios(session, data_dir, data, field)
    try:
        return Campaign.from_data(resolved, source="campaign")
    except CampaignError as e:
        raise DefinitionError(field, str(e)) from None


def plan_campaign(camp: Campaign, limits: Limits, field: str = "definition") -> list[RunPlan]:
    if camp.kind != "matrix":
        raise DefinitionError(
            f"{field}.kind",
            f"{camp.kind!r} campaigns adapt as they go (bisection); run them with "
            "`hil campaign run`, the service queues matrix campaigns only",
        )
    try:
        specs = expand(camp)
    except (CampaignError, ScenarioError) as e:
        raise DefinitionError(field, str(e)) from None
    if len(specs) > limits.max_campaign_runs:
        raise DefinitionError(
            field, f"{len(specs)} runs, over the service limit of {limits.max_campaign_runs}"
        )
    plans = []
    for s in specs:
        check_scenario_limits(s.scenario, limits, f"{field}.scenarios[{s.scenario.name}]")
        plans.append(
            RunPlan(
                case=s.run_id,
                scenario_name=s.scenario.name,
                controller=s.controller,
                seed=s.seed,
                params=dict(s.params),
                scenario=s.scenario.to_data(),
            )
        )
    return plans


def campaign_summary(camp: Campaign) -> dict[str, Any]:
    return {
        "description": camp.description,
        "kind": camp.kind,
        "scenarios": list(camp.scenarios),
        "controllers": [c.name for c in camp.controllers] if camp.controllers else None,
        "backend": camp.backend,
        "mode": camp.mode,
        "runs": matrix_size(camp.model_dump()),
    }
