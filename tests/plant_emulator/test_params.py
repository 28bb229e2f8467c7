import math

import pytest
from pydantic import ValidationError

from plant_emulator import BatchPlant, Plant, PlantParams, SensorProfile, events


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"body": {"m_G": -1.0}}, "m_G"),
        ({"body": {"I_F": 0.0}}, "I_F"),
        ({"body": {"fall_angle": 2.0}}, "fall_angle"),
        ({"motor": {"R": -0.5}}, "R"),
        ({"motor": {"eta_g": 1.5}}, "eta_g"),
        ({"motor": {"duty_steps": 0}}, "duty_steps"),
        ({"motor": {"L": -1e-3}}, "L"),
        ({"drive": {"mass_total": 0.0}}, "mass_total"),
        ({"substeps": 0}, "substeps"),
        ({"dt": float("nan")}, "dt"),
        ({"motor": {"Kt": 0.1}}, "Kt"),  # unknown field: typo caught, named
    ],
)
def test_invalid_parameter_names_the_field(kwargs, field):
    with pytest.raises(ValidationError) as e:
        PlantParams(**kwargs)
    assert field in str(e.value)


def test_inductance_needs_enough_substeps():
    with pytest.raises(ValidationError, match="substeps"):
        PlantParams(motor={"L": 1e-5}, substeps=2)
    PlantParams(motor={"L": 1e-5}, substeps=70)


def test_duty_outside_range_is_rejected_by_name():
    p = Plant()
    with pytest.raises(ValueError, match="duty_lean"):
        p.step(1.2)
    with pytest.raises(ValueError, match="duty_drive"):
        p.step(0.0, -1.01)
    with pytest.raises(ValueError, match="duty_lean"):
        p.step(float("nan"))
    b = BatchPlant(3)
    with pytest.raises(ValueError, match="duty_lean"):
        b.step([0.0, 2.0, 0.0])


def test_variant_and_command_kind_checked():
    with pytest.raises(ValueError, match="variant"):
        Plant(variant="toy")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="step_torque"):
        Plant(variant="paper").step(0.1)
    with pytest.raises(TypeError, match="step\\(duty_lean\\)"):
        Plant(variant="rig").step_torque(0.1)


def test_bad_initial_state_and_profile_and_events():
    with pytest.raises(ValueError, match="theta0"):
        Plant().reset(theta0=math.radians(31))
    with pytest.raises(ValueError, match="name"):
        SensorProfile.named("perfect")
    with pytest.raises(ValidationError, match="incl_tau"):
        SensorProfile(incl_tau=-0.1)
    with pytest.raises(ValidationError, match="duration"):
        events.LateralPush(start=1.0, magnitude=2.0, duration=0.0)
    with pytest.raises(ValidationError, match="sensor"):
        events.parse([{"kind": "sensor_stuck", "start": 1.0, "sensor": "compass"}])
