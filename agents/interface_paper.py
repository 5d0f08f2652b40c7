"""The paper's filters (eqs 7-30) as `SensorFilter`s: the interface carries them.

A sensor node runs design 1 and design 2 through blocks of their own in the beacon and the
round frame, and the reference runs them vectorised over the swarm. These classes are the same
filters written against the interface a user's filter has: the beacon carries the cells the
sensor observes and their variances (eq 5), from which each neighbour builds its per-cell
graph and the design weights (eqs 15, 20-21) before the first round; each round frame carries
the four consensus columns and the per-cell degrees |N_j^k| that the Metropolis weights of CF2
(eq 27) need. The same maths (`agents.tick_filters.PaperRows`, for a group of one sensor) runs
on the same inputs in the same order, so in lockstep the maps equal the built-in
`design1-weighted`, `design1-normal`, `design2-weighted` and `design2-normal` to the last bit,
in the reference and in the emulator. Installed as the entry points `design1_via_interface`,
`design1_normal_via_interface`, `design2_via_interface` and `design2_normal_via_interface`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

import numpy as np

from coopsense.agents.filter_api import FloatArray, Frame, IntArray, SensorFilter
from coopsense.agents.fusion import TemporalFusion
from coopsense.agents.tick_filters import PaperRows
from coopsense.protocol.frame_table import Column, FrameTable
from coopsense.protocol.frames import Beacon, RoundFrame
from coopsense.protocol.scenario import Scenario

_NONE = np.zeros(0, dtype=np.int64)
_ONE_ROW = np.zeros(1, dtype=np.int64)


class Design1Filter(SensorFilter):
    """CF1 and CF2 of both weight designs each tick, fused over time (eqs 28-30); its map is
    design 1's weighted update (the subclasses pick another)."""

    ARRAYS: ClassVar[Mapping[str, int]] = {"state": 4, "degree": 1}
    BEACON: ClassVar[Mapping[str, int]] = {"variance": 1}
    DESIGN: ClassVar[int] = 0  # 0: design 1, 1: design 2 (`PaperRows.results`)

    def __init__(self, scenario: Scenario, sensor_id: int) -> None:
        super().__init__(scenario, sensor_id)
        self.fusion = TemporalFusion(self.n_cells)
        self.cells, self.values, self.variances = _NONE, np.zeros(0), np.zeros(0)
        self.beacons: dict[int, tuple[IntArray, FloatArray]] = {}
        self.frames: list[tuple[int, IntArray, FloatArray, FloatArray]] = []
        self.paper: PaperRows | None = None

    def sense(self, tick: int, cells: IntArray, values: FloatArray, variances: FloatArray) -> None:
        self.cells, self.values, self.variances = cells, values, variances
        self.beacons = {}

    def beacon(self, tick: int) -> Frame:
        return self.cells, {"variance": self.variances}

    def heard_beacon(self, sender: int, cells: IntArray, arrays: Mapping[str, FloatArray]) -> None:
        self.beacons[sender] = (cells, arrays["variance"])

    def begin_tick(self, tick: int, neighbours: IntArray) -> None:
        """The tick's graph into my cells from my neighbours' beacons, and its weights."""
        heard = [self.beacons.get(int(j), (_NONE, np.zeros(0))) for j in neighbours]
        beacons = _table(
            Beacon, neighbours, {"paper.cells": [c for c, _ in heard],
                                 "paper.variances": [v for _, v in heard]},
        )  # fmt: skip
        k = len(neighbours)
        sc = self.scenario
        self.paper = PaperRows(
            sc.sensors.count, self.n_cells, np.zeros(len(self.cells), dtype=np.int64),
            self.cells.astype(np.int64), self.values, self.variances, np.zeros(k, dtype=np.int64),
            neighbours.astype(np.int64), beacons, np.arange(k, dtype=np.int64), sc.c1w, sc.c2w,
        )  # fmt: skip

    def frame(self, tick: int, round_: int) -> Frame:
        assert self.paper is not None
        pc = self.paper.consensus
        return self.cells, {"state": pc.state, "degree": pc.degree}

    def receive(self, sender: int, cells: IntArray, arrays: Mapping[str, FloatArray]) -> None:
        self.frames.append((sender, cells, arrays["state"], arrays["degree"]))

    def end_round(self, tick: int, round_: int) -> None:
        """One step over the edge-entries whose source's frame came (eqs 7, 26)."""
        assert self.paper is not None
        got, self.frames = self.frames, []
        frames = _table(
            RoundFrame, np.array([s for s, _, _, _ in got], dtype=np.int64),
            {"paper.cells": [c for _, c, _, _ in got], "paper.state": [s for _, _, s, _ in got],
             "paper.degree": [d for _, _, _, d in got]},
        )  # fmt: skip
        k = len(got)
        self.paper.step(frames, np.zeros(k, dtype=np.int64), np.arange(k, dtype=np.int64))

    def end_tick(self, tick: int) -> None:
        assert self.paper is not None
        estimate, confidence = self.paper.results()[self.DESIGN]
        self.fusion.update(self.cells, estimate, confidence)

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        return self.fusion.weighted(), self.fusion.confidence()


def _table(
    kind: type[Beacon] | type[RoundFrame],
    senders: IntArray,
    parts: Mapping[str, list[FloatArray] | list[IntArray]],
    degree: IntArray | None = None,
) -> FrameTable:
    """A table of frames of these senders (in that order) from each block's parts."""
    layout = kind.LAYOUT
    columns = {
        name: Column.of_parts(got, layout.by_name[name].empty) for name, got in parts.items()
    }
    k = len(senders)
    zeros = np.zeros(k, dtype=np.int64)
    return FrameTable(layout, senders, zeros, zeros, zeros, zeros if degree is None else degree,
                      columns)  # fmt: skip


class Design1NormalFilter(Design1Filter):
    """Design 1, fused over time by the plain running mean."""

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        return self.fusion.normal(), self.fusion.confidence()


class Design2Filter(Design1Filter):
    """Design 2, the weighted update."""

    DESIGN: ClassVar[int] = 1


class Design2NormalFilter(Design2Filter):
    """Design 2, fused over time by the plain running mean."""

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        return self.fusion.normal(), self.fusion.confidence()
