"""A gossip average: a user filter for coopsense, in one file.

Each sensor keeps, per cell, the information-weighted sums a = sum m / V and b = sum 1 / V of
what it holds; each round it sends them over the cells where it holds anything and replaces
its own by the mean over itself and the neighbours it heard there. Its map is a / b.

    coopsense run --filter examples/gossip_filter.py:Gossip --ticks 200
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from coopsense import Scenario, SensorFilter

Floats = NDArray[np.float64]


class Gossip(SensorFilter):
    """Per cell, the mean of (a, b) over itself and the neighbours heard, every round."""

    ARRAYS: ClassVar[Mapping[str, int]] = {"ab": 2}  # one row per cell sent: (a, b)

    def __init__(self, scenario: Scenario, sensor_id: int) -> None:
        super().__init__(scenario, sensor_id)
        self.ab = np.zeros((self.n_cells, 2))  # what it holds: (a, b) per cell
        self.total = np.zeros((self.n_cells, 2))  # this round: its own and those heard
        self.count = np.zeros(self.n_cells)

    def sense(self, tick: int, cells: NDArray[np.int64], values: Floats, variances: Floats) -> None:
        self.ab[cells, 0] += values / variances
        self.ab[cells, 1] += 1.0 / variances

    def frame(self, tick: int, round_: int) -> tuple[NDArray[np.int64], Mapping[str, Floats]]:
        cells = np.flatnonzero(self.ab[:, 1] > 0)
        self.total, self.count = self.ab.copy(), (self.ab[:, 1] > 0).astype(np.float64)
        return cells, {"ab": self.ab[cells]}

    def receive(self, sender: int, cells: NDArray[np.int64], arrays: Mapping[str, Floats]) -> None:
        self.total[cells] += arrays["ab"]
        self.count[cells] += 1.0

    def end_round(self, tick: int, round_: int) -> None:
        held = self.count > 0
        self.ab[held] = self.total[held] / self.count[held, None]

    def estimate(self) -> tuple[Floats, Floats]:
        a, b = self.ab[:, 0], self.ab[:, 1]
        known = b > 0
        return np.where(known, a / np.where(known, b, 1.0), np.nan), b.copy()
