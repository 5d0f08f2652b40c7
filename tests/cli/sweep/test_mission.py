"""One mission of a sweep: measured from the reference, or a row with its error."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import coopsense
from coopsense.cli.sweep.grid import Plan, plan_missions
from coopsense.cli.sweep.mission import Outcome, run_mission
from coopsense.protocol.scenario import Scenario
from tests.cli.sweep.conftest import TINY, ending_filter, tiny_plan


def test_a_mission_measures_every_map_against_the_centre() -> None:
    (mission,) = plan_missions(tiny_plan("radio.loss=0.2", seeds=1, filters=("stream", "ratio")))
    outcome = run_mission(mission)
    assert outcome.error is None
    assert list(outcome.maps) == ["stream", "ratio-weighted", "ratio-normal", "centralized"]
    # the same mission through the public API, measured here
    result = coopsense.simulate(mission.scenario, maps=["stream", "ratio"])
    observed = result.observed
    centre = float(coopsense.rmse(result.centralized, mission.scenario, observed))
    for name in ("stream", "ratio-weighted"):
        rmse = coopsense.rmse(result.maps[name], mission.scenario, observed)
        assert outcome.maps[name]["rmse"] == float(np.mean(rmse))
        assert outcome.maps[name]["rmse_worst"] == float(np.max(rmse))
        assert outcome.maps[name]["rmse_ratio"] == float(np.mean(rmse)) / centre
    assert outcome.maps["centralized"]["rmse_ratio"] == 1.0
    assert outcome.flock["largest_component"] == 1.0
    q = result.trajectory
    gaps = np.linalg.norm(q[:, :, None, :] - q[:, None, :, :], axis=-1)
    gaps[:, np.arange(4), np.arange(4)] = np.inf
    # the metric is taken before each tick's step: every position but the last
    assert outcome.flock["min_distance"] == float(gaps[:-1].min())
    assert outcome.seconds > 0


def test_an_outcome_reads_back_from_json_to_the_bit() -> None:
    (mission,) = plan_missions(tiny_plan(seeds=1))
    outcome = run_mission(mission)
    again = Outcome.from_json(json.loads(json.dumps(outcome.as_json())))
    assert again == outcome


def test_a_mission_that_raises_is_an_outcome_with_its_error(tmp_path: Path) -> None:
    spec = ending_filter(tmp_path, 4, "sys.exit(3)")
    data = {**TINY, "consensus": {"user_filters": [spec]}}
    plan = Plan(Scenario.model_validate(data), seeds=(0,), filters=("stream",))
    (mission,) = plan_missions(plan)
    outcome = run_mission(mission)
    assert outcome.error == "SystemExit: 3"
    assert outcome.maps == {}
