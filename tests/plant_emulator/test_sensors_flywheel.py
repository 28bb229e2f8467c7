"""Flywheel motor encoder: counts follow the integral of the flywheel speed, wrap like a
16-bit counter, scale with the plant's actual gear, and batch = scalar."""

import math

import numpy as np

from plant_emulator import BatchPlant, Plant, PlantParams
from plant_emulator.sensors import (
    FLY_ENC_COUNTS_PER_REV,
    FLY_ENC_MOD,
    flywheel_speed_from_counts,
)

DT = 0.0015
RAD_PER_COUNT = 2 * math.pi / FLY_ENC_COUNTS_PER_REV
# No gravity and a heavy body: the motor spins the wheel, the body barely moves.
DRIVEN = PlantParams(body={"g": 0.0, "c_theta": 0.0, "I_G": 100.0})


def spin(plant, n, duty):
    counts, speeds = [], []
    for _ in range(n):
        counts.append(plant.sensor_readings().flywheel_enc_raw)
        speeds.append(plant.state.phi_dot)
        plant.step(duty)
    return np.array(counts), np.array(speeds)


def unwrap(counts):
    d = (np.diff(counts) + FLY_ENC_MOD // 2) % FLY_ENC_MOD - FLY_ENC_MOD // 2
    return np.concatenate([[counts[0]], counts[0] + np.cumsum(d)])


def test_counts_track_the_flywheel_angle_through_wraps():
    plant = Plant(params=DRIVEN)
    counts, speeds = spin(plant, 4000, 0.6)  # 6 s: the wheel spins up to tens of rad/s
    assert np.all((counts >= 0) & (counts < FLY_ENC_MOD))
    total = unwrap(counts)
    assert total[-1] > 2 * FLY_ENC_MOD  # it wrapped, and the differences survived it
    # Angle from the speed samples (trapezoid, the plant's own rule) agrees to a count.
    phi = np.concatenate([[0.0], np.cumsum(0.5 * DT * (speeds[1:] + speeds[:-1]))])
    assert np.all(np.abs(total * RAD_PER_COUNT - phi) <= RAD_PER_COUNT)


def test_speed_from_differences_is_unbiased_and_signed():
    for duty in (0.5, -0.5):
        plant = Plant(params=DRIVEN)
        counts, speeds = spin(plant, 3000, duty)
        w = flywheel_speed_from_counts(np.diff(counts), DT)
        # One period's difference is quantised to 0.52 rad/s; over 200 periods the
        # mean equals the mean true speed to within one count over the window.
        err = w[-200:].mean() - 0.5 * (speeds[-201:-1] + speeds[-200:]).mean()
        assert abs(err) <= RAD_PER_COUNT / (200 * DT)
        assert np.sign(w[-1]) == np.sign(duty)
        assert abs(speeds[-1]) > 10


def test_encoder_is_on_the_motor_shaft():
    # Same flywheel speed, gear 8 instead of 4: twice the counts (the firmware, which
    # assumes the nominal gear, then reads twice the speed: a real calibration error).
    n4 = Plant(params=PlantParams(motor={"bridge": "coast"}))
    n8 = Plant(params=PlantParams(motor={"bridge": "coast", "N": 8.0}))
    for p in (n4, n8):
        p.reset(phi_dot0=20.0)
    c4, _ = spin(n4, 200, 0.0)
    c8, _ = spin(n8, 200, 0.0)
    # Free-wheeling with the same friction: same angle history, counts ×2 (±1 floor).
    assert np.all(np.abs(unwrap(c8) - 2 * unwrap(c4)) <= 1)
    assert unwrap(c4)[-1] > 1000


def test_batch_matches_scalar_flywheel_counts():
    params = [PlantParams(), PlantParams(motor={"R": 1.2})]
    seeds = [3, 4]
    duties = np.array([0.3, -0.4])
    b = BatchPlant(2, params=params, sensors="rig-like", seeds=seeds)
    scal = [Plant(params=p, sensors="rig-like", seed=s) for p, s in zip(params, seeds, strict=True)]
    for _ in range(500):
        rb = b.sensor_readings().flywheel_enc_raw
        rs = [p.sensor_readings().flywheel_enc_raw for p in scal]
        assert list(rb) == rs
        b.step(duties)
        for p, d in zip(scal, duties, strict=True):
            p.step(float(d))
