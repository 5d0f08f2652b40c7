"""The per-tick filters of a group of sensors held as rows: the paper's CF1/CF2 and the ratio
filter, one tick at a time, fed by the frames delivered to each row.

A group is the rows that began a tick together (all the swarm in the reference, a host's
sensors in the emulator). Its entries are the rows' readings of the tick, sorted by (row,
cell); its neighbours the beacons each row heard, as (row, sender) pairs sorted so; rows are
numbered within the group. Each round takes the frames of the round as a table
(`protocol.frame_table`) and the (row, frame) pairs the radio delivered; an edge whose frame
did not reach its row this round leaves its terms out (DESIGN.md §2.6), and a row that
received nothing keeps its state (its self-weight is then 1). What a row computes depends
only on its own entries and on the frames it received, so a row gets the same numbers in any
group.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.filters import PaperConsensus, RatioConsensus
from coopsense.protocol.frame_table import Column, FrameTable, expand

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


def delivered(
    pair_row: IntArray, pair_sender: IntArray, row: IntArray, sender: IntArray, n: int
) -> tuple[IntArray, BoolArray]:
    """For each (row[k], sender[k]): where it is among the delivered pairs (sorted by row,
    then sender; senders below n), and whether it is there at all."""
    keys = pair_row * n + pair_sender
    if not len(keys):
        return np.zeros(len(row), dtype=np.int64), np.zeros(len(row), dtype=bool)
    want = row * n + sender
    at = np.minimum(np.searchsorted(keys, want), len(keys) - 1)
    return at, np.asarray(keys[at] == want, dtype=bool)


class PaperRows:
    """CF1 under both weight designs, each with its CF2 (eqs 7-27), for a group's entries.

    Edge-entry e carries neighbour `edge_sender[e]`'s entry of cell `edge_cell[e]` to entry
    `dst[e]`, sorted by (dst, sender): the cells both observe (the participation rule of
    `agents.consensus`), found from the neighbours' beacons (their `paper.cells` and
    `paper.variances`, which the weights of eqs 15-22 need before the first round).
    """

    def __init__(
        self,
        n_sensors: int,
        n_cells: int,
        entry_row: IntArray,
        entry_cell: IntArray,
        value: FloatArray,
        variance: FloatArray,
        pair_row: IntArray,
        pair_sender: IntArray,
        beacons: FrameTable,
        pair_frame: IntArray,
        c1w: float,
        c2w: float,
    ) -> None:
        self.n, self.c = n_sensors, n_cells
        self.entry_row, self.entry_cell = entry_row, entry_cell
        cells, variances = beacons.column("paper.cells"), beacons.column("paper.variances")
        pair, pos = expand(cells.starts[pair_frame], cells.counts[pair_frame])
        keys = entry_row * n_cells + entry_cell  # ascending: entries come by (row, cell)
        want = pair_row[pair] * n_cells + cells.values[pos].astype(np.int64)
        at = np.minimum(np.searchsorted(keys, want), max(len(keys) - 1, 0))
        found = np.flatnonzero(keys[at] == want) if len(keys) else np.zeros(0, dtype=np.int64)
        dst, pair, pos = at[found], pair[found], pos[found]
        order = np.lexsort((pair_sender[pair], dst))
        self.dst, pair, pos = dst[order], pair[order], pos[order]
        self.edge_row = pair_row[pair]
        self.edge_sender = pair_sender[pair]
        self.edge_cell = entry_cell[self.dst]
        degree = np.bincount(self.dst, minlength=len(entry_row)).astype(np.float64)
        self.consensus = PaperConsensus(
            value, variance, degree, self.dst, variances.values[pos], c1w, c2w
        )

    def frame_columns(self, rows: int) -> dict[str, Column]:
        """Each of the group's `rows` rows' part of its round frame: its cells, their degrees
        |N_i^k| and the four filters' state."""
        starts = np.searchsorted(self.entry_row, np.arange(rows + 1)).astype(np.int64)
        pc = self.consensus
        return {
            "paper.cells": Column(self.entry_cell, starts),
            "paper.degree": Column(pc.degree, starts),
            "paper.state": Column(pc.state, starts),
        }

    def step(self, frames: FrameTable, pair_row: IntArray, pair_frame: IntArray) -> None:
        """One iteration with the frames each row received (pair_row[k] got pair_frame[k],
        sorted by row, then sender): an edge-entry's source is its cell's row in the frame its
        neighbour sent it, if that frame came and carries the cell."""
        at, came = delivered(pair_row, frames.sender[pair_frame], self.edge_row,
                             self.edge_sender, self.n)  # fmt: skip
        cells = frames.column("paper.cells")
        # (frame, cell) keys ascend: frames in table order, each one's cells ascending
        owner = np.repeat(np.arange(len(frames), dtype=np.int64), cells.counts)
        keys = owner * self.c + cells.values.astype(np.int64)
        want = (pair_frame[at] if len(pair_frame) else at) * self.c + self.edge_cell
        if len(keys):
            pos = np.minimum(np.searchsorted(keys, want), len(keys) - 1)
            keep = came & (keys[pos] == want)
        else:
            pos, keep = np.zeros(len(want), dtype=np.int64), np.zeros(len(want), dtype=bool)
        pos = pos[keep]
        state = frames.column("paper.state").values
        degree = frames.column("paper.degree").values
        self.consensus.step(None if keep.all() else keep, state[pos], degree[pos])

    def results(self) -> tuple[tuple[FloatArray, FloatArray], tuple[FloatArray, FloatArray]]:
        """((E, W) of design 1, (E, W) of design 2) per entry: x(L) and y(L)."""
        return self.consensus.results()


class RatioRows:
    """The per-tick ratio filter (DESIGN.md §3.3) of a group's rows: Metropolis consensus on
    (m / V, 1 / V) over every cell, on the radio degrees |N_i| (eq 27); a row relays cells it
    did not observe. Edges are the beacon pairs (row, sender)."""

    def __init__(
        self,
        n_sensors: int,
        n_cells: int,
        rows: int,
        entry_row: IntArray,
        entry_cell: IntArray,
        value: FloatArray,
        variance: FloatArray,
        pair_row: IntArray,
        pair_sender: IntArray,
    ) -> None:
        self.n, self.c = n_sensors, n_cells
        self.pair_row, self.pair_sender = pair_row, pair_sender
        mass = np.zeros((rows, n_cells, 2))
        mass[entry_row, entry_cell] = RatioConsensus.mass(value, variance)
        degree = np.bincount(pair_row, minlength=rows).astype(np.float64)
        self.consensus = RatioConsensus(mass, pair_row, degree)

    def frame_columns(self) -> dict[str, Column]:
        """Each row's part of its round frame: the cells where it holds mass, and the mass."""
        state = self.consensus.state
        row, cell = np.nonzero(state[..., 1] > 0)
        starts = np.searchsorted(row, np.arange(len(state) + 1)).astype(np.int64)
        return {
            "ratio.cells": Column(cell, starts),
            "ratio.state": Column(state[row, cell], starts),
        }

    def step(self, frames: FrameTable, pair_row: IntArray, pair_frame: IntArray) -> None:
        """One iteration with the neighbours' frames each row received (sorted by row, then
        sender): each one's mass laid out over every cell."""
        at, came = delivered(pair_row, frames.sender[pair_frame], self.pair_row,
                             self.pair_sender, self.n)  # fmt: skip
        kept = np.flatnonzero(came)
        f = pair_frame[at[kept]]
        cells, mass = frames.column("ratio.cells"), frames.column("ratio.state")
        src = np.zeros((len(kept), self.c, 2))
        edge, pos = expand(cells.starts[f], cells.counts[f])
        src.reshape(-1, 2)[edge * self.c + cells.values[pos].astype(np.int64)] = mass.values[pos]
        degree = frames.degree[f].astype(np.float64)
        self.consensus.step(None if came.all() else came, src, degree)

    def results(self) -> tuple[FloatArray, FloatArray]:
        """(E, W): each row's spatial estimate and confidence over every cell."""
        return self.consensus.results()
