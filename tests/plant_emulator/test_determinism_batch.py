import math

import numpy as np
import pytest

from plant_emulator import BatchPlant, Plant, PlantParams, SensorProfile, events
from plant_emulator.demo import DEFAULT_POLES, linearise, place
from plant_emulator.sensors import gyro_from_raw, incl_from_raw

K_GAIN = place(*linearise(PlantParams()), DEFAULT_POLES)


def closed_loop(plant, n):
    """Demo law on the raw readings; returns every state and reading, tick by tick."""
    rows = []
    for _ in range(n):
        r = plant.sensor_readings()
        s = plant.state
        x = np.array([incl_from_raw(r.incl_raw), gyro_from_raw(r.gyro_raw), s.phi_dot])
        duty = float(np.clip(-K_GAIN @ x, -1, 1))
        s = plant.step(duty, 0.2)
        rows.append(
            (r.incl_raw, r.gyro_raw, r.enc_raw, s.theta, s.theta_dot, s.phi_dot, s.x, s.sat)
        )
    return np.array(rows)


def test_same_seed_is_bit_identical_and_seeds_differ():
    runs = []
    for seed in (7, 7, 8):
        p = Plant(sensors="rig-like", seed=seed)
        p.reset(theta0=math.radians(1.5))
        runs.append(closed_loop(p, 1500))
    assert runs[0].tobytes() == runs[1].tobytes()
    assert not np.array_equal(runs[0][:, 0], runs[2][:, 0])
    # Reset restarts the noise streams: the same plant object replays its run.
    p = Plant(sensors="rig-like", seed=7)
    closed_loop(p, 100)
    p.reset(theta0=math.radians(1.5))
    assert closed_loop(p, 1500).tobytes() == runs[0].tobytes()


def test_adding_a_noise_source_does_not_shift_the_others():
    only_incl = SensorProfile(incl_noise_std=0.01)
    both = SensorProfile(incl_noise_std=0.01, gyro_noise_std=0.01, gyro_bias_rw=0.01)
    seqs = []
    for prof in (only_incl, both):
        p = Plant(sensors=prof, seed=3)
        seqs.append([p.sensor_readings().incl_raw for _ in range(50) if p.step(0.0)])
    assert seqs[0] == seqs[1]


def test_batch_matches_scalar_scenario_by_scenario():
    params = [
        PlantParams(),
        PlantParams(motor={"R": 1.2, "pwm_model": "switched"}),
        PlantParams(motor={"L": 1e-3}, drive={"roughness_std": 0.2}),
        PlantParams(body={"m_G": 19.0}, motor={"duty_steps": None}),
    ]
    profiles = ["rig-like", "ideal", "rig-like", SensorProfile(incl_tau=0.05)]
    evs = [
        [events.LateralPush(start=0.5, magnitude=2.0, duration=0.0731)],
        [],
        [
            events.StateJump(start=0.2, d_theta=0.01),
            events.SensorDropout(start=0.4, sensor="gyro", duration=0.01, value=5),
            events.SensorStuck(start=0.6, sensor="incl", duration=0.02),
        ],
        [
            events.ParameterDrift(start=0.1, final_factor=0.7, time_constant=1.0),
            events.InputDisturbance(start=0.3, value=0.4, duration=0.05),
            events.RoadRoughness(start=0.2, std=0.3),
        ],
    ]
    seeds = [11, 12, 13, 14]
    n_ticks = 800
    scalar = []
    for j in range(4):
        p = Plant(params[j], profiles[j], seeds[j], events=evs[j])
        p.reset(theta0=math.radians(1.0 + j * 0.2))
        scalar.append(closed_loop(p, n_ticks))
    b = BatchPlant(4, params, profiles, seeds, events=evs)
    b.reset(theta0=np.radians(1.0 + np.arange(4) * 0.2))
    rows = []
    for _ in range(n_ticks):
        r = b.sensor_readings()
        phd = b.state.phi_dot
        x = np.stack([incl_from_raw(r.incl_raw), gyro_from_raw(r.gyro_raw), phd])
        duty = np.clip(-(K_GAIN @ x), -1, 1)
        s = b.step(duty, 0.2)
        rows.append(
            np.stack(
                [r.incl_raw, r.gyro_raw, r.enc_raw, s.theta, s.theta_dot, s.phi_dot, s.x, s.sat]
            )
        )
    batch = np.array(rows)  # (ticks, fields, scenarios)
    for j in range(4):
        sj = scalar[j]
        assert np.array_equal(batch[:, :3, j], sj[:, :3]), f"readings of scenario {j}"
        assert np.array_equal(batch[:, 7, j], sj[:, 7])
        np.testing.assert_allclose(batch[:, 3:7, j], sj[:, 3:7], rtol=1e-9, atol=1e-9)


def test_batch_param_and_seed_lengths_checked():
    with pytest.raises(ValueError, match="seeds"):
        BatchPlant(3, seeds=[1, 2])
    with pytest.raises(ValueError, match="substeps"):
        BatchPlant(2, params=[PlantParams(), PlantParams(substeps=4)])
