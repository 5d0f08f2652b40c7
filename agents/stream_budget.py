"""How many bytes a budgeted round frame has left for its cells, sans-IO (DESIGN.md §3.7).

`consensus.frame_bytes` bounds the streaming filter's part of a round frame: the wire
format's header and every `stream.*` block, with its directory entry and padding
(`protocol.wire`). What a sender cannot cut (whom it sends to, what it took from whom, the
close handshake) is counted as it is; what it can (the cells and their baselines) is
counted at its largest: every cut block's directory entry and padding reserved, so that the
cells chosen within the rest (`stream_kernels.carried_within`, CELL_BYTES a cell,
BASE_BYTES a baseline) never take the frame past the budget. Other filters' blocks are not
the stream filter's and are not counted.

What cannot be cut can alone be over the budget (a sensor with many receivers, or heard from
many, under a small budget): such a frame carries no cells, goes out as it is, and is counted
(`StreamRows.counts["over_budget"]`; `frame_bytes` below measures it).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coopsense.protocol.frame_table import Column
from coopsense.protocol.frames import RoundFrame
from coopsense.protocol.wire import ENTRY_SIZE, HEADER

IntArray = NDArray[np.int64]

# the blocks a cut decides, at their largest beyond CELL_BYTES and BASE_BYTES per entry:
# stream.cells and stream.sigma (entries, and up to 4 bytes of padding), stream.upto (an
# entry and one 8-byte row)
CUT_RESERVE = 2 * ENTRY_SIZE + 4 + ENTRY_SIZE + 8
# where a receiver may be owed baselines: per such receiver a row of stream.base_to and of
# stream.base_sizes (4 bytes each), and once the entries and padding of those two blocks and
# of stream.base_cells and stream.base
BASE_TO_BYTES = 8
BASE_TO_RESERVE = 2 * (ENTRY_SIZE + 4) + 2 * ENTRY_SIZE + 4
# an acknowledgement: a row of stream.from (i4) and of stream.from_link (3 x i8)
ACK_BYTES = 28
ACK_SHARE = 4  # acknowledgements take at most a quarter of a budget


def acks_per_frame(budget: int) -> int:
    """How many senders a budgeted frame acknowledges at most (`StreamRows._ack_window`): a
    quarter of the budget's worth, at least one. The rest are said in later frames."""
    return max(1, budget // ACK_SHARE // ACK_BYTES)


_ROW_BYTES = {b.name: b.row_bytes for b in RoundFrame.LAYOUT.order}


def _blocks_bytes(rows: IntArray, row_bytes: IntArray) -> IntArray:
    """The bytes k blocks take per frame, summed: rows (k, F), row_bytes (k,). A block takes
    nothing where it has no rows, else its directory entry and its data padded to 8."""
    data = (rows * row_bytes[:, None] + 7) // 8 * 8
    return np.asarray(np.where(rows > 0, ENTRY_SIZE + data, 0).sum(axis=0), dtype=np.int64)


def blocks_bytes(columns: dict[str, Column], frames: int) -> IntArray:
    """The bytes the blocks `columns` take per frame, header not included."""
    if not columns:
        return np.zeros(frames, dtype=np.int64)
    rows = np.array([col.counts for col in columns.values()], dtype=np.int64)
    return _blocks_bytes(rows, np.array([_ROW_BYTES[n] for n in columns], dtype=np.int64))


def room(budget: int, fixed: IntArray, owed: IntArray) -> IntArray:
    """Per frame: the bytes a budget of `budget` leaves for cells and baselines, after the
    header, the blocks that cannot be cut (`fixed`, their bytes per frame, `blocks_bytes`)
    and the cut's reserve (with `owed[k]` receivers of frame k that may be owed a baseline).
    Negative: none."""
    used = HEADER.size + CUT_RESERVE + fixed
    used += np.where(owed > 0, BASE_TO_RESERVE + BASE_TO_BYTES * owed, 0)
    return budget - used


def frame_bytes(columns: dict[str, Column], frames: int) -> IntArray:
    """Per frame: the bytes of the header and of the blocks `columns` on the wire."""
    return HEADER.size + blocks_bytes(columns, frames)
