import math

import numpy as np
import pytest

from plant_emulator import BatchPlant, Plant, PlantParams, SensorProfile, events
from plant_emulator.sensors import gyro_from_raw, incl_from_raw

DEG = math.pi / 180


def run_readings(plant, n, duty=0.0, drive=0.0):
    out = []
    for _ in range(n):
        r = plant.sensor_readings()
        s = plant.state
        out.append((r.incl_raw, r.gyro_raw, r.enc_raw, s.theta, s.theta_dot, s.x))
        plant.step(duty, drive)
    return np.array(out)


def test_ideal_quantisation_is_exact():
    plant = Plant(sensors="ideal")
    plant.reset(theta0=math.radians(1.5))
    a = run_readings(plant, 400, drive=0.3)
    assert np.all(a[:, 0] == [round(math.degrees(t) * 16384 / 90) for t in a[:, 3]])
    assert np.all(a[:, 1] == [round(math.degrees(w) * 131) for w in a[:, 4]])
    assert np.all(a[:, 2] == [round(x / (2 * math.pi * 0.2032) * 2048) for x in a[:, 5]])
    assert a[-1, 2] > 10  # the encoder did count
    # The firmware's conversions invert them to within one LSB.
    assert np.all(np.abs(incl_from_raw(a[:, 0]) - a[:, 3]) <= math.radians(90 / 16384) / 2)
    assert np.all(np.abs(gyro_from_raw(a[:, 1]) - a[:, 4]) <= math.radians(1 / 131) / 2)


def test_saturation_at_full_scale(still_params):
    evs = [
        events.SensorOffset(start=0.0, sensor="incl", offset=math.radians(120), duration=0.003),
        events.SensorOffset(start=0.003, sensor="incl", offset=math.radians(-120)),
        events.StateJump(start=0.0, d_theta_dot=math.radians(300)),
        events.StateJump(start=0.003, d_theta_dot=math.radians(-600)),
    ]
    plant = Plant(params=still_params, events=evs)
    a = run_readings(plant, 4)
    assert list(a[:, 0]) == [16384, 16384, -16384, -16384]
    assert list(a[:, 1]) == [32767, 32767, -32768, -32768]


def test_encoder_wraps_like_int32():
    plant = Plant()
    counts_per_m = 2048 / (2 * math.pi * 0.2032)
    plant.reset(x0=(2**31 + 5) / counts_per_m)
    assert plant.sensor_readings().enc_raw == -(2**31) + 5


def stats_batch(profile, n=200, ticks=2000, seed0=0, params=None):
    b = BatchPlant(n, params=params, sensors=profile, seeds=range(seed0, seed0 + n))
    incl, gyro = np.empty((ticks, n)), np.empty((ticks, n))
    for k in range(ticks):
        r = b.sensor_readings()
        incl[k], gyro[k] = incl_from_raw(r.incl_raw), gyro_from_raw(r.gyro_raw)
        b.step(np.zeros(n))
    return incl, gyro


def test_white_noise_std_and_bias():
    prof = SensorProfile(
        incl_noise_std=0.2 * DEG, incl_bias=0.5 * DEG, gyro_noise_std=0.3 * DEG, gyro_bias=-1 * DEG
    )
    incl, gyro = stats_batch(prof, n=20, ticks=2000)  # the robot rests exactly upright
    assert incl.std() == pytest.approx(0.2 * DEG, rel=0.03)
    assert gyro.std() == pytest.approx(0.3 * DEG, rel=0.03)
    assert incl.mean() == pytest.approx(0.5 * DEG, abs=4 * 0.2 * DEG / math.sqrt(incl.size))
    assert gyro.mean() == pytest.approx(-1 * DEG, abs=4 * 0.3 * DEG / math.sqrt(gyro.size))
    # White: successive samples uncorrelated.
    d = incl - incl.mean()
    assert abs(np.mean(d[1:] * d[:-1]) / d.var()) < 0.03


def test_gyro_bias_random_walk_grows_like_sqrt_time():
    sigma = 2.0 * DEG  # rad/s/√s
    _, gyro = stats_batch(SensorProfile(gyro_bias_rw=sigma), n=400, ticks=1400)
    dt = PlantParams().dt
    for k in (700, 1399):
        assert gyro[k].var() == pytest.approx(sigma**2 * k * dt, rel=0.25)
    assert abs(gyro[1399].mean()) < 4 * sigma * math.sqrt(1399 * dt / 400)


@pytest.mark.parametrize("which", ["incl", "gyro"])
def test_first_order_lag_time_constant(still_params, which):
    tau = 0.1
    prof = SensorProfile(**{f"{which}_tau": tau})
    jump = {"incl": {"d_theta": 0.2}, "gyro": {"d_theta_dot": 0.05}}[which]
    plant = Plant(params=still_params, sensors=prof, events=[events.StateJump(start=0.3, **jump)])
    a = run_readings(plant, 600)
    col = 0 if which == "incl" else 1
    k0 = 200
    assert np.all(a[:k0, col] == 0) and a[k0, col] > 0
    target = a[-1, 3 + col] * (16384 / 90 if which == "incl" else 131) / DEG
    # Crossing of 1 − 1/e after the step: τ to within one tick.
    k63 = k0 + int(np.argmax(a[k0:, col] >= (1 - math.exp(-1)) * target))
    assert (k63 - k0 + 1) * still_params.dt == pytest.approx(tau, abs=still_params.dt)
    # The response is the exact discrete lag: y_j = y∞ (1 − e^{−(j+1)dt/τ}).
    j = np.arange(100)
    expect = target * (1 - np.exp(-(j + 1) * still_params.dt / tau))
    assert np.all(np.abs(a[k0 : k0 + 100, col] - expect) <= 0.5 + 1e-6 * target)


def test_rig_like_profile_is_noisy_biased_and_slow():
    s = SensorProfile.named("rig-like")
    assert s.incl_noise_std > 0 and s.incl_tau > 0.01 and s.gyro_bias_rw > 0
    assert SensorProfile.named("ideal") == SensorProfile(name="ideal")
