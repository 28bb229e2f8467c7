"""Timing summaries: percentiles in µs over the finite entries, bin counts."""

from __future__ import annotations

import math

import numpy as np

from hil.rt import summarize


def test_percentiles_ignore_missing_entries() -> None:
    values = np.concatenate([np.arange(1000) * 1e-6, [math.nan] * 7])
    s = summarize(values, bins=(500e-6, 2e-3))
    assert s["n"] == 1000 and s["missing"] == 7
    assert s["p50_us"] == round(float(np.percentile(np.arange(1000), 50)), 1)
    assert s["max_us"] == 999.0
    assert s["p99_us"] <= s["p999_us"] <= s["max_us"]
    assert s["over_500us"] == 499 and s["over_2000us"] == 0


def test_all_missing_gives_none_not_nan() -> None:
    s = summarize([math.nan, math.nan])
    assert s["n"] == 0 and s["missing"] == 2
    assert s["p50_us"] is None and s["max_us"] is None
