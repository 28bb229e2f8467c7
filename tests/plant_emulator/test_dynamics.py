import math

import numpy as np
import pytest

from plant_emulator import Plant, PlantParams, core
from plant_emulator.core import SAT_CURRENT, SAT_DRIVE, SAT_DUTY, SAT_SPEED, Coeffs
from plant_emulator.demo import DEFAULT_POLES, linearise, place


def jacobian(params: PlantParams, f=core.rig_derivs, eps: float = 1e-6) -> np.ndarray:
    c = Coeffs.from_params(params)

    def g(x):
        return np.array(f(x[0], x[1], x[2], 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, False, c, core.FLOAT)[:3])

    a = np.zeros((3, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = eps
        a[:, j] = (g(e) - g(-e)) / (2 * eps)
    return a


def test_open_loop_pole_matches_analytic():
    p = PlantParams(motor={"bridge": "coast", "tau_coulomb": 0.0, "b_visc": 0.0})
    b = p.body
    s = (-b.c_theta + math.sqrt(b.c_theta**2 + 4 * b.J_b * b.MGL)) / (2 * b.J_b)
    unstable = max(np.linalg.eigvals(jacobian(p)).real)
    assert unstable == pytest.approx(s, rel=1e-6)
    undamped = PlantParams(
        body={"c_theta": 0.0}, motor={"bridge": "coast", "tau_coulomb": 0.0, "b_visc": 0.0}
    )
    assert max(np.linalg.eigvals(jacobian(undamped)).real) == pytest.approx(
        math.sqrt(b.MGL / b.J_b), rel=1e-6
    )


def test_paper_variant_pole_is_eq5_as_printed():
    p = PlantParams()
    b = p.body
    j1 = 2 * (b.m_G * b.l_G**2 + b.m_F * b.l_F**2)
    unstable = max(np.linalg.eigvals(jacobian(p, core.paper_derivs)).real)
    assert unstable == pytest.approx(math.sqrt(b.MGL / j1), rel=1e-6)
    # Torque gain: θ̈ per N·m of τ_F is −η_g / (2(m_G l_G² + 2 m_F l_F²)).
    c = Coeffs.from_params(p)
    acc = core.paper_derivs(0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, False, c, core.FLOAT)[1]
    assert acc == pytest.approx(-0.8 / (2 * (b.m_G * b.l_G**2 + 2 * b.m_F * b.l_F**2)))


def test_energy_conserved_unpowered_frictionless():
    p = PlantParams(
        body={"c_theta": 0.0, "fall_angle": math.radians(89)},
        motor={"bridge": "coast", "b_visc": 0.0, "tau_coulomb": 0.0},
    )
    b = p.body
    th0 = math.radians(-20)
    # Rise towards upright with 99.9 % of the energy needed: it lingers near the top,
    # then falls back; the window ends before the lean reaches the fall angle.
    thd0 = math.sqrt(0.999 * 2 * b.MGL * (1 - math.cos(th0)) / b.J_b)
    plant = Plant(params=p)
    plant.reset(theta0=th0, theta_dot0=thd0, phi_dot0=20.0)
    e0 = plant.energy()
    worst, lean_min = 0.0, 1.0
    while abs(plant.state.theta) < math.radians(80):
        s = plant.step(0.0)
        assert not s.fallen
        lean_min = min(lean_min, abs(s.theta))
        worst = max(worst, abs(plant.energy() - e0) / e0)
    assert plant.t > 1.5
    assert lean_min < math.radians(2)  # it did swing up close to upright
    assert worst < 1e-9


def test_flywheel_no_load_speed_and_time_constant():
    # Huge body inertia: the body stays put while the flywheel spins up at full duty.
    p = PlantParams(
        body={"I_G": 1e9},
        motor={"b_visc": 0.0, "tau_coulomb": 0.0, "I_max": 1e6},
    )
    mo = p.motor
    w_nl = 48.0 / (mo.K_e * mo.N)
    tau_m = p.body.I_F * mo.R / (mo.K_t * mo.K_e * mo.N**2)
    plant = Plant(params=p)
    n_tau = round(tau_m / p.dt)
    speeds = [plant.step(1.0).phi_dot for _ in range(12 * n_tau)]
    t_tau = n_tau * p.dt
    assert speeds[n_tau - 1] == pytest.approx(w_nl * (1 - math.exp(-t_tau / tau_m)), rel=1e-4)
    assert speeds[-1] == pytest.approx(w_nl, rel=1e-4)


def test_flywheel_steady_speed_with_friction():
    p = PlantParams(body={"I_G": 1e9}, motor={"I_max": 1e6})
    mo = p.motor
    plant = Plant(params=p)
    for _ in range(2000):
        s = plant.step(1.0)
    # Torque balance N K_t (48 − K_e N ω)/R = b ω + τ_c (tanh ≈ 1 at this speed).
    k = mo.N * mo.K_t / mo.R
    w = (k * 48.0 - mo.tau_coulomb) / (k * mo.K_e * mo.N + mo.b_visc)
    assert s.phi_dot == pytest.approx(w, rel=1e-6)
    assert s.phi_dot < 48.0 / (mo.K_e * mo.N)


def test_current_limit_caps_torque():
    plant = Plant()
    s = plant.step(1.0)
    assert s.sat & SAT_CURRENT and s.sat & SAT_DUTY
    assert s.i_motor == pytest.approx(10.0)
    assert s.tau_wheel == pytest.approx(4 * 0.14 * 10.0)


def test_inductance_current_rises_with_electrical_time_constant():
    p = PlantParams(body={"I_G": 1e9}, motor={"L": 2e-3, "I_max": 1e6}, substeps=8)
    plant = Plant(params=p)
    tau_e = 2e-3 / 0.9
    s = plant.step(0.1)  # 4.8 V, flywheel barely moving within 1.5 ms
    i_inf = 4.8 / 0.9
    assert s.i_motor == pytest.approx(i_inf * (1 - math.exp(-p.dt / tau_e)), rel=2e-2)


def test_fall_is_terminal_and_latched():
    plant = Plant()
    plant.reset(theta0=math.radians(1.5))
    fell = None
    for k in range(1000):
        s = plant.step(0.0)
        if s.fallen:
            fell = k
            break
    assert fell is not None
    assert s.theta == pytest.approx(math.radians(30)) and s.theta_dot == 0.0
    for _ in range(200):
        s = plant.step(-1.0, 1.0)
        assert s.fallen and s.theta == pytest.approx(math.radians(30))
        assert s.theta_dot == 0.0 and s.x_dot == 0.0
    # The flywheel still obeys its motor on the fallen body.
    assert s.phi_dot < -40.0


def test_beyond_five_degrees_is_unrecoverable():
    # Max body torque η_g N K_t I_max = 4.48 N·m balances gravity only up to ≈ 5.9°.
    a, b = linearise(PlantParams())
    k_gain = place(a, b, DEFAULT_POLES)
    for deg, ok in ((3.0, True), (6.5, False)):
        plant = Plant()
        plant.reset(theta0=math.radians(deg))
        s = plant.state
        for _ in range(2000):
            duty = -float(k_gain @ np.array([s.theta, s.theta_dot, s.phi_dot]))
            s = plant.step(max(-1.0, min(1.0, duty)))
        assert (not s.fallen) == ok


def test_saturation_flags_speed_and_drive():
    plant = Plant(params=PlantParams(body={"I_G": 1e9}))
    for _ in range(2000):
        s = plant.step(1.0, 1.0)
    assert s.sat & SAT_SPEED and s.sat & SAT_DRIVE and s.sat & SAT_DUTY
    assert not s.sat & SAT_CURRENT  # back-EMF has brought the current down
    s = plant.step(0.5, 0.0)
    assert not s.sat & SAT_DUTY


def test_drive_axis_terminal_speed_and_position():
    p = PlantParams(body={"I_G": 1e9}, drive={"c_rr": 0.0, "I_max": 1e6})
    d = p.drive
    plant = Plant(params=p)
    for _ in range(4000):
        s = plant.step(0.0, 0.4)  # 102/255: exact on the 8-bit grid
    v = 19.2 / (d.K_e * d.N) * d.wheel_radius
    assert s.x_dot == pytest.approx(v, rel=1e-4)
    assert s.x > 0.5 * v * 4000 * p.dt


def test_drive_acceleration_couples_onto_lean():
    p = PlantParams(body={"g": 0.0, "c_theta": 0.0}, motor={"bridge": "coast"})
    plant = Plant(params=p)
    s = plant.step(0.0, 1.0)
    xdd = s.x_dot / p.dt
    thdd = s.theta_dot / p.dt
    expect = p.drive.asymmetry * p.drive.mass_total * xdd / p.body.J_b
    assert thdd == pytest.approx(expect, rel=2e-2)
