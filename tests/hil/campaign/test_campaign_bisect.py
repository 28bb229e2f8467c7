"""Bisection on pure functions with known thresholds (the search algorithm itself)."""

import pytest

from hil.campaign import Probe, bisect_envelope


def threshold(t: float):
    calls: list[float] = []

    def probe(v: float) -> Probe:
        calls.append(v)
        return Probe(value=v, survived=v <= t)

    return probe, calls


@pytest.mark.parametrize("t", [0.3, 7.77, 19.99, 0.001])
def test_finds_threshold_within_tolerance(t):
    probe, calls = threshold(t)
    r = bisect_envelope(probe, 0.0, 20.0, 0.05, 30)
    assert r.status == "bracketed"
    assert r.survived_max <= t < r.failed_min
    assert r.failed_min - r.survived_max <= 0.05
    assert r.runs == len(calls) <= 30
    assert calls[:2] == [0.0, 20.0]  # bracket ends verified first


def test_budget_is_respected_and_reported():
    probe, calls = threshold(3.3)
    r = bisect_envelope(probe, 0.0, 100.0, 1e-6, 6)
    assert len(calls) <= 6 and r.runs == len(calls)
    assert r.survived_max <= 3.3 < r.failed_min
    assert "budget" in r.note


def test_bracket_ends():
    r = bisect_envelope(threshold(-1.0)[0], 0.0, 10.0, 0.1, 10)
    assert r.status == "fails_at_low" and r.runs == 1
    r = bisect_envelope(threshold(50.0)[0], 0.0, 10.0, 0.1, 10)
    assert r.status == "survives_at_high" and r.survived_max == 10.0


def test_non_monotone_is_detected():
    # Survives at 0 and in [4, 6], fails elsewhere: bisection lands in [4, 6], the
    # check point below it fails.
    def probe(v: float) -> Probe:
        return Probe(value=v, survived=v == 0.0 or 4.0 <= v <= 6.0)

    r = bisect_envelope(probe, 0.0, 10.0, 0.1, 20)
    assert r.status == "non_monotone", r
    assert "below a surviving" in r.note


def test_error_stops_the_search():
    def probe(v: float) -> Probe:
        return Probe(value=v, survived=None if v > 4 else True)

    r = bisect_envelope(probe, 0.0, 10.0, 0.1, 20)
    assert r.status == "error"


@pytest.mark.parametrize(("lo", "hi", "tol", "n"), [(1, 1, 0.1, 5), (0, 1, 0, 5), (0, 1, 0.1, 1)])
def test_bad_arguments(lo, hi, tol, n):
    with pytest.raises(ValueError):
        bisect_envelope(threshold(0.5)[0], lo, hi, tol, n)


def test_no_probe_is_held_back_while_nothing_above_low_survived():
    # Threshold below the first midpoints: every bisection probe fails, so there is no
    # check point to hold a probe for; the whole budget narrows the bracket.
    probe, calls = threshold(2.0)
    r = bisect_envelope(probe, 0.0, 60.0, 0.5, 4)
    assert calls == [0.0, 60.0, 30.0, 15.0]
    assert r.runs == 4 and r.status == "bracketed"
    assert (r.survived_max, r.failed_min) == (0.0, 15.0)
