"""agents/tick_filters.py: the per-tick filters' graphs over a group of rows, built plainly."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsense.agents.tick_filters import PaperRows
from coopsense.protocol.frame_table import Column, FrameTable
from coopsense.protocol.frames import Beacon

CELLS = 31
cell_sets = st.sets(st.integers(0, CELLS - 1), max_size=12)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(cell_sets, min_size=1, max_size=3),  # each row's own cells
    st.lists(cell_sets, min_size=0, max_size=6),  # the senders' beacon cells
    st.data(),
)
def test_each_rows_graph_joins_its_cells_to_the_neighbours_observing_them(
    own: list[set[int]], senders: list[set[int]], data: st.DataObject
) -> None:
    """Edge-entry (k, j) for every own cell k of a row and every neighbour j of that row that
    observes it (the participation rule, DESIGN.md §2.6), sorted by (entry, neighbour)."""
    rows = len(own)
    heard = [
        sorted(data.draw(st.sets(st.integers(0, len(senders) - 1), max_size=len(senders))))
        if senders else []
        for _ in range(rows)
    ]  # fmt: skip
    entries = [(r, c) for r in range(rows) for c in sorted(own[r])]
    entry_row = np.array([r for r, _ in entries], dtype=np.int64)
    entry_cell = np.array([c for _, c in entries], dtype=np.int64)
    pairs = [(r, j) for r in range(rows) for j in heard[r]]
    beacon_cells = [np.array(sorted(s), dtype=np.int64) for s in senders]
    ids, zeros = np.arange(len(senders), dtype=np.int64), np.zeros(len(senders), dtype=np.int64)
    table = FrameTable(
        Beacon.LAYOUT,
        ids,
        zeros,
        zeros,
        zeros,
        zeros,
        {
            "paper.cells": Column.of_parts(beacon_cells, np.zeros(0, dtype=np.int64)),
            "paper.variances": Column.of_parts(
                [np.full(len(c), 0.5) for c in beacon_cells], np.zeros(0)
            ),
        },
    )
    pair_row = np.array([r for r, _ in pairs], dtype=np.int64)
    pair_frame = np.array([j for _, j in pairs], dtype=np.int64)
    paper = PaperRows(
        10, CELLS, entry_row, entry_cell, np.ones(len(entries)), np.ones(len(entries)),
        pair_row, pair_frame, table, pair_frame, 0.001, 0.002,
    )  # fmt: skip
    plain = [(k, j) for k, (r, c) in enumerate(entries) for j in heard[r] if c in senders[j]]
    got = list(zip(paper.dst.tolist(), paper.edge_sender.tolist(), strict=True))
    assert got == plain
    assert paper.edge_cell.tolist() == [entries[k][1] for k, _ in plain]
    degree = [sum(1 for k2, _ in plain if k2 == k) for k in range(len(entries))]
    assert paper.consensus.degree.tolist() == degree
