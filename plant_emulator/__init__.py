"""Physics of the reaction-flywheel bicycle robot: lean axis, motors, drive, sensors.

Pure computation, no I/O, no clock. See docs/plant.md and docs/sensors.md.
"""

from plant_emulator import events
from plant_emulator.batch import BatchPlant, BatchState
from plant_emulator.params import BodyParams, DriveParams, MotorParams, PlantParams
from plant_emulator.plant import Plant, PlantState
from plant_emulator.sensors import SensorProfile, SensorReadings

__all__ = [
    "BatchPlant",
    "BatchState",
    "BodyParams",
    "DriveParams",
    "MotorParams",
    "Plant",
    "PlantParams",
    "PlantState",
    "SensorProfile",
    "SensorReadings",
    "events",
]
