"""Deterministic expansion of a campaign into runs (scenario × controller × sweep × seed)."""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, field
from typing import Any

from hil.campaign.model import Campaign, CampaignError
from hil.scenario import Scenario, ScenarioError, apply_overrides, load_scenario

_SAFE = re.compile(r"[^A-Za-z0-9_.=-]+")


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign; `scenario` is fully resolved (overrides, controller, seed)."""

    index: int
    run_id: str
    scenario: Scenario
    controller: str
    seed: int
    params: dict[str, Any] = field(default_factory=dict)  # sweep values of this run


def run_id(scenario: str, controller: str, seed: int, params: dict[str, Any]) -> str:
    parts = [scenario, controller, f"seed={seed}"] + [f"{k}={params[k]}" for k in sorted(params)]
    return "__".join(_SAFE.sub("_", p) for p in parts)


def seeds_for(campaign: Campaign, base_seed: int) -> list[int]:
    """Explicit seeds, or `repetitions` consecutive seeds from the scenario's own."""
    if campaign.seeds is not None:
        return list(campaign.seeds)
    return [base_seed + i for i in range(campaign.repetitions)]


def _resolved(campaign: Campaign, name: str, controller: Any, extra: list[str]) -> Scenario:
    try:
        base = load_scenario(name, campaign.sets_for(name))
    except ScenarioError as e:
        raise CampaignError(f"scenarios: {name}: {e}") from None
    data = base.to_data()
    if controller is not None:
        data["controller"] = controller.block()
    if campaign.criteria is not None:
        data["criteria"] = [
            c.model_dump(mode="json") for c in campaign.criteria.apply(base.criteria)
        ]
    try:
        data = apply_overrides(data, extra)
        return Scenario.from_data(data, source=f"campaign {campaign.name}: {name}")
    except ScenarioError as e:
        raise CampaignError(str(e)) from None


def sweep_points(campaign: Campaign) -> list[dict[str, Any]]:
    """Cartesian product of the sweep, keys in file order, values in list order."""
    keys = list(campaign.sweep)
    return [
        dict(zip(keys, vals, strict=True)) for vals in itertools.product(*campaign.sweep.values())
    ]


def expand(campaign: Campaign) -> list[RunSpec]:
    """Every run of a matrix campaign, in a stable order (the same file → the same list).

    Order: scenario, controller, sweep point, seed. Errors name the scenario and field.
    """
    controllers = campaign.controllers or [None]
    out: list[RunSpec] = []
    for name in campaign.scenarios:
        for choice in controllers:
            for point in sweep_points(campaign):
                sets = [f"{k}={v}" for k, v in point.items()]
                scen = _resolved(campaign, name, choice, sets)
                for seed in seeds_for(campaign, scen.seed):
                    s = scen.with_overrides([f"seed={seed}"]) if seed != scen.seed else scen
                    cname = s.controller.name
                    rid = run_id(s.name, cname, seed, point)
                    out.append(RunSpec(len(out), rid, s, cname, seed, dict(point)))
    ids = [r.run_id for r in out]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise CampaignError(f"scenarios: runs are not distinct (same scenario twice?): {dup}")
    return out


def search_bases(campaign: Campaign) -> list[tuple[str, Scenario, int, dict[str, Any]]]:
    """(label, scenario, seed, sweep point) of every envelope search, in stable order."""
    controllers = campaign.controllers or [None]
    out = []
    for name in campaign.scenarios:
        for choice in controllers:
            for point in sweep_points(campaign):
                sets = [f"{k}={v}" for k, v in point.items()]
                scen = _resolved(campaign, name, choice, sets)
                for seed in seeds_for(campaign, scen.seed):
                    s = scen.with_overrides([f"seed={seed}"]) if seed != scen.seed else scen
                    label = run_id(s.name, s.controller.name, seed, point)
                    out.append((label, s, seed, dict(point)))
    return out
