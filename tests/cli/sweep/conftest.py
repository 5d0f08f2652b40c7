"""Tiny missions for the sweep's tests: a few sensors, a few ticks, a small grid."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from coopsense.cli.sweep.grid import Plan, parse_set
from coopsense.protocol.scenario import Scenario

# 4 sensors on a 7 x 7 grid over [-3, 3]^2 for 10 ticks: about 0.05 s a mission with the
# streaming filter alone, 0.2 s with every filter
TINY: dict[str, Any] = {
    "name": "tiny",
    "ticks": 10,
    "grid": {"x_min": -3, "x_max": 3, "y_min": -3, "y_max": 3, "cells_x": 7, "cells_y": 7},
    "sensors": {"count": 4, "start_corner": [-3, -3]},
}


def tiny_plan(*sets: str, seeds: int = 2, filters: tuple[str, ...] = ("stream",)) -> Plan:
    """A plan of tiny missions: the `--set`s given, `seeds` seeds from 0."""
    return Plan(
        scenario=Scenario.model_validate(TINY),
        axes=tuple(parse_set(s) for s in sets),
        seeds=tuple(range(seeds)),
        filters=filters,
    )


@pytest.fixture
def tiny() -> Scenario:
    return Scenario.model_validate(TINY)


# A user filter that ends its mission when the scenario has `count` sensors: `sys.exit` (an
# exception no filter guard catches) or `os._exit` (the whole process, at once).
ENDING_FILTER = """
import os
import sys

import numpy as np

from coopsense import SensorFilter


class Ending{count}(SensorFilter):
    def sense(self, tick, cells, values, variances):
        if self.scenario.sensors.count == {count}:
            {ending}

    def frame(self, tick, round_):
        return np.zeros(0, dtype=np.int64), {{}}

    def receive(self, sender, cells, arrays):
        pass

    def estimate(self):
        return np.full(self.n_cells, np.nan), np.zeros(self.n_cells)
"""


def ending_filter(folder: Path, count: int, ending: str) -> str:
    """The spec (`path.py:EndingN`, N = `count`) of a filter that runs `ending`
    (`sys.exit(3)`, `os._exit(9)`) in missions of `count` sensors."""
    path = folder / f"ending_{count}.py"
    path.write_text(ENDING_FILTER.format(count=count, ending=ending), encoding="utf-8")
    return f"{path}:Ending{count}"
