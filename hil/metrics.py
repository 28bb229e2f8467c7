"""Run metrics: plain functions of arrays and traces (definitions in `docs/metrics.md`).

Everything here is a pure function of data. `compute_metrics(trace)` returns one flat
dict with stable names; the unit of every name lives in `METRIC_UNITS` (one place), and
names carry their unit as a suffix so a reader never has to guess.

Conventions shared by every function:
- times are plant time since the trace's first tick (`t - t[0]`), in seconds;
- a metric that cannot be defined for this run (never settled, robot fell before
  recovering, column never measured) is `None`, never a made-up number;
- NaN samples are "not measured": they are skipped by averages and percentiles and count
  as *outside* any band (an unknown lean is not a settled lean).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hil.trace import SAT_CURRENT, SAT_DRIVE, SAT_DUTY, SAT_FLYWHEEL_SPEED

if TYPE_CHECKING:
    from hil.trace import Trace

MetricValue = float | int | bool | None
Metrics = dict[str, MetricValue]

RAD2DEG = 180.0 / math.pi
PAPER_RMSE_PERIOD_S = 0.005  # paper eq. 60: N = 4000 samples over 20 s
FW_CYCLE_BUDGET = 24_000  # 1.5 ms at 16 MHz

# name -> unit. Names ending in ".<i>" (per-event) take the unit of their stem.
METRIC_UNITS: dict[str, str] = {
    "ticks": "count",
    "duration_s": "s",
    "lean_rmse_deg": "deg",
    "lean_rmse_full_rate_deg": "deg",
    "lean_rmse_samples": "count",
    "lean_max_abs_deg": "deg",
    "lean_rate_max_abs_deg_s": "deg/s",
    "lean_final_abs_deg": "deg",
    "settling_time_s": "s",
    "settling_time_pct_s": "s",
    "overshoot_pct": "%",
    "fell": "bool",
    "fall_time_s": "s",
    "events_count": "count",
    "events_recovered": "count",
    "recovery_time_s": "s",
    "recovery_time_max_s": "s",
    "position_error_final_m": "m",
    "position_error_rms_hold_m": "m",
    "position_reach_time_s": "s",
    "effort_rms": "duty",
    "effort_peak": "duty",
    "effort_saturated_fraction": "fraction",
    "current_limited_fraction": "fraction",
    "drive_effort_rms": "duty",
    "drive_saturated_fraction": "fraction",
    "flywheel_speed_peak_rad_s": "rad/s",
    "flywheel_speed_saturated_fraction": "fraction",
    "host_lateness_p50_s": "s",
    "host_lateness_p99_s": "s",
    "host_lateness_p999_s": "s",
    "host_lateness_max_s": "s",
    "rtt_p50_s": "s",
    "rtt_p99_s": "s",
    "rtt_p999_s": "s",
    "rtt_max_s": "s",
    "fw_cycles_max": "cycles",
    "fw_cycles_median": "cycles",
    "fw_cycles_budget_fraction": "fraction",
    "deadline_misses": "count",
    "bad_frames": "count",
}


def metric_unit(name: str) -> str | None:
    """Unit of a metric name (per-event names `stem.<i>` use their stem's unit)."""
    if name in METRIC_UNITS:
        return METRIC_UNITS[name]
    stem, _, idx = name.rpartition(".")
    if stem in METRIC_UNITS and idx.isdigit():
        return METRIC_UNITS[stem]
    return None


class MetricSettings(BaseModel):
    """Thresholds the metrics need (SI). A scenario converts its degrees at the edge."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    settle_band_rad: float = Field(default=math.radians(0.5), gt=0)
    settle_percent: float = Field(default=2.0, gt=0, lt=100)
    recovery_band_rad: float | None = Field(default=None, gt=0)  # None: settle_band_rad
    position_tolerance_m: float = Field(default=0.02, gt=0)
    hold_from_s: float | None = Field(default=None, ge=0)  # None: the reach time
    rmse_period_s: float = Field(default=PAPER_RMSE_PERIOD_S, gt=0)


# -- building blocks ----------------------------------------------------------------------


def _f(x: float | np.floating | np.integer) -> float:
    return float(x)


def settled_index(outside: np.ndarray) -> int | None:
    """First index after the last `True` of `outside` (0 if never outside).

    None when the last sample is outside: the signal had not settled by the end.
    """
    n = outside.shape[0]
    if n == 0:
        return None
    idx = np.flatnonzero(outside)
    if idx.size == 0:
        return 0
    last = int(idx[-1])
    return None if last == n - 1 else last + 1


def settling_time_band(t: np.ndarray, e: np.ndarray, band: float) -> float | None:
    """Time from `t[0]` until |e| enters the band [-band, band] for good.

    The sample after the last one with |e| > band (or NaN), as python-control's
    `step_info` does with its relative threshold. None if still outside at the end.
    """
    outside = ~(np.abs(e) <= band)  # NaN compares False -> outside
    i = settled_index(outside)
    return None if i is None else _f(t[i] - t[0])


def settling_time_percent(t: np.ndarray, e: np.ndarray, percent: float = 2.0) -> float | None:
    """Settling time with a band of `percent` % of the initial error |e[0]|.

    python-control's `step_info` uses |y/y_final - 1| >= threshold; for a regulator
    whose error goes to zero the same idea is |e| >= threshold·|e[0]|. Undefined (None)
    when e[0] is 0 or NaN.
    """
    if e.shape[0] == 0 or not np.isfinite(e[0]) or e[0] == 0:
        return None
    outside = ~(np.abs(e) < percent / 100.0 * abs(float(e[0])))
    i = settled_index(outside)
    return None if i is None else _f(t[i] - t[0])


def overshoot_percent(e: np.ndarray) -> float | None:
    """How far the error swings past zero, in % of the initial error |e[0]|.

    0 for a monotonic approach; None when e[0] is 0 or NaN (no direction to overshoot).
    """
    if e.shape[0] == 0 or not np.isfinite(e[0]) or e[0] == 0:
        return None
    past = -math.copysign(1.0, float(e[0])) * e
    peak = np.nanmax(past) if np.any(np.isfinite(past)) else 0.0
    return _f(max(0.0, float(peak)) / abs(float(e[0])) * 100.0)


def rms(x: np.ndarray) -> float | None:
    """Root mean square over the finite samples; None if there are none."""
    x = x[np.isfinite(x)]
    if x.size == 0:
        return None
    return _f(np.sqrt(np.mean(np.square(x))))


def nearest_sample_indices(t: np.ndarray, period: float) -> np.ndarray:
    """Indices of the samples nearest to t[0] + k·period, k = 0 .. floor(span/period).

    Ties go to the earlier sample. A 20 s run ticking at 1.5 ms from t = 0 (last tick
    19.9995 s) gives k = 0..3999: the paper's N = 4000.
    """
    n = t.shape[0]
    if n == 0:
        return np.empty(0, dtype=np.int64)
    span = float(t[-1] - t[0])
    # The tiny slack keeps a grid point that lands on the last tick despite rounding.
    k = np.arange(math.floor(span / period + 1e-9) + 1)
    grid = t[0] + k * period
    if n == 1:
        return np.zeros(k.shape[0], dtype=np.int64)
    right = np.clip(np.searchsorted(t, grid, side="left"), 1, n - 1)
    left = right - 1
    pick_right = (t[right] - grid) < (grid - t[left])
    return np.where(pick_right, right, left).astype(np.int64)


def rmse_deg(e_rad: np.ndarray) -> float | None:
    """Paper eq. 60, sqrt(mean(e1²)), converted to degrees."""
    r = rms(e_rad)
    return None if r is None else r * RAD2DEG


def percentiles(x: np.ndarray, qs: tuple[float, ...]) -> list[float | None]:
    """numpy 'linear' percentiles of the finite samples; all None when there are none."""
    x = x[np.isfinite(x)]
    if x.size == 0:
        return [None] * len(qs)
    return [_f(v) for v in np.percentile(x, qs)]


def reach_time(
    t: np.ndarray, x: np.ndarray, target: float, tolerance: float
) -> tuple[float | None, int | None]:
    """(time, index) when |x − target| ≤ tolerance for good; (None, None) if never."""
    i = settled_index(~(np.abs(x - target) <= tolerance))
    return (None, None) if i is None else (_f(t[i] - t[0]), i)


def event_starts(event: np.ndarray) -> dict[int, int]:
    """Event index -> first tick where the `event` column shows it."""
    active = np.flatnonzero(event >= 0)
    uniq, first = np.unique(event[active], return_index=True)
    return {int(k): int(active[i]) for k, i in zip(uniq, first, strict=True)}


def recovery_times(
    t: np.ndarray,
    e: np.ndarray,
    event: np.ndarray,
    band: float,
    fallen: np.ndarray | None = None,
    listed_starts_s: list[float | None] | None = None,
) -> dict[int, float | None]:
    """Per event: time from its start until |e| is back within `band` for good.

    "For good" is judged up to the next event's start (or the end of the trace), so a
    second push does not erase the first recovery. None when the window ends outside the
    band or the robot fell inside it. An event listed in meta but never seen in the
    `event` column uses its listed `t_start` (plant time).
    """
    starts = event_starts(event)
    if listed_starts_s:
        for k, ts in enumerate(listed_starts_s):
            if k not in starts and ts is not None and t.shape[0]:
                i = int(np.searchsorted(t, ts, side="left"))
                if i < t.shape[0]:
                    starts[k] = i
    ordered = sorted(starts.items(), key=lambda kv: kv[1])
    out: dict[int, float | None] = {}
    for j, (k, i0) in enumerate(ordered):
        i1 = ordered[j + 1][1] if j + 1 < len(ordered) else t.shape[0]
        if fallen is not None and np.any(fallen[i0:i1] != 0):
            out[k] = None
            continue
        i = settled_index(~(np.abs(e[i0:i1]) <= band))
        out[k] = None if i is None else _f(t[i0 + i] - t[i0])
    return out


# -- the whole set ------------------------------------------------------------------------


def compute_metrics(trace: Trace, settings: MetricSettings | None = None) -> Metrics:
    """Every metric of `docs/metrics.md` for one trace (empty and partial traces too)."""
    s = settings or MetricSettings()
    m: Metrics = {}
    n = len(trace)
    t = trace["t"]
    m["ticks"] = n
    m["duration_s"] = _f(t[-1] - t[0]) if n else 0.0

    e = trace["theta"] - trace["theta_ref"]
    fallen = trace["fallen"]
    fell_idx = np.flatnonzero(fallen != 0)
    fell = bool(fell_idx.size)
    m["fell"] = fell if n else None
    m["fall_time_s"] = _f(t[fell_idx[0]] - t[0]) if fell else None

    # Lean: computed over the whole trace, fallen part included, so that a fallen robot
    # can never look accurate; time-to-settle style metrics are None once it fell.
    idx5 = nearest_sample_indices(t, s.rmse_period_s)
    m["lean_rmse_deg"] = rmse_deg(e[idx5])
    m["lean_rmse_full_rate_deg"] = rmse_deg(e)
    m["lean_rmse_samples"] = int(np.count_nonzero(np.isfinite(e[idx5])))
    abs_e = np.abs(e)
    m["lean_max_abs_deg"] = _f(np.nanmax(abs_e)) * RAD2DEG if np.any(np.isfinite(e)) else None
    thd = trace["theta_dot"]
    m["lean_rate_max_abs_deg_s"] = (
        _f(np.nanmax(np.abs(thd))) * RAD2DEG if np.any(np.isfinite(thd)) else None
    )
    m["lean_final_abs_deg"] = _f(abs_e[-1]) * RAD2DEG if n and np.isfinite(e[-1]) else None
    if fell:
        m["settling_time_s"] = None
        m["settling_time_pct_s"] = None
    else:
        m["settling_time_s"] = settling_time_band(t, e, s.settle_band_rad)
        m["settling_time_pct_s"] = settling_time_percent(t, e, s.settle_percent)
    m["overshoot_pct"] = overshoot_percent(e)

    listed = trace.events
    listed_starts = [ev.get("t_start") if isinstance(ev, dict) else None for ev in listed]
    rec = recovery_times(
        t, e, trace["event"], s.recovery_band_rad or s.settle_band_rad, fallen, listed_starts
    )
    m["events_count"] = max(len(rec), len(listed))
    m["events_recovered"] = sum(1 for v in rec.values() if v is not None)
    for k in range(m["events_count"]):
        m[f"recovery_time_s.{k}"] = rec.get(k)
    vals = [rec.get(k) for k in range(m["events_count"])]
    m["recovery_time_max_s"] = (
        max(v for v in vals if v is not None) if vals and all(v is not None for v in vals) else None
    )

    x, x_ref = trace["x"], trace["x_ref"]
    if n and np.isfinite(x[-1]) and np.isfinite(x_ref[-1]):
        target = float(x_ref[-1])
        m["position_error_final_m"] = _f(abs(x[-1] - target))
        reach_s, reach_i = reach_time(t, x, target, s.position_tolerance_m)
        m["position_reach_time_s"] = None if fell else reach_s
        if s.hold_from_s is not None:
            hold_i: int | None = int(np.searchsorted(t - t[0], s.hold_from_s, side="left"))
            hold_i = hold_i if hold_i < n else None
        else:
            hold_i = reach_i
        m["position_error_rms_hold_m"] = None if hold_i is None else rms(x[hold_i:] - target)
    else:
        m["position_error_final_m"] = None
        m["position_reach_time_s"] = None
        m["position_error_rms_hold_m"] = None

    sat = trace["sat"]
    d = trace["duty_lean"]
    m["effort_rms"] = rms(d)
    m["effort_peak"] = _f(np.nanmax(np.abs(d))) if np.any(np.isfinite(d)) else None
    m["effort_saturated_fraction"] = _f(np.mean((sat & SAT_DUTY) != 0)) if n else None
    m["current_limited_fraction"] = _f(np.mean((sat & SAT_CURRENT) != 0)) if n else None
    m["drive_effort_rms"] = rms(trace["duty_drive"])
    m["drive_saturated_fraction"] = _f(np.mean((sat & SAT_DRIVE) != 0)) if n else None
    pd = trace["phi_dot"]
    m["flywheel_speed_peak_rad_s"] = _f(np.nanmax(np.abs(pd))) if np.any(np.isfinite(pd)) else None
    m["flywheel_speed_saturated_fraction"] = (
        _f(np.mean((sat & SAT_FLYWHEEL_SPEED) != 0)) if n else None
    )

    qs = (50.0, 99.0, 99.9, 100.0)
    for prefix, col in (("host_lateness", "lateness"), ("rtt", "rtt")):
        p50, p99, p999, pmax = percentiles(trace[col], qs)
        m[f"{prefix}_p50_s"] = p50
        m[f"{prefix}_p99_s"] = p99
        m[f"{prefix}_p999_s"] = p999
        m[f"{prefix}_max_s"] = pmax
    cyc = trace["fw_cycles"]
    cyc = cyc[cyc >= 0]  # -1: the firmware did not report this tick
    m["fw_cycles_max"] = int(cyc.max()) if cyc.size else None
    m["fw_cycles_median"] = _f(np.median(cyc)) if cyc.size else None
    m["fw_cycles_budget_fraction"] = int(cyc.max()) / FW_CYCLE_BUDGET if cyc.size else None
    m["deadline_misses"] = int(np.count_nonzero(trace["deadline_miss"]))
    m["bad_frames"] = int(trace["bad_frames"][-1]) if n else 0
    return m
