from __future__ import annotations

import math

import numpy as np
import pytest

from hil.metrics import (
    METRIC_UNITS,
    MetricSettings,
    compute_metrics,
    metric_unit,
    nearest_sample_indices,
    overshoot_percent,
    percentiles,
    reach_time,
    recovery_times,
    settling_time_band,
    settling_time_percent,
)
from hil.trace import SAT_DUTY, SAT_FLYWHEEL_SPEED, Trace, TraceBuilder

DT = 0.0015


def _t(duration: float) -> np.ndarray:
    return np.arange(round(duration / DT)) * DT


def _trace(**cols: np.ndarray) -> Trace:
    n = len(cols["t"])
    b = TraceBuilder(capacity=max(n, 1))
    names = list(cols)
    for i in range(n):
        b.append(**{k: cols[k][i].item() for k in names})
    return b.build()


def test_band_settling_of_first_order_decay() -> None:
    tau, e0, band = 0.3, math.radians(1.5), math.radians(0.5)
    t = _t(5.0)
    e = e0 * np.exp(-t / tau)
    want = tau * math.log(e0 / band)
    got = settling_time_band(t, e, band)
    assert got is not None
    assert want <= got < want + DT  # first sample inside, at most one tick after


def test_percent_settling_of_first_order_decay() -> None:
    tau, e0 = 0.2, 0.03
    t = _t(3.0)
    e = e0 * np.exp(-t / tau)
    want = tau * math.log(100 / 2.0)
    got = settling_time_percent(t, e, 2.0)
    assert got is not None and want <= got < want + DT
    assert settling_time_percent(t, np.zeros_like(t)) is None  # no initial error to scale


def test_settling_none_when_not_settled_and_nan_counts_outside() -> None:
    t = _t(1.0)
    assert settling_time_band(t, np.full_like(t, 0.1), 0.01) is None
    e = np.zeros_like(t)
    e[400] = np.nan
    got = settling_time_band(t, e, 0.01)
    assert got == pytest.approx(t[401])
    e[-1] = np.nan
    assert settling_time_band(t, e, 0.01) is None


def test_overshoot_of_damped_second_order() -> None:
    zeta, wn, e0 = 0.3, 12.0, math.radians(1.5)
    t = _t(4.0)
    wd = wn * math.sqrt(1 - zeta**2)
    # Initial-condition response with zero rate: 1 - unit step response, scaled by e0.
    e = (
        e0
        * np.exp(-zeta * wn * t)
        * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    )
    want = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    got = overshoot_percent(e)
    assert got == pytest.approx(want, rel=1e-3)
    assert overshoot_percent(-e) == pytest.approx(want, rel=1e-3)  # sign of the lean is free
    assert overshoot_percent(e0 * np.exp(-t)) == 0.0


def test_rmse_of_sinusoid_both_rates() -> None:
    amp_deg, f = 0.4, 1.0
    t = _t(20.0)  # whole periods: mean of sin² is exactly 1/2 on the grid
    theta = np.radians(amp_deg) * np.sin(2 * np.pi * f * t)
    m = compute_metrics(_trace(t=t, theta=theta))
    want = amp_deg / math.sqrt(2)
    assert m["lean_rmse_deg"] == pytest.approx(want, rel=2e-3)
    assert m["lean_rmse_full_rate_deg"] == pytest.approx(want, rel=2e-3)
    assert m["lean_rmse_samples"] == 4000  # the paper's N over 20 s at 5 ms
    assert m["lean_max_abs_deg"] == pytest.approx(amp_deg, rel=1e-4)


def test_rmse_subtracts_the_setpoint() -> None:
    t = _t(1.0)
    ref = np.full_like(t, math.radians(2.0))
    m = compute_metrics(_trace(t=t, theta=ref + math.radians(0.1), theta_ref=ref))
    assert m["lean_rmse_deg"] == pytest.approx(0.1)


def test_nearest_sample_grid() -> None:
    t = _t(20.0)
    idx = nearest_sample_indices(t, 0.005)
    assert idx.shape == (4000,)
    k = np.arange(4000)
    assert np.all(np.abs(t[idx] - k * 0.005) <= DT / 2 + 1e-12)
    assert nearest_sample_indices(np.array([0.0]), 0.005).tolist() == [0]


def test_recovery_after_events() -> None:
    t = _t(10.0)
    band = math.radians(0.5)
    e = np.zeros_like(t)
    event = np.full(t.shape, -1, dtype=np.int64)
    tau, kick = 0.25, math.radians(2.0)
    for k, (ts, dur) in enumerate(((2.0, 0.1), (6.0, 0.1))):
        i0 = round(ts / DT)
        event[i0 : i0 + round(dur / DT)] = k
        # Lean jumps at the push, then decays back: recovery = tau·ln(kick/band).
        e[i0:] += kick * np.exp(-(t[i0:] - t[i0]) / tau)
    want = tau * math.log(kick / band)
    rec = recovery_times(t, e, event, band)
    assert set(rec) == {0, 1}
    for k in (0, 1):
        assert rec[k] is not None and want <= rec[k] < want + DT
    m = compute_metrics(_trace(t=t, theta=e, event=event))
    assert m["events_count"] == 2 and m["events_recovered"] == 2
    assert m["recovery_time_s.0"] == rec[0] and m["recovery_time_max_s"] == max(rec.values())


def test_recovery_none_when_fallen_or_still_out() -> None:
    t = _t(2.0)
    event = np.where((t >= 0.5) & (t < 0.6), 0, -1)
    e = np.where(t >= 0.5, 0.5, 0.0)
    assert recovery_times(t, e, event, 0.01) == {0: None}
    fallen = (t > 1.0).astype(np.int64)
    assert recovery_times(t, np.zeros_like(t), event, 0.01, fallen) == {0: None}


def test_position_ramp_reach_time_and_hold() -> None:
    v, target, tol = 0.2, 1.0, 0.02
    t = _t(10.0)
    x = np.minimum(v * t, target)
    want = (target - tol) / v
    got, _ = reach_time(t, x, target, tol)
    assert got is not None and want <= got < want + DT
    m = compute_metrics(
        _trace(t=t, x=x, x_ref=np.full_like(t, target), theta=np.zeros_like(t)),
        MetricSettings(position_tolerance_m=tol),
    )
    assert m["position_reach_time_s"] == got
    assert m["position_error_final_m"] == 0.0
    assert m["position_error_rms_hold_m"] is not None and m["position_error_rms_hold_m"] < tol
    m = compute_metrics(
        _trace(t=t, x=x, x_ref=np.full_like(t, target), theta=np.zeros_like(t)),
        MetricSettings(hold_from_s=4.0),
    )
    # Hold window forced to start at 4 s: the last second of the ramp (0.2 m → 0 m short)
    # now counts.
    hold = t >= 4.0 - 1e-12
    assert m["position_error_rms_hold_m"] == pytest.approx(
        math.sqrt(np.mean((x[hold] - target) ** 2))
    )


def test_timing_percentiles_of_known_column() -> None:
    rng = np.random.default_rng(1234)
    values = np.arange(1001) * 1e-6  # 0..1000 µs: linear percentiles are exact grid points
    lateness = np.concatenate([values, np.full(200, np.nan)])
    rng.shuffle(lateness)
    t = np.arange(lateness.size) * DT
    m = compute_metrics(_trace(t=t, lateness=lateness, theta=np.zeros_like(t)))
    assert m["host_lateness_p50_s"] == pytest.approx(500e-6)
    assert m["host_lateness_p99_s"] == pytest.approx(990e-6)
    assert m["host_lateness_p999_s"] == pytest.approx(999e-6)
    assert m["host_lateness_max_s"] == pytest.approx(1000e-6)
    assert m["rtt_p99_s"] is None  # all NaN: not measured
    assert percentiles(np.full(5, np.nan), (50.0,)) == [None]


def test_effort_flywheel_firmware_and_link() -> None:
    t = _t(1.0)
    n = t.size
    duty = np.where(np.arange(n) < n // 4, 1.0, 0.0)
    sat = np.where(np.arange(n) < n // 4, SAT_DUTY, 0) | np.where(
        np.arange(n) % 10 == 0, SAT_FLYWHEEL_SPEED, 0
    )
    phi = np.linspace(-300.0, 200.0, n)
    cycles = np.where(np.arange(n) % 2 == 0, 5000, -1)
    cycles[3] = 9000
    miss = np.zeros(n, dtype=np.int64)
    miss[[5, 50]] = 1
    bad = np.where(np.arange(n) > 100, 3, 0)
    m = compute_metrics(
        _trace(
            t=t,
            theta=np.zeros(n),
            duty_lean=duty,
            sat=sat,
            phi_dot=phi,
            fw_cycles=cycles,
            deadline_miss=miss,
            bad_frames=bad,
        )
    )
    assert m["effort_rms"] == pytest.approx(math.sqrt((n // 4) / n))
    assert m["effort_peak"] == 1.0
    assert m["effort_saturated_fraction"] == pytest.approx((n // 4) / n)
    assert m["flywheel_speed_peak_rad_s"] == 300.0
    assert m["flywheel_speed_saturated_fraction"] == pytest.approx(np.mean(np.arange(n) % 10 == 0))
    assert m["fw_cycles_max"] == 9000 and m["fw_cycles_median"] == 5000.0
    assert m["deadline_misses"] == 2 and m["bad_frames"] == 3


def test_fallen_robot() -> None:
    t = _t(2.0)
    theta = np.where(t < 1.0, 0.05 * t, 1.2)
    fallen = (t >= 1.0).astype(np.int64)
    m = compute_metrics(_trace(t=t, theta=theta, fallen=fallen))
    assert m["fell"] is True
    assert m["fall_time_s"] == pytest.approx(t[np.argmax(t >= 1.0)])
    assert m["settling_time_s"] is None and m["settling_time_pct_s"] is None
    assert m["lean_max_abs_deg"] == pytest.approx(math.degrees(1.2))


def test_empty_and_nan_traces_give_none_not_errors() -> None:
    m = compute_metrics(Trace.empty())
    assert m["ticks"] == 0 and m["fell"] is None and m["lean_rmse_deg"] is None
    t = _t(0.5)
    m = compute_metrics(_trace(t=t))  # theta never filled: NaN
    assert m["lean_rmse_deg"] is None and m["lean_max_abs_deg"] is None
    assert m["settling_time_s"] is None and m["fell"] is False


def test_every_metric_has_a_unit() -> None:
    t = _t(1.0)
    event = np.where((t > 0.2) & (t < 0.3), 0, -1)
    m = compute_metrics(_trace(t=t, theta=np.zeros_like(t), event=event))
    for name in m:
        assert metric_unit(name) is not None, name
    assert metric_unit("recovery_time_s.3") == "s"
    assert metric_unit("nope") is None
    assert set(METRIC_UNITS) >= {k for k in m if "." not in k}
