"""Scenarios: what one run does, as a validated file (docs/scenarios.md).

A scenario file (YAML) names the plant variant and its parameter overrides, the sensor
profile, the initial state, the duration, the reference (lean setpoint and, for moving
balance, a smooth position profile sampled each tick as `x_ref(t)`), a timeline of
disturbance events, the controller (name, parameters by name, RIBTC's initial-value
set), the seed, metric settings and the criteria that decide the verdict.

Quantities may be SI numbers or strings with units ("1.5 deg", "100 cm", "50 ms");
everything is SI once loaded. Validation is strict (`extra="forbid"`) and every error
names its field path. `--set dotted.key=value` overrides re-validate the whole file.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from hil import controllers as ctl
from hil.criteria import Criterion
from hil.metrics import METRIC_UNITS, MetricSettings, metric_unit
from hil.units import Acceleration, Angle, AngularRate, Length, Speed, Time, to_si
from plant_emulator import Plant, PlantParams, SensorProfile
from plant_emulator.events import Event

BUILTIN_DIR = Path(__file__).resolve().parent / "scenarios"

# SI unit of every PlantParams field that is a physical quantity (strings with units are
# converted to these; a field absent here takes plain values only).
PLANT_UNITS: dict[str, str] = {
    "dt": "s",
    "body.m_G": "kg",
    "body.m_F": "kg",
    "body.l_G": "m",
    "body.l_F": "m",
    "body.g": "m/s**2",
    "body.I_G": "kg*m**2",
    "body.I_F": "kg*m**2",
    "body.c_theta": "N*m*s",
    "body.fall_angle": "rad",
    "motor.V_supply": "V",
    "motor.K_t": "N*m/A",
    "motor.K_e": "V*s",
    "motor.R": "ohm",
    "motor.L": "H",
    "motor.I_max": "A",
    "motor.b_visc": "N*m*s",
    "motor.tau_coulomb": "N*m",
    "motor.coulomb_omega": "rad/s",
    "motor.pwm_frequency": "Hz",
    "motor.phi_dot_limit": "rad/s",
    "drive.mass_total": "kg",
    "drive.wheel_radius": "m",
    "drive.K_t": "N*m/A",
    "drive.K_e": "V*s",
    "drive.R": "ohm",
    "drive.I_max": "A",
    "drive.rolling_speed": "m/s",
    "drive.asymmetry": "m",
    "drive.roughness_std": "N*m",
    "drive.roughness_tau": "s",
}

SENSOR_UNITS: dict[str, str] = {
    "incl_noise_std": "rad",
    "incl_bias": "rad",
    "incl_tau": "s",
    "gyro_noise_std": "rad/s",
    "gyro_bias": "rad/s",
    "gyro_bias_rw": "rad/s**1.5",
    "gyro_tau": "s",
}

# Event fields that are quantities; "offset" depends on the sensor, "value" of an input
# disturbance on the variant (duty on `rig`, N·m on `paper`).
EVENT_UNITS: dict[str, str] = {
    "start": "s",
    "duration": "s",
    "magnitude": "N*m",
    "d_theta": "rad",
    "d_theta_dot": "rad/s",
    "std": "N*m",
    "time_constant": "s",
    "final_factor": "dimensionless",
}
SENSOR_OFFSET_UNITS = {"incl": "rad", "gyro": "rad/s", "enc": "m"}

# Controller parameters that have a physical unit (others are gains: plain numbers).
CONTROLLER_PARAM_UNITS: dict[str, str] = {
    "tau_max": "N*m",
    "i_limit": "N*m",
    "a_th": "rad",
    "a_dth": "rad/s",
    "th_s": "rad",
    "dth_s": "rad/s",
    # the runtime's measurement stage (firmware/runtime/estimator.h)
    "fuse_wc": "rad/s",
    "fuse_ki": "1/s**2",
    "wheel_tf": "s",
    "mm_ref_max": "rad",
    "incl_tau": "s",
}


class ScenarioError(ValueError):
    """A scenario (or override) that does not validate; the message names every field."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def _convert_tree(data: Any, units: Mapping[str, str], prefix: str = "") -> Any:
    """Strings with units → SI floats, at the dotted paths `units` knows."""
    if isinstance(data, Mapping):
        return {
            k: _convert_tree(v, units, f"{prefix}{k}.")
            for k, v in data.items()
            if isinstance(k, str) or _bad_key(prefix, k)
        }
    path = prefix[:-1]
    if isinstance(data, str) and path in units:
        try:
            return to_si(data, units[path])
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None
    return data


def _bad_key(prefix: str, k: Any) -> bool:
    raise ValueError(f"{prefix}{k!r}: keys must be strings")


_PATH_IN_MSG = re.compile(r"^([A-Za-z_][\w]*(?:\.[\w]+)*): ")


def _flatten_errors(err: ValidationError, prefix: str = "") -> list[str]:
    out = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        # Cross-field validators name the field themselves ("events.0.start: ..."):
        # join it onto the location instead of printing two paths.
        m = _PATH_IN_MSG.match(msg)
        if m:
            loc = f"{loc}.{m.group(1)}" if loc else m.group(1)
            msg = msg[m.end() :]
        where = f"{prefix}{loc}" if loc else prefix.rstrip(".") or "(file)"
        out.append(f"{where}: {msg}")
    return out


_Doc = TypeVar("_Doc", bound=BaseModel)


def validate_document(
    model: type[_Doc], data: Any, source: str, what: str, error: type[ValueError]
) -> _Doc:
    """A file-level model (scenario, campaign) from parsed YAML/JSON: one message that
    names every offending field path, raised as `error`."""
    if not isinstance(data, Mapping):
        raise error(f"{source}: expected a mapping at the top level")
    try:
        return model.model_validate(data)
    except ValidationError as e:
        lines = _flatten_errors(e)
        raise error(f"{source}: invalid {what}\n  " + "\n  ".join(lines)) from None


class PlantSpec(_Model):
    """Plant variant and overrides of `PlantParams` (nested like it: body/motor/drive)."""

    variant: Literal["rig", "paper"] = "rig"
    params: dict[str, Any] = Field(default_factory=dict)

    @field_validator("params", mode="before")
    @classmethod
    def _units(cls, v: Any) -> Any:
        if not isinstance(v, Mapping):
            raise ValueError("must be a mapping like {body: {m_G: 18}}")
        conv = _convert_tree(v, PLANT_UNITS)
        try:
            PlantParams.model_validate(conv)
        except ValidationError as e:
            raise ValueError("; ".join(_flatten_errors(e))) from None
        return conv

    def build(self) -> PlantParams:
        return PlantParams.model_validate(self.params)


class SensorSpec(_Model):
    """A named sensor profile (`SensorProfile.named`) with optional field overrides."""

    profile: str = "ideal"
    overrides: dict[str, Any] = Field(default_factory=dict)

    @field_validator("profile")
    @classmethod
    def _known(cls, v: str) -> str:
        if v not in SensorProfile.names():
            raise ValueError(f"sensor profile {v!r} unknown; known: {SensorProfile.names()}")
        return v

    @field_validator("overrides", mode="before")
    @classmethod
    def _units(cls, v: Any) -> Any:
        if not isinstance(v, Mapping):
            raise ValueError("must be a mapping of SensorProfile fields")
        conv = _convert_tree(v, SENSOR_UNITS)
        if "name" in conv:
            raise ValueError("name: use `profile` to pick a named profile")
        try:
            SensorProfile.model_validate(conv)
        except ValidationError as e:
            raise ValueError("; ".join(_flatten_errors(e))) from None
        return conv

    def build(self) -> SensorProfile:
        base = SensorProfile.named(self.profile)
        if not self.overrides:
            return base
        return SensorProfile.model_validate(
            {**base.model_dump(), **self.overrides, "name": f"{self.profile}+custom"}
        )


class InitialState(_Model):
    theta: Angle = 0.0
    theta_dot: AngularRate = 0.0
    phi_dot: AngularRate = Field(0.0, description="flywheel speed relative to the body")
    x: Length = 0.0


class PositionProfile(_Model):
    """Forward position reference from the initial x to `target`, starting at `start`.

    step: jump at start; ramp: constant `max_speed`; trapezoid: accelerate at
    `max_accel` to at most `max_speed`, cruise, decelerate (triangle when short).
    """

    target: Length
    start: Time = Field(0.0, ge=0)
    shape: Literal["step", "ramp", "trapezoid"] = "trapezoid"
    max_speed: Speed = Field(0.5, gt=0)
    max_accel: Acceleration = Field(0.5, gt=0)

    def _plan(self, x0: float) -> tuple[float, float, float, float, float]:
        """(distance, sign, accel time, cruise time, peak speed)."""
        dist = abs(self.target - x0)
        sign = 1.0 if self.target >= x0 else -1.0
        v, a = self.max_speed, self.max_accel
        if self.shape == "ramp":
            return dist, sign, 0.0, dist / v, v
        if dist < v * v / a:
            ta = math.sqrt(dist / a)
            return dist, sign, ta, 0.0, a * ta
        return dist, sign, v / a, (dist - v * v / a) / v, v

    def end_time(self, x0: float) -> float:
        """Plant time at which the reference reaches the target."""
        if self.shape == "step":
            return self.start
        _, _, ta, tc, _ = self._plan(x0)
        return self.start + 2.0 * ta + tc

    def at(self, t: float, x0: float) -> float:
        if t <= self.start:
            return x0 if self.shape != "step" or t < self.start else self.target
        if self.shape == "step":
            return self.target
        dist, sign, ta, tc, vp = self._plan(x0)
        tau = t - self.start
        a = self.max_accel
        if self.shape == "ramp":
            s = min(dist, vp * tau)
        elif tau < ta:
            s = 0.5 * a * tau * tau
        elif tau < ta + tc:
            s = 0.5 * a * ta * ta + vp * (tau - ta)
        elif tau < 2.0 * ta + tc:
            td = 2.0 * ta + tc - tau
            s = dist - 0.5 * a * td * td
        else:
            s = dist
        return x0 + sign * s


class ReferenceSpec(_Model):
    lean: Angle = Field(0.0, description="lean setpoint θ_ref")
    position: PositionProfile | None = None


class ControllerSpec(_Model):
    """A firmware control law by name, parameters by name (hil.controllers)."""

    name: str
    params: dict[str, float] = Field(default_factory=dict)
    # RIBTC only: which of the paper's initial-value lists (firmware parameter `set`).
    initial_values: Literal["simulation", "experimental"] | None = None
    # The firmware supervisor's lean limit (CONFIG SET_LEAN_LIMIT); None keeps the
    # firmware's default (15°). The paper's simulation cases start beyond it.
    lean_limit: Angle | None = Field(None, gt=0, le=math.pi / 2)

    @field_validator("name")
    @classmethod
    def _known(cls, v: str) -> str:
        names = ctl.controller_names()
        if v not in names:
            raise ValueError(f"controller {v!r} unknown; known: {names}")
        return v

    @model_validator(mode="before")
    @classmethod
    def _param_units(cls, data: Any) -> Any:
        if isinstance(data, Mapping) and isinstance(data.get("params"), Mapping):
            params = {}
            for k, v in data["params"].items():
                if isinstance(v, str):
                    unit = CONTROLLER_PARAM_UNITS.get(str(k), "dimensionless")
                    try:
                        v = to_si(v, unit)
                    except ValueError as e:
                        raise ValueError(f"params.{k}: {e}") from None
                params[k] = v
            data = {**data, "params": params}
        return data

    @model_validator(mode="after")
    def _known_params(self) -> ControllerSpec:
        info = ctl.controller(self.name)
        for k in self.params:
            if k not in info.params:
                raise ValueError(
                    f"params.{k}: controller {self.name!r} has no parameter {k!r}; "
                    f"known: {sorted(info.params)}"
                )
        if self.initial_values is not None:
            if self.name != "ribtc":
                raise ValueError(
                    f"initial_values: only ribtc has initial-value sets, not {self.name!r}"
                )
            if "set" in self.params:
                raise ValueError("params.set: give either initial_values or params.set")
        return self

    @property
    def id(self) -> int:
        return ctl.controller(self.name).id

    def param_settings(self) -> list[tuple[int, float]]:
        """(ctl_set_param index, value) in the order to send them.

        RIBTC's `set` goes first: it reloads k1, delta and the network, so anything
        sent before it would be overwritten.
        """
        info = ctl.controller(self.name)
        out: list[tuple[int, float]] = []
        if self.initial_values is not None:
            out.append((info.params["set"], float(ctl.RIBTC_INITIAL_VALUES[self.initial_values])))
        if "set" in self.params:
            out.append((info.params["set"], float(self.params["set"])))
        out += [(info.params[k], float(v)) for k, v in self.params.items() if k != "set"]
        return out


class MetricsSpec(_Model):
    """`hil.metrics.MetricSettings` with file-friendly names and units."""

    settle_band: Angle = Field(math.radians(0.5), gt=0)
    settle_percent: float = Field(2.0, gt=0, lt=100)
    recovery_band: Angle | None = Field(None, gt=0)
    position_tolerance: Length = Field(0.02, gt=0)
    hold_from: Time | None = Field(None, ge=0)
    rmse_period: Time = Field(0.005, gt=0)

    def to_settings(self) -> MetricSettings:
        return MetricSettings(
            settle_band_rad=self.settle_band,
            settle_percent=self.settle_percent,
            recovery_band_rad=self.recovery_band,
            position_tolerance_m=self.position_tolerance,
            hold_from_s=self.hold_from,
            rmse_period_s=self.rmse_period,
        )


_NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_.-]*$")


class Scenario(_Model):
    """One run, fully described. Field names are stable (the runner reads them)."""

    name: str
    description: str = ""
    tags: list[str] = Field(default_factory=list)
    plant: PlantSpec = PlantSpec()
    sensors: SensorSpec = SensorSpec()
    initial: InitialState = InitialState()
    duration: Time = Field(gt=0, le=3600)
    reference: ReferenceSpec = ReferenceSpec()
    events: list[Event] = Field(default_factory=list)
    controller: ControllerSpec
    seed: int = Field(0, ge=0, lt=2**63)
    metrics: MetricsSpec = MetricsSpec()
    criteria: list[Criterion] = Field(min_length=1)

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not _NAME_RE.match(v):
            raise ValueError(f"{v!r}: lower-case letters, digits, '_', '-', '.' only")
        return v

    @model_validator(mode="before")
    @classmethod
    def _event_units(cls, data: Any) -> Any:
        if not isinstance(data, Mapping) or not isinstance(data.get("events"), list):
            return data
        plant = data.get("plant")
        variant = plant.get("variant", "rig") if isinstance(plant, Mapping) else "rig"
        evs = []
        for i, ev in enumerate(data["events"]):
            if isinstance(ev, Mapping):
                conv = dict(ev)
                for k, v in ev.items():
                    unit = EVENT_UNITS.get(k)
                    if k == "offset":
                        unit = SENSOR_OFFSET_UNITS.get(str(ev.get("sensor")))
                    elif k == "value" and ev.get("kind") == "input_disturbance":
                        unit = "N*m" if variant == "paper" else "dimensionless"
                    if unit is not None and isinstance(v, str):
                        try:
                            conv[k] = to_si(v, unit)
                        except ValueError as e:
                            raise ValueError(f"events.{i}.{k}: {e}") from None
                ev = conv
            evs.append(ev)
        return {**data, "events": evs}

    @field_validator("criteria")
    @classmethod
    def _known_metrics(cls, v: list[Criterion]) -> list[Criterion]:
        # A misspelt metric would only show at the end of a run, judged `missing`.
        for i, c in enumerate(v):
            if metric_unit(c.metric) is None:
                raise ValueError(
                    f"{i}.metric: {c.metric!r} is not a metric hil.metrics produces; "
                    f"known: {sorted(METRIC_UNITS)} (per event: 'recovery_time_s.<i>')"
                )
        return v

    @model_validator(mode="after")
    def _coherent(self) -> Scenario:
        for i, ev in enumerate(self.events):
            if ev.start >= self.duration:
                raise ValueError(
                    f"events.{i}.start: {ev.start:g} s is at or after the end of the run "
                    f"(duration {self.duration:g} s)"
                )
        params = self.plant.build()
        if abs(self.initial.theta) >= params.body.fall_angle:
            raise ValueError(
                f"initial.theta: {math.degrees(self.initial.theta):.3g}° is at or beyond "
                f"body.fall_angle ({math.degrees(params.body.fall_angle):.3g}°)"
            )
        pos = self.reference.position
        if pos is not None and pos.start >= self.duration:
            raise ValueError(
                f"reference.position.start: {pos.start:g} s is at or after the end of the run"
            )
        if self.duration / params.dt > 10_000_000:
            raise ValueError(f"duration: {self.duration:g} s is over 10 million ticks")
        return self

    # --- what the loop needs ------------------------------------------------------------

    def plant_params(self) -> PlantParams:
        return self.plant.build()

    def sensor_profile(self) -> SensorProfile:
        return self.sensors.build()

    @property
    def dt(self) -> float:
        return self.plant_params().dt

    @property
    def ticks(self) -> int:
        """Control periods in the run."""
        return round(self.duration / self.dt)

    def make_plant(self, seed: int | None = None) -> Plant:
        """A plant at the scenario's initial state (seed: the scenario's unless given)."""
        plant = Plant(
            self.plant_params(),
            self.sensor_profile(),
            seed=self.seed if seed is None else seed,
            variant=self.plant.variant,
            events=self.events,
        )
        i = self.initial
        plant.reset(theta0=i.theta, theta_dot0=i.theta_dot, phi_dot0=i.phi_dot, x0=i.x)
        return plant

    def theta_ref(self, t: float) -> float:
        return self.reference.lean

    @property
    def moving(self) -> bool:
        """True when the run drives a position profile (the drive loop is active)."""
        return self.reference.position is not None

    def x_ref(self, t: float) -> float:
        """Forward position reference at plant time t, m (the initial x when none)."""
        pos = self.reference.position
        if pos is None:
            return self.initial.x
        return pos.at(t, self.initial.x)

    def metric_settings(self) -> MetricSettings:
        return self.metrics.to_settings()

    # --- files and overrides ----------------------------------------------------------

    def to_data(self) -> dict[str, Any]:
        """Plain SI data that `Scenario.from_data` reads back to an equal scenario."""
        return self.model_dump(mode="json")

    @classmethod
    def from_data(cls, data: Any, source: str = "scenario") -> Scenario:
        return validate_document(cls, data, source, "scenario", ScenarioError)

    def with_overrides(self, sets: Sequence[str]) -> Scenario:
        if not sets:
            return self
        data = apply_overrides(self.to_data(), sets)
        return Scenario.from_data(data, source=f"{self.name} with --set")


# --- --set dotted.key=value -----------------------------------------------------------


def parse_set(item: str) -> tuple[list[str], Any]:
    """`a.b.0=value` → (["a", "b", "0"], YAML scalar of value)."""
    key, eq, raw = item.partition("=")
    key = key.strip()
    if not eq or not key:
        raise ScenarioError(f"--set {item!r}: expected dotted.key=value")
    parts = key.split(".")
    if any(not p for p in parts):
        raise ScenarioError(f"--set {item!r}: empty component in {key!r}")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as e:
        raise ScenarioError(f"--set {key}: value {raw!r} is not a YAML scalar ({e})") from None
    return parts, value


def set_path(data: Any, parts: Sequence[str], value: Any, key: str) -> None:
    """Set `value` at `parts` inside nested dicts/lists (creates missing mapping keys)."""
    node = data
    for depth, p in enumerate(parts):
        last = depth == len(parts) - 1
        where = ".".join(parts[: depth + 1])
        if isinstance(node, list):
            if not p.isdigit() or int(p) >= len(node):
                raise ScenarioError(
                    f"--set {key}: {where}: index {p!r} out of range (list of {len(node)})"
                )
            if last:
                node[int(p)] = value
            else:
                node = node[int(p)]
        elif isinstance(node, dict):
            if last:
                node[p] = value
            else:
                if node.get(p) is None:
                    node[p] = {}
                node = node[p]
        else:
            raise ScenarioError(f"--set {key}: {where}: cannot index into {type(node).__name__}")


def apply_overrides(data: Mapping[str, Any], sets: Sequence[str]) -> dict[str, Any]:
    """A deep copy of `data` with every `dotted.key=value` applied in order."""
    import copy

    out = copy.deepcopy(dict(data))
    for item in sets:
        parts, value = parse_set(item)
        set_path(out, parts, value, ".".join(parts))
    return out


# --- loading --------------------------------------------------------------------------


def builtin_scenarios() -> dict[str, Path]:
    """Built-in library: name (file stem) → path."""
    return {p.stem: p for p in sorted(BUILTIN_DIR.glob("*.yaml"))}


def resolve_source(source: str | Path) -> Path:
    p = Path(source)
    if p.suffix in (".yaml", ".yml", ".json") or p.exists():
        if not p.exists():
            raise ScenarioError(f"{p}: no such scenario file")
        return p
    lib = builtin_scenarios()
    if str(source) in lib:
        return lib[str(source)]
    raise ScenarioError(f"scenario {str(source)!r}: not a file nor a built-in ({sorted(lib)})")


def read_yaml(path: Path) -> Any:
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as e:
        raise ScenarioError(f"{path}: not valid YAML ({e})") from None


def load_scenario(source: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """A scenario from a file path or a built-in name, with `--set` overrides applied.

    Overrides act on the file's own data before validation, so `"1.5 deg"`-style
    values are allowed in them too. Raises ScenarioError naming each bad field.
    """
    path = resolve_source(source)
    data = read_yaml(path)
    if not isinstance(data, Mapping):
        raise ScenarioError(f"{path}: expected a mapping at the top level")
    if overrides:
        data = apply_overrides(data, overrides)
    return Scenario.from_data(data, source=str(path))
