"""The built-in ratio filter (DESIGN.md §3.3) as a `SensorFilter`: the interface carries it.

A sensor node runs the built-in ratio filter through blocks of its own in the round frame, and
the reference runs it vectorised over the swarm. `RatioFilter` is the same filter written
against the interface a user's filter has, and nothing more: the same consensus step
(`agents.filters.RatioConsensus`) on the same inputs in the same order, so in lockstep its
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
from coopsense.agents.filters import RatioConsensus
from coopsense.agents.fusion import TemporalFusion
from coopsense.protocol.scenario import Scenario

_SOME_CELL = np.zeros(1, dtype=np.int64)  # what a frame with no mass speaks of, for its degree


class RatioFilter(SensorFilter):
    """Ratio consensus each tick, fused over time by eq 30 (the weighted update)."""

    ARRAYS: ClassVar[Mapping[str, int]] = {"mass": 2, "degree": 1}

    def __init__(self, scenario: Scenario, sensor_id: int) -> None:
        super().__init__(scenario, sensor_id)
        self.fusion = TemporalFusion(self.n_cells)
        self.tick_mass = np.zeros((1, self.n_cells, 2))
        self.consensus = RatioConsensus(self.tick_mass, np.zeros(0, dtype=np.int64), np.zeros(1))
        self.row_of: dict[int, int] = {}
        self.heard: list[tuple[int, IntArray, FloatArray, float]] = []

    def sense(self, tick: int, cells: IntArray, values: FloatArray, variances: FloatArray) -> None:
        self.tick_mass = np.zeros((1, self.n_cells, 2))
        self.tick_mass[0, cells] = RatioConsensus.mass(values, variances)

    def begin_tick(self, tick: int, neighbours: IntArray) -> None:
        k = len(neighbours)
        self.row_of = {int(s): r for r, s in enumerate(neighbours)}
        self.consensus = RatioConsensus(
            self.tick_mass, np.zeros(k, dtype=np.int64), np.array([float(k)])
        )

    def frame(self, tick: int, round_: int) -> Frame:
        state = self.consensus.state[0]
        held = np.flatnonzero(state[:, 1] > 0)
        cells = held if len(held) else _SOME_CELL
        degree = np.full(len(cells), self.consensus.degree[0])
        return cells, {"mass": state[cells], "degree": degree}

    def receive(self, sender: int, cells: IntArray, arrays: Mapping[str, FloatArray]) -> None:
        self.heard.append((sender, cells, arrays["mass"], float(arrays["degree"][0])))

    def end_round(self, tick: int, round_: int) -> None:
        """One step over the neighbours heard, one dense row each, as a node's built-in does."""
        k = len(self.row_of)
        heard, self.heard = self.heard, []
        keep = None
        if len(heard) < k:
            keep = np.zeros(k, dtype=bool)
            keep[[self.row_of[s] for s, _, _, _ in heard]] = True
        src_state = np.zeros((len(heard), self.n_cells, 2))
        for row, (_, cells, mass, _) in enumerate(heard):
            src_state[row, cells] = mass
        self.consensus.step(keep, src_state, np.array([d for _, _, _, d in heard]))

    def end_tick(self, tick: int) -> None:
        estimate, confidence = self.consensus.results()
        has = np.flatnonzero(confidence[0] > 0)
        self.fusion.update(has, estimate[0, has], confidence[0, has])

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        return self.fusion.weighted(), self.fusion.confidence()


class RatioNormalFilter(RatioFilter):
    """The same ratio consensus, fused over time by the plain running mean."""

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        return self.fusion.normal(), self.fusion.confidence()
