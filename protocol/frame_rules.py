"""The rules of beacons and round frames, checked for a batch in one compiled pass.

The rules are `protocol.frames`' (`RoundFrame._check`, `Beacon._check`, and no NaN or infinity
in a float block), stated there for one frame; here they are checked for every frame of a batch
at once, on the blocks `wire_kernels.read_blocks` laid out (block j of frame g: rows
rows_at[j, g]:rows_at[j, g + 1] of the view of buf[byte_at[j]:byte_at[j + 1]] as its dtype).
A rule on a block no frame carries holds (its rows are none). Which frames break a rule comes
back as a mask; `protocol.frame_batch` gives a refused frame to the one-frame check for its
reason, and `tests/protocol/test_frame_batch.py` holds the two equal over every way a frame
can be bad that the fuzz tests know. The user filters' sections are checked by
`protocol.user_arrays`, in Python: few frames carry one.

`ROUND_BLOCKS` and `BEACON_BLOCKS` name the blocks each kernel reads, in the order of the slot
numbers it is given.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from coopsense.protocol.wire_kernels import (
    bad_blocks,
    bad_floats,
    bad_floor,
    bad_ids,
    bad_subset,
)

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
Bytes = NDArray[np.uint8]

ROUND_BLOCKS = (
    "stream.cells", "stream.sigma", "stream.to", "stream.to_link", "stream.from",
    "stream.from_link", "stream.base_to", "stream.base_sizes", "stream.base_cells",
    "stream.base", "stream.closed_to", "stream.closed_link", "stream.closed_cells",
    "stream.closed_rho", "stream.reclaimed_to", "stream.reclaimed_epoch", "paper.cells",
    "paper.degree", "paper.state", "ratio.cells", "ratio.state", "user.values", "stream.upto",
)  # fmt: skip
BEACON_BLOCKS = ("q", "p", "paper.cells", "paper.variances", "user.values")


@njit(cache=True, nogil=True)
def _ints(buf: Bytes, byte_at: IntArray, j: int) -> NDArray[np.int32]:  # pragma: no cover
    return buf[byte_at[j] : byte_at[j + 1]].view(np.int32)


@njit(cache=True, nogil=True)
def _longs(buf: Bytes, byte_at: IntArray, j: int) -> IntArray:  # pragma: no cover
    return buf[byte_at[j] : byte_at[j + 1]].view(np.int64)


@njit(cache=True, nogil=True)
def _floats(buf: Bytes, byte_at: IntArray, j: int) -> NDArray[np.float64]:  # pragma: no cover
    return buf[byte_at[j] : byte_at[j + 1]].view(np.float64)


@njit(cache=True, nogil=True)
def _same_counts(rows_at: IntArray, a: int, b: int, fail: BoolArray) -> None:  # pragma: no cover
    """Blocks a and b have equal rows in every frame."""
    for g in range(len(fail)):
        if rows_at[a, g + 1] - rows_at[a, g] != rows_at[b, g + 1] - rows_at[b, g]:
            fail[g] = True


@njit(cache=True, nogil=True)
def _finite(
    buf: Bytes, byte_at: IntArray, rows_at: IntArray, j: int, width: int, fail: BoolArray
) -> None:  # pragma: no cover - compiled
    """No NaN or infinity in float block j (`width` values a row)."""
    fail |= bad_floats(_floats(buf, byte_at, j), rows_at[j] * width, positive=False)


@njit(cache=True, nogil=True)
def _floor_of(
    values: IntArray, starts: IntArray, width: int, column: int, low: int, fail: BoolArray
) -> None:  # pragma: no cover - compiled
    """Column `column` of a block of `width` values a row is at least `low` in every row."""
    for g in range(len(fail)):
        for r in range(starts[g], starts[g + 1]):
            if values[r * width + column] < low:
                fail[g] = True
                break


@njit(cache=True, nogil=True)
def round_failures(
    buf: Bytes,
    byte_at: IntArray,
    rows_at: IntArray,
    at: IntArray,
    sender: IntArray,
    round_: IntArray,
    n: int,
    c: int,
) -> BoolArray:  # pragma: no cover - compiled; held to the one-frame check by the tests
    """Which round frames break `RoundFrame._check` (n sensors, c cells), or hold a NaN or an
    infinity; `at[k]`: the slot of block ROUND_BLOCKS[k]."""
    cells, sigma, to, to_link, frm, from_link = at[0], at[1], at[2], at[3], at[4], at[5]
    base_to, base_sizes, base_cells, base = at[6], at[7], at[8], at[9]
    closed_to, closed_link, closed_cells, closed_rho = at[10], at[11], at[12], at[13]
    reclaimed_to, reclaimed_epoch = at[14], at[15]
    paper_cells, paper_degree, paper_state = at[16], at[17], at[18]
    ratio_cells, ratio_state, user_values, upto = at[19], at[20], at[21], at[22]
    f = len(sender)
    fail = np.zeros(f, dtype=np.bool_)
    for g in range(f):
        fail[g] = sender[g] < 0 or sender[g] >= n or round_[g] < 1 or round_[g] > 1000
    for j, width in ((sigma, 2), (base, 2), (closed_rho, 2), (paper_degree, 1),
                     (paper_state, 4), (ratio_state, 2), (user_values, 1)):  # fmt: skip
        _finite(buf, byte_at, rows_at, j, width, fail)
    _same_counts(rows_at, cells, sigma, fail)
    fail |= bad_ids(_ints(buf, byte_at, cells), rows_at[cells], c, strict=True)
    for g in range(f):  # a cut frame's last key: at most one, >= 0
        fail[g] |= rows_at[upto, g + 1] - rows_at[upto, g] > 1
    fail |= bad_floor(_longs(buf, byte_at, upto), rows_at[upto], 0)
    _same_counts(rows_at, to, to_link, fail)
    fail |= bad_ids(_ints(buf, byte_at, to), rows_at[to], n, strict=True)
    links = _longs(buf, byte_at, to_link)
    _floor_of(links, rows_at[to_link], 2, 0, 0, fail)  # the epoch
    _floor_of(links, rows_at[to_link], 2, 1, -1, fail)  # the base frame, -1 for none
    _same_counts(rows_at, frm, from_link, fail)
    fail |= bad_ids(_ints(buf, byte_at, frm), rows_at[frm], n, strict=True)
    fail |= bad_floor(_longs(buf, byte_at, from_link), rows_at[from_link] * 3, -1)
    # the baselines: per receiver a block of cells, every receiver one the frame names
    _same_counts(rows_at, base_to, base_sizes, fail)
    fail |= bad_ids(_ints(buf, byte_at, base_to), rows_at[base_to], n, strict=True)
    sizes = _ints(buf, byte_at, base_sizes)
    fail |= bad_floor(sizes, rows_at[base_sizes], 0)
    fail |= bad_blocks(
        _ints(buf, byte_at, base_cells), rows_at[base_cells], sizes, rows_at[base_sizes], c
    )
    _same_counts(rows_at, base_cells, base, fail)
    fail |= bad_subset(
        _ints(buf, byte_at, base_to), rows_at[base_to], _ints(buf, byte_at, to), rows_at[to]
    )
    # the dead links' reports: per link (epoch, cells) and that many cells and rho
    _same_counts(rows_at, closed_to, closed_link, fail)
    fail |= bad_ids(_ints(buf, byte_at, closed_to), rows_at[closed_to], n, strict=False)
    closed = _longs(buf, byte_at, closed_link)
    fail |= bad_floor(closed, rows_at[closed_link] * 2, 0)
    if rows_at[closed_link, f] > 0:
        fail |= bad_blocks(
            _ints(buf, byte_at, closed_cells), rows_at[closed_cells], closed[1::2],
            rows_at[closed_link], c,
        )  # fmt: skip
    else:
        _same_counts(rows_at, closed_cells, closed_link, fail)
    _same_counts(rows_at, closed_cells, closed_rho, fail)
    _same_counts(rows_at, reclaimed_to, reclaimed_epoch, fail)
    fail |= bad_ids(_ints(buf, byte_at, reclaimed_to), rows_at[reclaimed_to], n, strict=False)
    fail |= bad_floor(_longs(buf, byte_at, reclaimed_epoch), rows_at[reclaimed_epoch], 0)
    fail |= bad_ids(_ints(buf, byte_at, paper_cells), rows_at[paper_cells], c, strict=True)
    _same_counts(rows_at, paper_cells, paper_degree, fail)
    _same_counts(rows_at, paper_cells, paper_state, fail)
    fail |= bad_ids(_ints(buf, byte_at, ratio_cells), rows_at[ratio_cells], c, strict=True)
    _same_counts(rows_at, ratio_cells, ratio_state, fail)
    return fail


@njit(cache=True, nogil=True)
def beacon_failures(
    buf: Bytes,
    byte_at: IntArray,
    rows_at: IntArray,
    at: IntArray,
    head: tuple[IntArray, IntArray, IntArray],
    n: int,
    c: int,
    dims: int,
) -> BoolArray:  # pragma: no cover - compiled; held to the one-frame check by the tests
    """Which beacons break `Beacon._check` (n sensors, c cells, dims dimensions), or hold a
    NaN or an infinity; `head`: (sender, round, degree); `at[k]`: the slot of block
    BEACON_BLOCKS[k]."""
    q, p, cells, variances, user_values = at[0], at[1], at[2], at[3], at[4]
    sender, round_, degree = head
    f = len(sender)
    fail = np.zeros(f, dtype=np.bool_)
    for g in range(f):
        fail[g] = sender[g] < 0 or sender[g] >= n or round_[g] != 0 or degree[g] != 0
        for j in (q, p):
            fail[g] |= rows_at[j, g + 1] - rows_at[j, g] != dims
    for j in (q, p, variances, user_values):
        _finite(buf, byte_at, rows_at, j, 1, fail)
    _same_counts(rows_at, cells, variances, fail)
    fail |= bad_ids(_ints(buf, byte_at, cells), rows_at[cells], c, strict=True)
    fail |= bad_floats(_floats(buf, byte_at, variances), rows_at[variances], positive=True)
    return fail
