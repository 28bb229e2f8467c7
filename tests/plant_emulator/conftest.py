import pytest

from plant_emulator import PlantParams


@pytest.fixture
def still_params() -> PlantParams:
    """No gravity, no damping, no friction, bridge open: only events move the body."""
    return PlantParams(
        body={"g": 0.0, "c_theta": 0.0, "I_G": 100.0},
        motor={"bridge": "coast", "b_visc": 0.0, "tau_coulomb": 0.0},
    )
