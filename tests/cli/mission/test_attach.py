"""The scenario a command attaches with: the swarm's, checked against what the user gave (pure;
the world's answer over Zenoh is in tests/cli/commands/test_view.py and test_watch.py)."""

from __future__ import annotations

import pytest

from coopsense.cli.mission.attach import (
    Given,
    ScenarioMismatchError,
    first_difference,
    has_sensors,
    settle,
)
from coopsense.protocol.scenario import Scenario

THEIRS = Scenario.model_validate({"seed": 4, "sensors": {"count": 8}})


def test_first_difference_names_the_dotted_field() -> None:
    a = {"seed": 1, "sensors": {"count": 8, "comm_range": 1.2}}
    assert first_difference(a, a) is None
    assert first_difference(a, {**a, "sensors": {"count": 20, "comm_range": 1.2}}) == (
        "sensors.count"
    )
    assert first_difference(a, {"sensors": a["sensors"]}) == "seed"  # one lacks it


def test_nothing_given_attaches_with_the_swarms_scenario() -> None:
    assert settle(Given(Scenario()), THEIRS, "w2") is THEIRS


def test_without_a_world_the_given_scenario_stands() -> None:
    mine = Scenario.model_validate({"sensors": {"count": 3}})
    assert settle(Given(mine, "--scenario s.toml", None), None, "w2") is mine
    assert settle(Given(Scenario()), None, "w2") == Scenario()  # the paper's


def test_a_scenario_file_that_disagrees_is_refused_naming_the_field() -> None:
    mine = Scenario.model_validate({"seed": 4, "sensors": {"count": 20}})
    with pytest.raises(ScenarioMismatchError) as err:
        settle(Given(mine, "--scenario my.toml", None), THEIRS, "w2")
    said = str(err.value)
    assert said.startswith("--scenario my.toml: sensors.count is 20 there")
    assert "swarm w2 runs sensors.count = 8" in said
    assert "\n" not in said


def test_the_same_scenario_given_is_taken() -> None:
    same = Scenario.model_validate(THEIRS.model_dump(mode="json"))
    assert settle(Given(same, "--scenario same.json", None), THEIRS, "w2") == THEIRS


def test_a_seed_alone_is_checked_alone() -> None:
    # the rest of the paper scenario differs from the swarm's: only the seed was given
    assert settle(Given(Scenario(seed=4), "--seed 4", ("seed",)), THEIRS, "w2") is THEIRS
    with pytest.raises(ScenarioMismatchError, match="--seed 5: seed is 5 there"):
        settle(Given(Scenario(seed=5), "--seed 5", ("seed",)), THEIRS, "w2")


def test_the_sensors_a_swarm_has_are_said_as_ranges() -> None:
    assert has_sensors(THEIRS) == "sensors 0-7"
