"""The built-in ratio filter (DESIGN.md §3.3) as a `SensorFilter`: the interface carries it.

A sensor node runs the built-in ratio filter through blocks of its own in the round frame, and
the reference runs it vectorised over the swarm. `RatioFilter` is the same filter written
against the interface a user's filter has, and nothing more: the same maths
(`agents.tick_filters.RatioRows`, for a group of one sensor) on the same inputs in the same
order, so in lockstep its
map equals the built-in `ratio-weighted` to the last bit, in the reference and in the
emulator (`RatioNormalFilter`: `ratio-normal`). Run it as any user filter: `--filter
ratio_via_interface` (an entry point of ours; `ratio_normal_via_interface` the other) or
`--filter path/to/interface_ratio.py:RatioFilter`.

What the interface does not hand over, the filter sends itself: its radio degree |N_i|, which
the Metropolis weights of eq 27 need from every neighbour, rides in its frame beside its mass,
and a frame always speaks of one cell at least so that the degree arrives (a cell with no mass
adds a zero term, as the built-in's dense zero row does).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

import numpy as np

from coopsense.agents.filter_api import FloatArray, Frame, IntArray, SensorFilter
from coopsense.agents.fusion import TemporalFusion
from coopsense.agents.interface_paper import _table
from coopsense.agents.tick_filters import RatioRows
from coopsense.protocol.frames import RoundFrame
from coopsense.protocol.scenario import Scenario

_SOME_CELL = np.zeros(1, dtype=np.int64)  # what a frame with no mass speaks of, for its degree
_NONE = np.zeros(0, dtype=np.int64)


class RatioFilter(SensorFilter):
    """Ratio consensus each tick, fused over time by eq 30 (the weighted update)."""

    ARRAYS: ClassVar[Mapping[str, int]] = {"mass": 2, "degree": 1}

    def __init__(self, scenario: Scenario, sensor_id: int) -> None:
        super().__init__(scenario, sensor_id)
        self.fusion = TemporalFusion(self.n_cells)
        self.readings: tuple[IntArray, FloatArray, FloatArray] = (_NONE, np.zeros(0), np.zeros(0))
        self.ratio = self._rows(_NONE)
        self.heard: list[tuple[int, IntArray, FloatArray, int]] = []

    def _rows(self, neighbours: IntArray) -> RatioRows:
        cells, values, variances = self.readings
        k = len(neighbours)
        return RatioRows(
            self.scenario.sensors.count, self.n_cells, 1, np.zeros(len(cells), dtype=np.int64),
            cells.astype(np.int64), values, variances, np.zeros(k, dtype=np.int64),
            neighbours.astype(np.int64),
        )  # fmt: skip

    def sense(self, tick: int, cells: IntArray, values: FloatArray, variances: FloatArray) -> None:
        self.readings = (cells, values, variances)

    def begin_tick(self, tick: int, neighbours: IntArray) -> None:
        self.ratio = self._rows(neighbours)

    def frame(self, tick: int, round_: int) -> Frame:
        state = self.ratio.consensus.state[0]
        held = np.flatnonzero(state[:, 1] > 0)
        cells = held if len(held) else _SOME_CELL
        degree = np.full(len(cells), self.ratio.consensus.degree[0])
        return cells, {"mass": state[cells], "degree": degree}

    def receive(self, sender: int, cells: IntArray, arrays: Mapping[str, FloatArray]) -> None:
        self.heard.append((sender, cells, arrays["mass"], int(arrays["degree"][0])))

    def end_round(self, tick: int, round_: int) -> None:
        """One step over the neighbours heard, one dense row each, as a node's built-in does."""
        got, self.heard = self.heard, []
        frames = _table(
            RoundFrame, np.array([s for s, _, _, _ in got], dtype=np.int64),
            {"ratio.cells": [c for _, c, _, _ in got], "ratio.state": [m for _, _, m, _ in got]},
            np.array([d for _, _, _, d in got], dtype=np.int64),
        )  # fmt: skip
        k = len(got)
        self.ratio.step(frames, np.zeros(k, dtype=np.int64), np.arange(k, dtype=np.int64))

    def end_tick(self, tick: int) -> None:
        estimate, confidence = self.ratio.results()
        has = np.flatnonzero(confidence[0] > 0)
        self.fusion.update(has, estimate[0, has], confidence[0, has])

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        return self.fusion.weighted(), self.fusion.confidence()


class RatioNormalFilter(RatioFilter):
    """The same ratio consensus, fused over time by the plain running mean."""

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        return self.fusion.normal(), self.fusion.confidence()
