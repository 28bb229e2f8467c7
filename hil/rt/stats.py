"""Summaries of per-tick timing columns (lateness, round trip), NaN-aware."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# Lateness bins reported next to the percentiles: what a reader asks first is "how
# often was the loop more than X late", not only the tail quantiles.
LATE_BINS_S = (100e-6, 500e-6, 1.5e-3)


def _us(v: float) -> float | None:
    return None if not math.isfinite(v) else round(v * 1e6, 1)


def summarize(values: Any, *, bins: tuple[float, ...] = ()) -> dict[str, Any]:
    """p50/p99/p99.9/max (µs) of the finite entries of `values` (seconds), their count,
    and for each bin b `over_<b µs>us`: how many exceeded b."""
    arr = np.asarray(values, dtype=float)
    finite = arr[np.isfinite(arr)]
    out: dict[str, Any] = {"n": int(finite.size), "missing": int(arr.size - finite.size)}
    if finite.size:
        p50, p99, p999 = np.percentile(finite, [50, 99, 99.9])
        out |= {
            "p50_us": _us(float(p50)),
            "p99_us": _us(float(p99)),
            "p999_us": _us(float(p999)),
            "max_us": _us(float(finite.max())),
        }
    else:
        out |= {"p50_us": None, "p99_us": None, "p999_us": None, "max_us": None}
    for b in bins:
        out[f"over_{round(b * 1e6)}us"] = int(np.count_nonzero(finite > b))
    return out
