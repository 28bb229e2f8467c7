import itertools
import math
from pathlib import Path

import pytest
import yaml

from hil.scenario import (
    Scenario,
    ScenarioError,
    apply_overrides,
    builtin_scenarios,
    load_scenario,
)
from plant_emulator.events import LateralPush, SensorOffset

BASE = {
    "name": "t",
    "initial": {"theta": "1.5 deg"},
    "duration": "20 s",
    "sensors": {"profile": "rig-like", "overrides": {"incl_bias": "0.2 deg"}},
    "plant": {"params": {"body": {"m_G": "18 kg"}}},
    "events": [
        {"kind": "lateral_push", "start": "11 s", "magnitude": "3 N*m", "duration": "50 ms"},
        {"kind": "sensor_offset", "sensor": "gyro", "offset": "1 deg/s", "start": 1},
    ],
    "controller": {"name": "ribtc", "initial_values": "experimental", "params": {"k1": 0.8}},
    "criteria": [{"metric": "lean_rmse_deg", "op": "<=", "limit": 0.5}],
}


def write(tmp_path: Path, data: dict) -> Path:
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_units_become_si(tmp_path):
    s = load_scenario(write(tmp_path, BASE))
    assert s.initial.theta == pytest.approx(math.radians(1.5))
    assert s.duration == 20.0
    assert s.plant_params().body.m_G == 18.0
    assert s.sensor_profile().incl_bias == pytest.approx(math.radians(0.2))
    push, off = s.events
    assert isinstance(push, LateralPush) and push.duration == pytest.approx(0.05)
    assert isinstance(off, SensorOffset) and off.offset == pytest.approx(math.radians(1.0))
    assert s.ticks == round(20.0 / s.dt)


def test_ribtc_set_is_sent_first():
    s = Scenario.from_data({**BASE, "controller": {**BASE["controller"], "params": {"k1": 2}}})
    assert s.controller.param_settings() == [(8, 1.0), (0, 2.0)]


def test_round_trip_through_plain_data():
    s = Scenario.from_data(BASE)
    assert Scenario.from_data(s.to_data()) == s


def test_make_plant_starts_at_initial_state():
    s = Scenario.from_data({**BASE, "initial": {"theta": "2 deg", "x": "10 cm"}})
    st = s.make_plant().state
    assert st.theta == pytest.approx(math.radians(2))
    assert st.x == pytest.approx(0.1)


@pytest.mark.parametrize(
    ("override", "path", "rule"),
    [
        ("colour=red", "colour", "Extra inputs are not permitted"),
        ("initial.theta=100 cm", "initial.theta", "dimension [length]"),
        ("duration=-1", "duration", "greater than 0"),
        ("controller.name=lqr", "controller.name", "unknown"),
        ("controller.params.zeta=1", "controller.params.zeta", "no parameter 'zeta'"),
        ("events.0.kind=meteor", "events.0", "does not match any of the expected tags"),
        ("events.0.start=25", "events.0.start", "after the end of the run"),
        ("plant.params.body.m_G=3 m", "plant.params.body.m_G", "expected [mass]"),
        ("plant.params.motor.R=-1", "plant.params.motor.R", "greater than 0"),
        ("sensors.profile=perfect", "sensors.profile", "unknown"),
        ("initial.theta=40 deg", "initial.theta", "fall_angle"),
        ("criteria.0.op=~", "criteria.0.op", "Input should be"),
        ("controller.initial_values=lucky", "controller.initial_values", "Input should be"),
    ],
)
def test_invalid_files_name_field_and_rule(tmp_path, override, path, rule):
    with pytest.raises(ScenarioError) as e:
        load_scenario(write(tmp_path, BASE), [override])
    msg = str(e.value)
    assert f"  {path}: " in msg, msg
    assert rule in msg, msg


def test_initial_values_only_for_ribtc():
    with pytest.raises(ScenarioError, match=r"controller\.initial_values: only ribtc"):
        Scenario.from_data({**BASE, "controller": {"name": "pid", "initial_values": "simulation"}})


def test_lean_limit_is_an_angle_within_the_firmware_range():
    sc = Scenario.from_data({**BASE, "controller": {"name": "pid", "lean_limit": "45 deg"}})
    assert sc.controller.lean_limit == pytest.approx(math.radians(45))
    with pytest.raises(ScenarioError, match=r"controller\.lean_limit"):
        Scenario.from_data({**BASE, "controller": {"name": "pid", "lean_limit": "120 deg"}})
    with pytest.raises(ScenarioError, match=r"controller\.lean_limit"):
        Scenario.from_data({**BASE, "controller": {"name": "pid", "lean_limit": "10 cm"}})


def test_no_criteria_is_refused():
    with pytest.raises(ScenarioError, match="criteria"):
        Scenario.from_data({**BASE, "criteria": []})


def test_overrides_with_list_indices_and_yaml_scalars(tmp_path):
    s = load_scenario(
        write(tmp_path, BASE), ["events.0.magnitude=2", "seed=42", "controller.params.k1=1.5"]
    )
    assert s.events[0].magnitude == 2.0
    assert s.seed == 42
    assert dict(s.controller.params) == {"k1": 1.5}
    # Overrides on a loaded scenario re-validate too.
    assert s.with_overrides(["duration=12 s"]).duration == 12.0
    with pytest.raises(ScenarioError, match=r"events\.0\.start"):
        s.with_overrides(["duration=10"])


@pytest.mark.parametrize("bad", ["noequals", "=3", "a..b=1", "events.9.start=1", "name.x=1"])
def test_bad_override_syntax(bad):
    with pytest.raises(ScenarioError, match="--set"):
        apply_overrides(BASE, [bad])


def test_position_profile_trapezoid():
    s = Scenario.from_data(
        {
            **BASE,
            "events": [],
            "reference": {
                "position": {
                    "target": "100 cm",
                    "start": "1 s",
                    "max_speed": "50 cm/s",
                    "max_accel": "50 cm/s**2",
                }
            },
        }
    )
    pos = s.reference.position
    assert pos is not None
    # 1 m at 0.5 m/s, 0.5 m/s²: 1 s up, 1 s cruise, 1 s down -> arrives at 4 s.
    assert pos.end_time(0.0) == pytest.approx(4.0)
    assert s.x_ref(0.5) == 0.0
    assert s.x_ref(2.0) == pytest.approx(0.25)
    assert s.x_ref(3.0) == pytest.approx(0.75)
    assert s.x_ref(4.0) == pytest.approx(1.0)
    assert s.x_ref(15.0) == 1.0
    xs = [s.x_ref(1.0 + 0.01 * k) for k in range(400)]
    assert all(b >= a for a, b in itertools.pairwise(xs))  # monotone, no jumps
    assert max(b - a for a, b in itertools.pairwise(xs)) <= 0.5 * 0.01 + 1e-12


def test_short_move_is_a_triangle():
    s = Scenario.from_data(
        {**BASE, "events": [], "reference": {"position": {"target": -0.1, "max_speed": 1.0}}}
    )
    pos = s.reference.position
    assert pos is not None
    t_end = pos.end_time(0.0)
    assert t_end == pytest.approx(2 * math.sqrt(0.1 / 0.5))
    assert s.x_ref(t_end / 2) == pytest.approx(-0.05)


def test_every_builtin_validates_and_is_named_after_its_file():
    lib = builtin_scenarios()
    assert {"balance", "lateral_disturbance", "moving_balance"} <= set(lib)
    for name in lib:
        s = load_scenario(name)
        assert s.name == name
        assert s.criteria and s.description


def test_unknown_source():
    with pytest.raises(ScenarioError, match="not a file nor a built-in"):
        load_scenario("no_such_scenario")
