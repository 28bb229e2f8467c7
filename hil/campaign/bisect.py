"""Envelope search: the largest value a controller survives, by bisection.

Bisection assumes survival is monotone in the parameter (survives below a threshold,
fails above). Both bracket ends are run first, so a controller that fails even at
`low` or survives even at `high` is reported as such rather than bisected; and after
the bracket closes, one check point below the found value is run (when the budget
allows), so a failure there is reported as non-monotone instead of trusted.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

from pydantic import BaseModel, ConfigDict

Status = Literal["bracketed", "fails_at_low", "survives_at_high", "non_monotone", "error"]


class Probe(BaseModel):
    model_config = ConfigDict(frozen=True)

    value: float
    survived: bool | None  # None: the run errored
    run_id: str | None = None


class EnvelopeResult(BaseModel):
    model_config = ConfigDict(frozen=True)

    status: Status
    survived_max: float | None  # largest value seen surviving below the first failure
    failed_min: float | None  # smallest failing value above it
    tolerance: float
    runs: int
    probes: list[Probe]
    note: str = ""

    @property
    def width(self) -> float | None:
        if self.survived_max is None or self.failed_min is None:
            return None
        return self.failed_min - self.survived_max


ProbeFn = Callable[[float], Probe]


def bisect_envelope(
    probe: ProbeFn, low: float, high: float, tolerance: float, max_runs: int
) -> EnvelopeResult:
    """Search [low, high] for the survive/fail threshold within `tolerance`.

    `probe(value)` runs one scenario and says whether it survived. At most `max_runs`
    probes; the result says why it stopped.
    """
    if not low < high:
        raise ValueError(f"low={low} must be below high={high}")
    if tolerance <= 0:
        raise ValueError(f"tolerance={tolerance} must be positive")
    if max_runs < 2:
        raise ValueError(f"max_runs={max_runs} must allow both bracket ends")
    probes: list[Probe] = []

    def run(v: float) -> Probe:
        p = probe(v)
        probes.append(p)
        return p

    def result(status: Status, lo: float | None, hi: float | None, note: str) -> EnvelopeResult:
        return EnvelopeResult(
            status=status,
            survived_max=lo,
            failed_min=hi,
            tolerance=tolerance,
            runs=len(probes),
            probes=list(probes),
            note=note,
        )

    p_lo = run(low)
    if p_lo.survived is None:
        return result("error", None, None, f"run at low={low:g} errored")
    if not p_lo.survived:
        return result("fails_at_low", None, low, f"fails already at low={low:g}")
    p_hi = run(high)
    if p_hi.survived is None:
        return result("error", low, None, f"run at high={high:g} errored")
    if p_hi.survived:
        return result("survives_at_high", high, None, f"survives even at high={high:g}")
    lo, hi = low, high
    # Leave one probe for the monotonicity check when the budget allows it; until
    # something above `low` survives there is no point to check, so none is held back.
    budget = max_runs - 1 if max_runs >= 4 else max_runs
    while hi - lo > tolerance and len(probes) < (budget if lo > low else max_runs):
        mid = 0.5 * (lo + hi)
        p = run(mid)
        if p.survived is None:
            return result("error", lo, hi, f"run at {mid:g} errored")
        if p.survived:
            lo = mid
        else:
            hi = mid
    note = "" if hi - lo <= tolerance else f"run budget ({max_runs}) spent before tolerance"
    if len(probes) < max_runs and lo > low:
        check = 0.5 * (low + lo)
        p = run(check)
        if p.survived is None:
            return result("error", lo, hi, f"check run at {check:g} errored")
        if not p.survived:
            return result("non_monotone", lo, hi, f"fails at {check:g} below a surviving {lo:g}")
    return result("bracketed", lo, hi, note)
