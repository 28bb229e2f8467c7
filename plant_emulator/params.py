# ruff: noqa: N802, N815 -- physics symbols (V, K_t, m_G, J_b) keep their case
"""Physical parameters of the emulated robot, validated at the boundary.

Every field is SI. Defaults are those of `docs/plant.md` (paper values where the paper
gives them, plausible assumed values elsewhere). Models are frozen: override by
constructing a new one, e.g. ``PlantParams(motor={"R": 1.2}, substeps=4)``; pydantic's
error message names the offending field (``motor.R``).
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

CONTROL_PERIOD_S = 0.0015  # Timer1 period of the firmware


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class BodyParams(_Frozen):
    """Lean axis: body + flywheel as a pendulum about the ground contact line."""

    m_G: float = Field(17.5, gt=0, description="body mass, kg (paper)")
    m_F: float = Field(2.2, gt=0, description="flywheel mass, kg (paper)")
    l_G: float = Field(0.20, gt=0, description="body centre of mass height, m (paper)")
    l_F: float = Field(0.42, gt=0, description="flywheel centre height, m (paper)")
    g: float = Field(9.81, ge=0, description="gravity, m/s²; 0 allowed for test rigs")
    I_G: float = Field(0.40, gt=0, description="body inertia about its CoM, kg·m² (assumed)")
    I_F: float = Field(0.020, gt=0, description="flywheel inertia about its axle, kg·m²")
    c_theta: float = Field(0.05, ge=0, description="lean damping, N·m·s/rad")
    fall_angle: float = Field(
        math.radians(30.0), gt=0, lt=math.pi / 2, description="lean beyond which it lies down"
    )

    @property
    def J_b(self) -> float:
        """Body + flywheel mass about the contact line (flywheel spin inertia excluded)."""
        return self.I_G + self.m_G * self.l_G**2 + self.m_F * self.l_F**2

    @property
    def MGL(self) -> float:
        return (self.m_G * self.l_G + self.m_F * self.l_F) * self.g


class MotorParams(_Frozen):
    """48 V geared DC motor behind an H-bridge, driving the flywheel."""

    V_supply: float = Field(48.0, gt=0, description="bus voltage, V")
    K_t: float = Field(0.14, gt=0, description="torque constant, N·m/A (motor side)")
    K_e: float = Field(0.14, gt=0, description="back-EMF constant, V·s/rad (motor side)")
    R: float = Field(0.9, gt=0, description="winding resistance, Ω")
    L: float = Field(0.0, ge=0, description="winding inductance, H; 0 = quasi-static current")
    N: float = Field(4.0, gt=0, description="gear ratio motor:flywheel")
    eta_g: float = Field(0.8, gt=0, le=1, description="fraction of τ_F felt by the body")
    I_max: float = Field(10.0, gt=0, description="driver current limit, A")
    b_visc: float = Field(1e-3, ge=0, description="flywheel viscous friction, N·m·s/rad")
    tau_coulomb: float = Field(0.02, ge=0, description="flywheel Coulomb friction, N·m")
    coulomb_omega: float = Field(
        0.05, gt=0, description="tanh smoothing speed of the Coulomb friction, rad/s"
    )
    pwm_frequency: float = Field(490.0, gt=0, description="PWM carrier, Hz (Mega pin default)")
    pwm_model: Literal["average", "switched"] = Field(
        "average", description="average: V = V_supply·d; switched: on/off carrier per sub-step"
    )
    duty_steps: int | None = Field(
        255, ge=1, description="duty quantised to 1/duty_steps (8-bit PWM: 255); None = exact"
    )
    bridge: Literal["driven", "coast"] = Field(
        "driven", description="coast = bridge disabled, open circuit, no current"
    )
    phi_dot_limit: float | None = Field(
        None, gt=0, description="flywheel speed flag threshold, rad/s; None = 90% of no-load"
    )

    @property
    def no_load_speed(self) -> float:
        """Flywheel speed at full duty with no friction, rad/s."""
        return self.V_supply / (self.K_e * self.N)

    @property
    def speed_flag(self) -> float:
        return self.phi_dot_limit if self.phi_dot_limit is not None else 0.9 * self.no_load_speed


class DriveParams(_Frozen):
    """Rear-wheel drive axis for moving balance, and its coupling onto the lean."""

    mass_total: float = Field(19.7, gt=0, description="robot mass, kg (m_G + m_F)")
    wheel_radius: float = Field(0.2032, gt=0, description="rear wheel radius, m")
    K_t: float = Field(0.14, gt=0, description="drive motor torque constant, N·m/A")
    K_e: float = Field(0.14, gt=0, description="drive motor back-EMF constant, V·s/rad")
    R: float = Field(0.9, gt=0, description="drive motor resistance, Ω")
    N: float = Field(20.0, gt=0, description="drive gear ratio motor:wheel")
    eta: float = Field(0.85, gt=0, le=1, description="drive train efficiency")
    I_max: float = Field(5.0, gt=0, description="drive driver current limit, A")
    c_rr: float = Field(0.015, ge=0, description="rolling resistance coefficient")
    rolling_speed: float = Field(0.02, gt=0, description="tanh smoothing speed, m/s")
    asymmetry: float = Field(
        0.005, description="lean torque per unit of M·ẍ, m (frame asymmetry lever arm)"
    )
    roughness_std: float = Field(
        0.0, ge=0, description="road-roughness lean torque std at 1 m/s, N·m"
    )
    roughness_tau: float = Field(0.05, gt=0, description="road-roughness correlation time, s")


class PlantParams(_Frozen):
    body: BodyParams = BodyParams()
    motor: MotorParams = MotorParams()
    drive: DriveParams = DriveParams()
    dt: float = Field(CONTROL_PERIOD_S, gt=0, description="control period, s")
    substeps: int = Field(2, ge=1, le=1000, description="RK4 sub-steps per control period")

    @model_validator(mode="after")
    def _stable_substep(self) -> PlantParams:
        # RK4 is unstable beyond h·λ ≈ 2.78; the electrical pole R/L is the fastest one.
        if self.motor.L > 0:
            h = self.dt / self.substeps
            if h * self.motor.R / self.motor.L > 2.0:
                need = math.ceil(self.dt * self.motor.R / (self.motor.L * 2.0))
                raise ValueError(
                    f"substeps={self.substeps} too few for motor.L={self.motor.L} H "
                    f"(electrical pole R/L); use substeps >= {need}"
                )
        return self
