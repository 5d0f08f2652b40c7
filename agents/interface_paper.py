"""The paper's filters (eqs 7-30) as `SensorFilter`s: the interface carries them.

A sensor node runs design 1 and design 2 through blocks of their own in the beacon and the
round frame, and the reference runs them vectorised over the swarm. These classes are the same
filters written against the interface a user's filter has: the beacon carries the cells the
sensor observes and their variances (eq 5), from which each neighbour builds its per-cell
graph (`agents.cellgraph.local_cell_graph`) and the design weights (eqs 15, 20-21) before the
first round; each round frame carries the four consensus columns and the per-cell degrees
|N_j^k| that the Metropolis weights of CF2 (eq 27) need. The same `PaperConsensus` step runs
on the same inputs in the same order, so in lockstep the maps equal the built-in
`design1-weighted`, `design1-normal`, `design2-weighted` and `design2-normal` to the last bit,
in the reference and in the emulator. Installed as the entry points `design1_via_interface`,
`design1_normal_via_interface`, `design2_via_interface` and `design2_normal_via_interface`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

import numpy as np

from coopsense.agents.cellgraph import local_cell_graph
from coopsense.agents.filter_api import FloatArray, Frame, IntArray, SensorFilter
from coopsense.agents.filters import PaperConsensus
from coopsense.agents.fusion import TemporalFusion
from coopsense.protocol.scenario import Scenario

_NONE = np.zeros(0, dtype=np.int64)


class Design1Filter(SensorFilter):
    """CF1 and CF2 of both weight designs each tick, fused over time (eqs 28-30); its map is
    design 1's weighted update (the subclasses pick another)."""

    ARRAYS: ClassVar[Mapping[str, int]] = {"state": 4, "degree": 1}
    BEACON: ClassVar[Mapping[str, int]] = {"variance": 1}
    DESIGN: ClassVar[int] = 0  # 0: design 1, 1: design 2 (`PaperConsensus.results`)

    def __init__(self, scenario: Scenario, sensor_id: int) -> None:
        super().__init__(scenario, sensor_id)
        self.fusion = TemporalFusion(self.n_cells)
        self.cells, self.values, self.variances = _NONE, np.zeros(0), np.zeros(0)
        self.beacons: dict[int, tuple[IntArray, FloatArray]] = {}
        self.frames: list[tuple[IntArray, FloatArray, FloatArray]] = []
        self.consensus: PaperConsensus | None = None
        self.edge_keys = _NONE  # per edge-entry: its source sensor * C + its cell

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
        their_cells = [cells for cells, _ in heard]
        graph = local_cell_graph(self.cells, their_cells)
        nbr_cells = np.concatenate([_NONE, *their_cells])
        nbr_vars = np.concatenate([np.zeros(0), *(v for _, v in heard)])
        sc = self.scenario
        self.consensus = PaperConsensus(
            self.values,
            self.variances,
            graph.degree,
            graph.dst,
            nbr_vars[graph.pos],
            sc.c1w,
            sc.c2w,
        )
        self.edge_keys = neighbours[graph.row] * self.n_cells + nbr_cells[graph.pos]

    def frame(self, tick: int, round_: int) -> Frame:
        assert self.consensus is not None
        return self.cells, {"state": self.consensus.state, "degree": self.consensus.degree}

    def receive(self, sender: int, cells: IntArray, arrays: Mapping[str, FloatArray]) -> None:
        self.frames.append((sender * self.n_cells + cells, arrays["state"], arrays["degree"]))

    def end_round(self, tick: int, round_: int) -> None:
        """One step over the edge-entries whose source's frame came (eqs 7, 26)."""
        assert self.consensus is not None
        frames, self.frames = self.frames, []
        keys = np.concatenate([_NONE, *(k for k, _, _ in frames)])
        rows = np.concatenate([np.zeros((0, 4)), *(s for _, s, _ in frames)])
        degs = np.concatenate([np.zeros(0), *(d for _, _, d in frames)])
        pos = np.minimum(np.searchsorted(keys, self.edge_keys), max(len(keys) - 1, 0))
        keep = keys[pos] == self.edge_keys if len(keys) else np.zeros(len(pos), dtype=bool)
        self.consensus.step(keep, rows[pos[keep]], degs[pos[keep]])

    def end_tick(self, tick: int) -> None:
        assert self.consensus is not None
        estimate, confidence = self.consensus.results()[self.DESIGN]
        self.fusion.update(self.cells, estimate, confidence)

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        return self.fusion.weighted(), self.fusion.confidence()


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
