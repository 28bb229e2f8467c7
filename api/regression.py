"""Baselines: pinned per-cell metric means, and the metric-by-metric comparison."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

from api.models import Run

# Runs that say something about the controller (errors and aborts say nothing).
JUDGED_STATES = ("passed", "failed")


def cell_key(scenario: str, controller: str) -> str:
    return f"{scenario}|{controller}"


def cell_means(runs: Iterable[Run], metrics: Iterable[str]) -> dict[str, dict[str, float | None]]:
    """ "scenario|controller" -> metric -> mean over the judged runs (None if undefined)."""
    wanted = list(metrics)
    acc: dict[str, dict[str, list[float]]] = {}
    for r in runs:
        if r.state not in JUDGED_STATES:
            continue
        cell = acc.setdefault(cell_key(r.scenario_name, r.controller), {m: [] for m in wanted})
        for m in wanted:
            v = (r.metrics or {}).get(m)
            if isinstance(v, bool) or v is None:
                v = float(v) if isinstance(v, bool) else None
            if v is not None and math.isfinite(float(v)):
                cell[m].append(float(v))
    return {
        k: {m: (sum(vs) / len(vs) if vs else None) for m, vs in cell.items()}
        for k, cell in acc.items()
    }


def compare(
    baseline: Mapping[str, Mapping[str, float | None]],
    current: Mapping[str, Mapping[str, float | None]],
    tolerances: Mapping[str, Mapping[str, Any]],
) -> dict[str, Any]:
    """Regressions/improvements beyond max(abs, rel·|baseline|), in the metric's direction."""
    regressions: list[dict[str, Any]] = []
    improvements: list[dict[str, Any]] = []
    missing: list[dict[str, Any]] = []
    within = 0
    for cell in sorted(baseline):
        scenario, _, controller = cell.partition("|")
        for metric, tol in tolerances.items():
            base = baseline[cell].get(metric)
            cur = (current.get(cell) or {}).get(metric)
            entry: dict[str, Any] = {
                "scenario": scenario,
                "controller": controller,
                "metric": metric,
                "baseline": base,
                "current": cur,
            }
            if base is None or cur is None:
                if base is not None:  # it was measured and now is not: worth a line
                    missing.append(entry)
                continue
            allowed = max(float(tol.get("abs", 0.0)), float(tol.get("rel", 0.0)) * abs(base))
            sign = 1.0 if tol.get("direction", "lower_is_better") == "lower_is_better" else -1.0
            worse_by = sign * (cur - base)  # > 0: worse
            entry |= {
                "delta": cur - base,
                "tolerance": allowed,
                "direction": tol.get("direction", "lower_is_better"),
            }
            if worse_by > allowed:
                regressions.append(entry)
            elif -worse_by > allowed:
                improvements.append(entry)
            else:
                within += 1
    return {
        "regressions": regressions,
        "improvements": improvements,
        "missing": missing,
        "within_tolerance": within,
    }
