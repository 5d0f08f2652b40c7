"""The sweep's plan: --set and its errors, the product of the axes, the seeds."""

from __future__ import annotations

import pytest

from coopsense.cli.sweep.grid import (
    Plan,
    SweepError,
    axes_from_table,
    field_problem,
    label,
    parse_filters,
    parse_set,
    plan_missions,
    seed_range,
)
from coopsense.protocol.scenario import FILTERS, Scenario
from tests.cli.sweep.conftest import tiny_plan


def refused(text: str) -> str:
    with pytest.raises(SweepError) as caught:
        plan_missions(tiny_plan(text))
    message = str(caught.value)
    assert "\n" not in message
    return message


def test_set_reads_json_values_and_plain_strings() -> None:
    assert parse_set("radio.loss=0,0.1,0.3").values == (0, 0.1, 0.3)
    assert parse_set("sensors.start_corner=[-3,-3],[-2,-3]").values == ([-3, -3], [-2, -3])
    assert parse_set("radio.loss.model=bernoulli, distance").values == ("bernoulli", "distance")
    assert parse_set("sensors.count=10").origin == "--set sensors.count=10"


@pytest.mark.parametrize("text", ["radio.loss", "=1,2", "sensors.count=", "sensors.count=1,,2"])
def test_a_set_that_is_not_field_equals_values_is_refused(text: str) -> None:
    assert refused(text).startswith(f"--set {text}: ")


def test_an_unknown_field_is_named_with_the_nearest_one() -> None:
    assert refused("sensors.cout=10") == (
        "--set sensors.cout=10: sensors has no field cout (did you mean sensors.count?)"
    )
    assert refused("sensor.count=10").startswith("--set sensor.count=10: the scenario has no field")
    assert refused("sensors.count.x=1") == (
        "--set sensors.count.x=1: sensors.count is a value, it has no field x"
    )


@pytest.mark.parametrize("field", ["seed", "consensus.maps", "consensus.user_filters"])
def test_fields_with_options_of_their_own_are_refused(field: str) -> None:
    message = refused(f"{field}=1,2")
    assert message.startswith(f"--set {field}=1,2: ")
    assert "--" in message.split(": ", 1)[1]  # it names the option to use


def test_a_value_out_of_range_names_the_set_and_the_value() -> None:
    message = refused("sensors.count=2,0")
    assert message.startswith("--set sensors.count=2,0: 0: ")
    assert "greater than or equal to 1" in message
    assert refused("radio.loss=0,1.5").startswith("--set radio.loss=0,1.5: 1.5: ")
    assert refused("sensors.count=2,abc").startswith("--set sensors.count=2,abc: abc: ")


def test_a_combination_the_model_refuses_names_every_set_of_the_point() -> None:
    plan = tiny_plan("sensors.start_spacing=0.8,0.3", "sensors.start_jitter=0.1")
    with pytest.raises(SweepError) as caught:
        plan_missions(plan)
    message = str(caught.value)
    assert message.startswith(
        "--set sensors.start_spacing=0.3 with --set sensors.start_jitter=0.1: "
    )
    assert "collision_distance" in message


def test_a_rule_of_the_whole_scenario_names_the_set_it_is_about() -> None:
    plan = tiny_plan("sensors.count=3,4", "consensus.c2w=0.001,0.003")
    with pytest.raises(SweepError) as caught:
        plan_missions(plan)
    assert str(caught.value) == (
        "--set consensus.c2w=0.003: consensus.c2w = 0.003 is outside bound (24): "
        "0 < c_2^w < c_v / r_s^2 = 0.0025"
    )


def test_a_value_given_twice_is_refused() -> None:
    assert refused("sensors.count=3,3") == "--set sensors.count=3,3: 3 is given twice"


def test_missions_are_the_product_of_the_axes_times_the_seeds_in_order() -> None:
    plan = tiny_plan("sensors.count=3,4", "radio.loss=0,0.2", seeds=3)
    missions = plan_missions(plan)
    assert [m.index for m in missions] == list(range(12))
    points = [(m.point, dict(m.params), m.seed) for m in missions]
    expected = [
        (p, {"sensors.count": c, "radio.loss": loss}, s)
        for p, (c, loss) in enumerate([(3, 0.0), (3, 0.2), (4, 0.0), (4, 0.2)])
        for s in range(3)
    ]
    assert points == expected
    for m in missions:
        assert m.scenario.seed == m.seed
        assert m.scenario.sensors.count == dict(m.params)["sensors.count"]
        assert m.scenario.radio.loss.p == dict(m.params)["radio.loss"]
    assert label(missions[5]) == "mission 5 (sensors.count=3, radio.loss=0.2, seed 2)"


def test_radio_loss_alone_is_the_bernoulli_probability() -> None:
    lossy, lossless = plan_missions(tiny_plan("radio.loss=0.3,0", seeds=1))
    assert lossy.scenario.radio.loss.model == "bernoulli"
    assert lossy.scenario.radio.loss.p == 0.3
    assert lossless.scenario.radio.loss.p == 0.0
    # a scenario's own loss model is kept
    base = Scenario.model_validate({"radio": {"loss": {"model": "distance", "p": 0.5}}})
    (m,) = plan_missions(Plan(base, (parse_set("radio.loss=0.1"),), (0,)))
    assert (m.scenario.radio.loss.model, m.scenario.radio.loss.p) == ("distance", 0.1)


def test_the_columns_hold_the_values_the_scenario_validated() -> None:
    (m,) = plan_missions(tiny_plan('sensors.count="5"', seeds=1))
    assert m.params == (("sensors.count", 5),)


def test_no_axes_is_one_point() -> None:
    missions = plan_missions(tiny_plan(seeds=4))
    assert [(m.point, m.params, m.seed) for m in missions] == [(0, (), s) for s in range(4)]


def test_a_sweep_file_table_flattens_to_dotted_fields() -> None:
    axes = axes_from_table(
        {"radio.loss": [0, 0.1], "sensors": {"count": [3, 4]}, "radio": {"loss": {"p": 0.2}}},
        "sweep file s.toml: set",
    )
    assert [(a.field, a.values) for a in axes] == [
        ("radio.loss", (0, 0.1)),
        ("sensors.count", (3, 4)),
        ("radio.loss.p", (0.2,)),
    ]
    assert axes[1].origin == "sweep file s.toml: set.sensors.count"


def test_field_problem_accepts_every_field_of_the_model() -> None:
    assert field_problem("consensus.push_tolerance") is None
    assert field_problem("radio.loss.p_good_to_bad") is None
    assert field_problem("radio") is None
    assert field_problem("radio.los") == "radio has no field los (did you mean radio.loss?)"


def test_seed_ranges_and_maps() -> None:
    assert seed_range(5, 3) == (5, 6, 7)
    with pytest.raises(SweepError, match="--seeds 2: from seed"):
        seed_range(2**63 - 1, 2)
    assert parse_filters("all") == FILTERS
    assert parse_filters("design2,stream") == ("stream", "design2")
    with pytest.raises(SweepError, match=r"^--maps bogus: name stream"):
        parse_filters("bogus")


def test_a_plan_reads_back_from_its_json() -> None:
    plan = tiny_plan("radio.loss=0,0.1", seeds=3)
    again = Plan.from_json(plan.as_json())
    assert again == plan
    assert plan_missions(again) == plan_missions(plan)
