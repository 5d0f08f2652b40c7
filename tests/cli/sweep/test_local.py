"""Missions in worker processes on this machine: the same outcomes as in this process, and a
worker that dies is its mission's row while the sweep goes on."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from coopsense.cli.sweep.grid import Plan, parse_set, plan_missions
from coopsense.cli.sweep.local import LocalPool, in_process
from coopsense.cli.sweep.mission import Outcome
from coopsense.protocol.scenario import FILTERS, Scenario
from tests.cli.sweep.conftest import TINY, ending_filter


def without_seconds(outcome: Outcome) -> Outcome:
    return dataclasses.replace(outcome, seconds=0.0)


@pytest.mark.slow
def test_workers_give_what_this_process_gives_and_survive_a_death(tmp_path: Path) -> None:
    """Costs about 2 s: a worker spawned, and again after it died; 3 tiny missions."""
    dies = ending_filter(tmp_path, 3, "os._exit(9)")
    exits = ending_filter(tmp_path, 5, "sys.exit(3)")
    scenario = Scenario.model_validate({**TINY, "consensus": {"user_filters": [dies, exits]}})
    plan = Plan(scenario, (parse_set("sensors.count=3,4,5"),), seeds=(0,), filters=FILTERS)
    missions = plan_missions(plan)
    runs = LocalPool(1)(missions)
    try:
        outcomes = {o.mission: o for o in runs}
    finally:
        runs.close()
    assert sorted(outcomes) == [0, 1, 2]
    # 3 sensors: the filter ends the worker process; a fresh one runs the rest
    assert outcomes[0].error == "its worker process died (exit code 9)"
    assert outcomes[1].error is None
    assert outcomes[2].error == "SystemExit: 3"  # 5 sensors: the filter raises SystemExit
    (here,) = in_process(missions[1:2])
    assert without_seconds(outcomes[1]) == without_seconds(here)
    assert {"Ending3", "Ending5", "stream", "design2-weighted"} <= set(outcomes[1].maps)
