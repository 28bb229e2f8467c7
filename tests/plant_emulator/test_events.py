import math

import numpy as np
import pytest

from plant_emulator import Plant, PlantParams, events


def momentum(p: PlantParams, theta_dot: float, phi_dot: float) -> float:
    """Angular momentum about the contact line: body + flywheel (absolute spin)."""
    return p.body.J_b * theta_dot + p.body.I_F * (theta_dot + phi_dot)


def trajectory(plant, n, duty=0.0):
    rows = []
    for _ in range(n):
        r = plant.sensor_readings()
        s = plant.state
        rows.append((s.theta, s.theta_dot, s.phi_dot, r.incl_raw, r.gyro_raw, r.enc_raw, s.event))
        plant.step(duty) if plant.variant == "rig" else plant.step_torque(duty)
    return np.array(rows)


def test_state_jump_at_exactly_its_tick():
    ev = events.StateJump(start=0.3, d_theta=0.01, d_theta_dot=-0.02)
    a = Plant(events=[ev])
    b = Plant()
    for p in (a, b):
        p.reset(theta0=0.005)
    ta, tb = trajectory(a, 201), trajectory(b, 201)
    assert np.array_equal(ta[:200, :6], tb[:200, :6])
    assert ta[200, 0] == tb[200, 0] + 0.01  # tick 200 starts at 0.3 s
    assert ta[200, 1] == tb[200, 1] - 0.02
    assert ta[200, 3] == round(math.degrees(ta[200, 0]) * 16384 / 90)  # sensed the same tick
    assert list(ta[199:201, 6]) == [-1, 0]


@pytest.mark.parametrize(("start", "duration"), [(0.3, 0.1), (0.10037, 0.05011)])
def test_push_changes_momentum_by_impulse(still_params, start, duration):
    mag = 3.0
    p = Plant(
        params=still_params,
        events=[events.LateralPush(start=start, magnitude=mag, duration=duration)],
    )
    h0 = momentum(still_params, 0.0, 0.0)
    seen_before = []
    for _ in range(400):
        s = p.step(0.0)
        if p.t <= start:
            seen_before.append(s.theta_dot)
    s = p.state
    assert all(v == 0.0 for v in seen_before)
    assert momentum(still_params, s.theta_dot, s.phi_dot) - h0 == pytest.approx(
        mag * duration, rel=1e-12
    )


def test_step_torque_from_start_on(still_params):
    p = Plant(params=still_params, events=[events.StepTorque(start=0.15, magnitude=-0.5)])
    for _ in range(300):
        p.step(0.0)
    s = p.state
    h = momentum(still_params, s.theta_dot, s.phi_dot)
    assert h == pytest.approx(-0.5 * (p.t - 0.15), rel=1e-12)
    assert s.event == 0


def test_push_moves_the_robot_exactly_when_specified():
    ev = events.LateralPush(start=0.6, magnitude=2.0, duration=0.1)
    a, b = Plant(events=[ev]), Plant()
    for p in (a, b):
        p.reset()
    ta, tb = trajectory(a, 600), trajectory(b, 600)
    assert np.array_equal(ta[:401, :3], tb[:401, :3]) and np.all(tb[:, 0] == 0)
    assert ta[401, 1] > 0  # after the first pushed tick
    assert set(ta[400:467, 6]) == {0} and ta[467, 6] == -1


def test_sensor_offset_stuck_dropout():
    evs = [
        events.SensorOffset(start=0.15, sensor="incl", offset=0.01, duration=0.03),
        events.SensorStuck(start=0.3, sensor="gyro", duration=0.03),
        events.SensorDropout(start=0.45, sensor="incl", duration=0.015, value=-7),
        events.SensorDropout(start=0.6, sensor="enc", duration=0.015, mode="last"),
    ]
    a, b = Plant(events=evs), Plant()
    for p in (a, b):
        p.reset(theta0=math.radians(0.5))
    ta = trajectory(a, 500, duty=0.0)
    tb = trajectory(b, 500, duty=0.0)
    assert np.array_equal(ta[:, :3], tb[:, :3])  # sensor faults do not touch physics
    off = round(math.degrees(0.01) * 16384 / 90)
    assert np.all(np.abs(ta[100:120, 3] - tb[100:120, 3] - off) <= 1)
    assert np.array_equal(ta[120:, 3][:180], tb[120:300, 3])
    assert np.all(ta[200:220, 4] == tb[199, 4]) and ta[220, 4] == tb[220, 4]
    assert np.all(ta[300:310, 3] == -7) and ta[310, 3] == tb[310, 3]
    assert list(ta[[199, 200, 219, 220], 6]) == [-1, 1, 1, -1]


def test_input_disturbance_adds_to_duty_for_one_tick():
    ev = events.InputDisturbance(start=0.03, value=0.5)
    a, b = Plant(events=[ev]), Plant()
    for k in range(40):
        a.sensor_readings()
        sa = a.step(0.1)
        sb = b.step(0.6 if k == 20 else 0.1)
        assert (sa.theta, sa.phi_dot, sa.tau_wheel) == (sb.theta, sb.phi_dot, sb.tau_wheel)
        assert sa.event == (0 if k == 20 else -1)
    c = Plant(events=[events.InputDisturbance(start=0.0, value=0.7)])
    assert c.step(0.5).sat & 1  # 0.5 + 0.7 saturates the duty


def test_paper_input_disturbance_is_a_torque():
    ev = events.InputDisturbance(start=0.015, value=300.0)  # the paper's "input 300"
    a = Plant(variant="paper", events=[ev])
    b = Plant(variant="paper")
    for p in (a, b):
        p.reset(theta0=0.01)
    for k in range(12):
        sa, sb = a.step_torque(1.0), b.step_torque(301.0 if k == 10 else 1.0)
        assert sa.theta == sb.theta and sa.tau_wheel == sb.tau_wheel


@pytest.mark.parametrize(("shape", "t_end"), [("linear", 0.3), ("exponential", 3.0)])
def test_motor_constant_drift(shape, t_end):
    p = PlantParams(body={"I_G": 1e9}, motor={"b_visc": 0.0, "tau_coulomb": 0.0, "I_max": 1e6})
    ev = events.ParameterDrift(start=0.0, shape=shape, final_factor=0.8, time_constant=0.3)
    plant = Plant(params=p, events=[ev])
    for _ in range(round(max(t_end, 1.0) * 4 / p.dt)):
        s = plant.step(1.0)
    # No-load speed scales with 1/K_e: a weaker motor spins faster, with less torque.
    assert s.phi_dot == pytest.approx(48.0 / (0.8 * 0.14 * 4), rel=1e-4)
    mid = Plant(params=p, events=[ev])
    for _ in range(round(0.15 / p.dt)):
        mid.step(1.0)
    s = mid.step(1.0)
    ks = 0.9 if shape == "linear" else 0.8 + 0.2 * math.exp(-0.15 / 0.3)
    i = (48.0 - 0.14 * ks * 4 * s.phi_dot) / 0.9
    assert s.tau_wheel == pytest.approx(4 * 0.14 * ks * i, rel=1e-3)


def test_road_roughness_window_and_magnitude(still_params):
    ev = events.RoadRoughness(start=0.3, std=0.5, duration=10.0)
    a, b = Plant(params=still_params, events=[ev], seed=4), Plant(params=still_params, seed=4)
    h = []
    for k in range(round(10.3 / still_params.dt)):
        sa, sb = a.step(0.0), b.step(0.0)
        if k < 200:
            assert sa == sb
        h.append(momentum(still_params, sa.theta_dot, sa.phi_dot))
    torque = np.diff(h) / still_params.dt
    assert torque[:199].std() == 0.0
    assert torque[250:].std() == pytest.approx(0.5, rel=0.3)
    # Correlated over ≈ roughness_tau (0.05 s): neighbours nearly equal.
    t = torque[250:]
    assert np.corrcoef(t[1:], t[:-1])[0, 1] > 0.9
