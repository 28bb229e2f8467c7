import math

import pytest

from hil.campaign import Campaign, CampaignError, expand, load_campaign
from hil.campaign.expand import seeds_for, sweep_points

BASE = {
    "name": "c",
    "scenarios": ["balance", "lateral_disturbance"],
    "controllers": ["pid", {"name": "ribtc", "initial_values": "simulation"}],
    "set": ["duration=12"],
    "sweep": {"initial.theta": ["1 deg", "2 deg"]},
    "repetitions": 2,
}


def test_matrix_expansion_is_complete_and_deterministic():
    specs = expand(Campaign.from_data(BASE))
    assert len(specs) == 2 * 2 * 2 * 2
    assert [s.run_id for s in specs] == [s.run_id for s in expand(Campaign.from_data(BASE))]
    assert len({s.run_id for s in specs}) == len(specs)
    first = specs[0]
    assert first.scenario.duration == 12.0
    assert first.controller == "pid"
    assert first.scenario.controller.initial_values is None
    assert first.scenario.initial.theta == pytest.approx(math.radians(1.0))
    assert first.params == {"initial.theta": "1 deg"}
    # Seeds: the scenario's own, then consecutive; recorded in the spec and the scenario.
    assert [s.seed for s in specs[:2]] == [1, 2]
    assert all(s.scenario.seed == s.seed for s in specs)
    ribtc = [s for s in specs if s.controller == "ribtc"]
    assert all(s.scenario.controller.initial_values == "simulation" for s in ribtc)


def test_explicit_seeds_and_sweep_product():
    c = Campaign.from_data(
        {**BASE, "repetitions": 1, "seeds": [7, 9], "sweep": {"seed": [0], "duration": [3, 4]}}
    )
    assert sweep_points(c) == [{"seed": 0, "duration": 3}, {"seed": 0, "duration": 4}]
    assert seeds_for(c, 123) == [7, 9]


def test_criteria_override_replace_drop_add():
    c = Campaign.from_data(
        {
            **BASE,
            "criteria": {
                "drop": ["lean_rmse_deg"],
                "add": [{"metric": "effort_peak", "op": "<=", "limit": 0.9}],
            },
        }
    )
    crit = expand(c)[0].scenario.criteria
    metrics = [k.metric for k in crit]
    assert "lean_rmse_deg" not in metrics and metrics[-1] == "effort_peak"
    c2 = Campaign.from_data(
        {**BASE, "criteria": {"replace": [{"metric": "fell", "op": "==", "limit": False}]}}
    )
    assert [k.metric for k in expand(c2)[0].scenario.criteria] == ["fell"]


@pytest.mark.parametrize(
    ("patch", "fragment"),
    [
        ({"controllers": ["lqr"]}, "controllers.0.name: controller 'lqr' unknown"),
        ({"scenarios": ["nope"]}, "scenarios.0: "),
        ({"seeds": [1], "repetitions": 3}, "repetitions: give either"),
        ({"kind": "envelope"}, "envelope: an envelope campaign needs"),
        ({"sweep": {"duration": []}}, "sweep: Value error"),
        ({"backend": "usb"}, "backend: Input should be"),
        ({"colour": 1}, "colour: Extra inputs"),
    ],
)
def test_invalid_campaigns_name_the_field(patch, fragment):
    data = {**BASE, **patch}
    try:
        Campaign.from_data(data)
    except CampaignError as e:
        msg = str(e)
        assert fragment.replace("Value error", "").split(": ")[0] in msg, msg
        return
    pytest.fail("accepted")


def test_sweep_value_invalid_for_scenario_names_it():
    c = Campaign.from_data({**BASE, "sweep": {"duration": [-1]}})
    with pytest.raises(CampaignError, match="duration"):
        expand(c)


def test_envelope_validation():
    env = {"parameter": "events.0.magnitude", "low": 5, "high": 1, "tolerance": 0.1}
    with pytest.raises(CampaignError, match=r"envelope\.high: must exceed low"):
        Campaign.from_data({**BASE, "kind": "envelope", "envelope": env})


def test_builtins_load_and_paper_is_3x5():
    paper = load_campaign("paper")
    specs = expand(paper)
    assert len(specs) == 15
    assert {s.controller for s in specs} == {"pid", "fuzzy", "tsfuzzy", "elman", "ribtc"}
    assert paper.comparison_spec().reference["ribtc"] == pytest.approx(0.3438)
    for name in ("push_envelope", "lean_envelope"):
        assert load_campaign(name).kind == "envelope"


def test_scoped_set_reaches_one_scenario_only():
    c = Campaign.from_data(
        {**BASE, "set": ["duration=3", "lateral_disturbance:events.0.start=1.5"]}
    )
    specs = expand(c)
    lat = [s for s in specs if s.scenario.name == "lateral_disturbance"]
    bal = [s for s in specs if s.scenario.name == "balance"]
    assert lat and all(s.scenario.events[0].start == 1.5 for s in lat)
    assert bal and all(s.scenario.duration == 3.0 and not s.scenario.events for s in bal)
    with pytest.raises(CampaignError, match=r"set\.1: scope 'moving_balance' is none"):
        Campaign.from_data({**BASE, "set": ["duration=3", "moving_balance:duration=2"]})
    # Unscoped, the push at 11 s would be past the end of a 3 s run.
    with pytest.raises(CampaignError, match=r"events\.0\.start"):
        expand(Campaign.from_data({**BASE, "set": ["duration=3"]}))
