"""Per-cell consensus graphs of the paper's filters, built from sensor links and observations.

At tick t, cell k's graph joins the sensors that observe k, along the radio links between them
(see the participation rule in `agents.consensus`). All cells' graphs are held at once as
edge-entries over the observation entries, so one vectorised step advances every cell.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.edges import expand, ranges

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]
AnyIntArray = NDArray[np.integer[Any]]


@dataclass(frozen=True)
class CellGraph:
    """Edge-entries src_entry -> dst_entry, sorted by (dst_entry, source sensor).

    `link[e]` is the index of the sensor link the edge-entry rides on, so a frame lost on that
    link removes all of its edge-entries for the round. `degree[k]` is |N_i^k|, the number of
    neighbours of entry k's sensor that observe entry k's cell.
    """

    src: IntArray
    dst: IntArray
    link: IntArray
    degree: FloatArray


def build_cell_graph(
    link_src: IntArray, link_dst: IntArray, entry_sensor: IntArray, entry_cell: IntArray
) -> CellGraph:
    """Edge-entries of the links (src -> dst sensor, sorted by (dst, src)) over the entries.

    The entries are (sensor, cell) pairs sorted by (sensor, cell). An edge-entry joins
    (src, k) -> (dst, k) for every cell k that both sensors observe.
    """
    starts, counts = ranges(entry_sensor, link_dst)
    link, dst_e = expand(starts, counts)
    big = np.int64(int(entry_cell.max(initial=0)) + 1)
    keys = entry_sensor * big + entry_cell
    want = link_src[link] * big + entry_cell[dst_e]
    pos = np.searchsorted(keys, want)
    pos_c = np.minimum(pos, max(len(keys) - 1, 0))
    found = (pos < len(keys)) & (keys[pos_c] == want) if len(keys) else np.zeros(0, bool)
    link, dst_e, src_e = link[found], dst_e[found], pos_c[found]
    order = np.lexsort((link_src[link], dst_e))
    link, dst_e, src_e = link[order], dst_e[order], src_e[order]
    degree = np.bincount(dst_e, minlength=len(entry_sensor)).astype(np.float64)
    return CellGraph(src=src_e, dst=dst_e, link=link, degree=degree)


@dataclass(frozen=True)
class LocalGraph:
    """`build_cell_graph` as one sensor sees it: the edge-entries into its own entries from
    its neighbours' (their links to it), sorted by (own entry, neighbour).

    `dst[e]` indexes the sensor's own cells, `row[e]` is the neighbour (its index in id order)
    and `pos[e]` the source entry among the neighbours' cells laid end to end in that order;
    `degree[k]` is |N_i^k| of own cell k.
    """

    dst: IntArray
    row: IntArray
    pos: IntArray
    degree: FloatArray


def local_cell_graph(own_cells: AnyIntArray, nbr_cells: Sequence[AnyIntArray]) -> LocalGraph:
    """The edge-entries `build_cell_graph` makes into one sensor (own cells sorted ascending)
    from its neighbours (listed in id order, each with its cells), in the same order."""
    sizes = [len(c) for c in nbr_cells]
    if not len(own_cells) or not sum(sizes):
        empty = np.zeros(0, dtype=np.int64)
        return LocalGraph(empty, empty, empty, np.zeros(len(own_cells)))
    cells = np.concatenate(nbr_cells)
    at = np.minimum(np.searchsorted(own_cells, cells), len(own_cells) - 1)
    pos = np.flatnonzero(own_cells[at] == cells)
    dst = at[pos]
    row = np.repeat(np.arange(len(nbr_cells), dtype=np.int64), sizes)[pos]
    order = np.lexsort((row, dst))
    dst, row, pos = dst[order], row[order], pos[order]
    degree = np.bincount(dst, minlength=len(own_cells)).astype(np.float64)
    return LocalGraph(dst=dst, row=row, pos=pos, degree=degree)
