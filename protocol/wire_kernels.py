"""The batch reader's and writer's loops over messages and blocks, compiled (numba).

Reading many frames means, per frame, its header, each entry of its directory and the bytes of
each block; per rule, a pass over a column. In numpy each is a call with its own overhead,
dozens per batch before any byte is read; compiled, each is one loop. These functions know
nothing of the rules' meaning: `protocol.frame_batch` says which column is checked how, and
`protocol.wire` what the bytes are. The compiled code is cached next to this file.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

IntArray = NDArray[np.int64]
Ints = NDArray[np.integer[Any]]  # ids and sizes as they come: int32 or int64
BoolArray = NDArray[np.bool_]
Bytes = NDArray[np.uint8]

HEADER_BYTES = 24
ENTRY_BYTES = 8


@njit(cache=True, nogil=True)
def _u16(data: Bytes, at: int) -> int:  # pragma: no cover - compiled
    return int(data[at]) | (int(data[at + 1]) << 8)


@njit(cache=True, nogil=True)
def _u32(data: Bytes, at: int) -> int:  # pragma: no cover - compiled
    return (
        int(data[at])
        | (int(data[at + 1]) << 8)
        | (int(data[at + 2]) << 16)
        | (int(data[at + 3]) << 24)
    )


@njit(cache=True, nogil=True)
def parse_headers(
    data: Bytes,
    starts: IntArray,
    sizes: IntArray,
    kind: int,
    version: int,
    max_bytes: int,
    head: IntArray,
) -> BoolArray:  # pragma: no cover - compiled
    """Each message's header, as (k, ident, incarnation, tick, round, degree) rows of `head`;
    whether it opens as a message of format 2 of `kind` and `version` with no flags, is at
    most `max_bytes` and holds its whole directory."""
    m = len(starts)
    ok = np.zeros(m, dtype=np.bool_)
    for i in range(m):
        a, n = starts[i], sizes[i]
        if n < HEADER_BYTES or n > max_bytes:
            continue
        if data[a] != 67 or data[a + 1] != 83 or data[a + 2] != 2:  # "CS", format 2
            continue
        if data[a + 3] != kind or data[a + 4] != version or data[a + 5] != 0:
            continue
        k = _u16(data, a + 6)
        if HEADER_BYTES + ENTRY_BYTES * k > n:
            continue
        head[i, 0] = k
        head[i, 1] = _u32(data, a + 8)
        head[i, 2] = _u32(data, a + 12)
        head[i, 3] = _u32(data, a + 16)
        head[i, 4] = _u16(data, a + 20)
        head[i, 5] = _u16(data, a + 22)
        ok[i] = True
    return ok


@njit(cache=True, nogil=True)
def parse_directories(
    data: Bytes,
    starts: IntArray,
    sizes: IntArray,
    head: IntArray,
    ok: BoolArray,
    row_bytes: IntArray,
    max_rows: int,
) -> tuple[IntArray, IntArray, IntArray, IntArray]:  # pragma: no cover - compiled
    """Every directory entry of the messages still `ok`, as (message, block id, offset, rows)
    arrays; a message whose entry names a block its kind does not list, is out of order, has
    its reserved half-word set, has too many rows, does not end where its last block does or
    pads with anything but zeros is no longer ok (and has no entries)."""
    total = 0
    for i in range(len(starts)):
        if ok[i]:
            total += head[i, 0]
    owner = np.empty(total, dtype=np.int64)
    block = np.empty(total, dtype=np.int64)
    offset = np.empty(total, dtype=np.int64)
    rows = np.empty(total, dtype=np.int64)
    e = 0
    for i in range(len(starts)):
        if not ok[i]:
            continue
        a, k = starts[i], head[i, 0]
        at = a + HEADER_BYTES + ENTRY_BYTES * k
        last = -1
        first = e
        good = True
        for j in range(k):
            d = a + HEADER_BYTES + ENTRY_BYTES * j
            bid = _u16(data, d)
            r = _u32(data, d + 4)
            width = row_bytes[bid]
            if width < 0 or bid <= last or _u16(data, d + 2) != 0 or r > max_rows:
                good = False
                break
            last = bid
            nbytes = r * width
            if at + nbytes > a + sizes[i]:
                good = False
                break
            pad = (-nbytes) & 7
            if at + nbytes + pad > a + sizes[i]:
                good = False
                break
            for p in range(at + nbytes, at + nbytes + pad):
                if data[p] != 0:
                    good = False
            if not good:
                break
            owner[e], block[e], offset[e], rows[e] = i, bid, at, r
            e += 1
            at += nbytes + pad
        if not good or at != a + sizes[i]:
            ok[i] = False
            e = first
    return owner[:e], block[:e], offset[:e], rows[:e]


@njit(cache=True, nogil=True)
def bad_ids(
    values: Ints, starts: IntArray, bound: int, strict: bool
) -> BoolArray:  # pragma: no cover - compiled
    """Per frame: a value outside [0, bound), or (`strict`) one not above the one before."""
    f = len(starts) - 1
    bad = np.zeros(f, dtype=np.bool_)
    for g in range(f):
        prev = -1
        for r in range(starts[g], starts[g + 1]):
            v = values[r]
            if v < 0 or v >= bound or (strict and v <= prev):
                bad[g] = True
                break
            prev = v
    return bad


@njit(cache=True, nogil=True)
def bad_blocks(
    values: Ints, starts: IntArray, sizes: Ints, sizes_at: IntArray, bound: int
) -> BoolArray:  # pragma: no cover - compiled
    """Per frame: its values split into blocks of its `sizes` (sizes_at[g]:sizes_at[g + 1]) do
    not cover its rows exactly (a size below 0 or above its rows, or a sum that misses them:
    summed size by size, so no sum can wrap around), or a value is outside [0, bound), or not
    above the one before within its block."""
    f = len(starts) - 1
    bad = np.zeros(f, dtype=np.bool_)
    for g in range(f):
        rows = starts[g + 1] - starts[g]
        total = 0
        for b in range(sizes_at[g], sizes_at[g + 1]):
            s = sizes[b]
            if s < 0 or s > rows:
                bad[g] = True
                break
            total += s
            if total > rows:
                bad[g] = True
                break
        if bad[g] or total != rows:
            bad[g] = True
            continue
        r = starts[g]
        for b in range(sizes_at[g], sizes_at[g + 1]):
            prev = -1
            for _ in range(sizes[b]):
                v = values[r]
                if v < 0 or v >= bound or v <= prev:
                    bad[g] = True
                prev = v
                r += 1
    return bad


@njit(cache=True, nogil=True)
def bad_floor(values: Ints, starts: IntArray, low: int) -> BoolArray:  # pragma: no cover - compiled
    """Per frame: a value (of any column of a row) below `low`; rows of `values` are flat
    runs of equal width between `starts` (in values)."""
    f = len(starts) - 1
    bad = np.zeros(f, dtype=np.bool_)
    for g in range(f):
        for r in range(starts[g], starts[g + 1]):
            if values[r] < low:
                bad[g] = True
                break
    return bad


@njit(cache=True, nogil=True)
def bad_floats(
    values: NDArray[np.float64], starts: IntArray, positive: bool
) -> BoolArray:  # pragma: no cover - compiled
    """Per frame: a NaN or an infinity, or (`positive`) a value not above 0."""
    f = len(starts) - 1
    bad = np.zeros(f, dtype=np.bool_)
    for g in range(f):
        for r in range(starts[g], starts[g + 1]):
            v = values[r]
            if not np.isfinite(v) or (positive and not v > 0.0):
                bad[g] = True
                break
    return bad


@njit(cache=True, nogil=True)
def bad_subset(
    sub: Ints, sub_starts: IntArray, of: Ints, of_starts: IntArray
) -> BoolArray:  # pragma: no cover - compiled
    """Per frame: a value of `sub` not among the frame's values of `of` (sorted ascending)."""
    f = len(sub_starts) - 1
    bad = np.zeros(f, dtype=np.bool_)
    for g in range(f):
        lo, hi = of_starts[g], of_starts[g + 1]
        for r in range(sub_starts[g], sub_starts[g + 1]):
            v = sub[r]
            a, b = lo, hi
            while a < b:
                mid = (a + b) // 2
                if of[mid] < v:
                    a = mid + 1
                else:
                    b = mid
            if a >= hi or of[a] != v:
                bad[g] = True
                break
    return bad


@njit(cache=True, nogil=True)
def _put(buf: Bytes, at: int, value: int, width: int) -> None:  # pragma: no cover - compiled
    for b in range(width):
        buf[at + b] = (value >> (8 * b)) & 0xFF


@njit(cache=True, nogil=True)
def write_headers(
    buf: Bytes, offsets: IntArray, kind: int, version: int, k: IntArray, fields: IntArray
) -> bool:  # pragma: no cover - compiled
    """Each message's header at offsets[i] (fields: rows of ident, incarnation, tick, round,
    degree per message); False if a field does not fit its width (nothing is then valid)."""
    for i in range(len(k)):
        a = offsets[i]
        ident, inc, tick, rnd, deg = (
            fields[0, i],
            fields[1, i],
            fields[2, i],
            fields[3, i],
            fields[4, i],
        )
        if min(ident, inc, tick, rnd, deg) < 0 or max(ident, inc, tick) >= (1 << 32):
            return False
        if rnd >= (1 << 16) or deg >= (1 << 16) or k[i] >= (1 << 16):
            return False
        buf[a], buf[a + 1], buf[a + 2], buf[a + 3] = 67, 83, 2, kind  # "CS", format 2
        buf[a + 4], buf[a + 5] = version, 0
        _put(buf, a + 6, k[i], 2)
        _put(buf, a + 8, ident, 4)
        _put(buf, a + 12, inc, 4)
        _put(buf, a + 16, tick, 4)
        _put(buf, a + 20, rnd, 2)
        _put(buf, a + 22, deg, 2)
    return True


@njit(cache=True, nogil=True)
def read_blocks(
    data: Bytes,
    starts: IntArray,
    sizes: IntArray,
    kind: int,
    version: int,
    max_bytes: int,
    row_bytes: IntArray,
    slot_of: IntArray,
    slot_bytes: IntArray,
    max_rows: int,
) -> tuple[IntArray, BoolArray, IntArray, BoolArray, IntArray, Bytes]:  # pragma: no cover
    """Messages of one kind, read at once: each header (`parse_headers`) and directory
    (`parse_directories`), then the blocks of the messages still ok, block by block.

    Returns (head, ok, rows_at, has, byte_at, buf): block `slot_of[id]` of the F messages
    still ok holds rows rows_at[j, g]:rows_at[j, g + 1] of message g (the g-th ok one) at
    buf[byte_at[j]:], `slot_bytes[j]` bytes a row; has[j]: some message lists the block. Each
    block starts 8-aligned in buf, so a view of it as its dtype is aligned."""
    m = len(starts)
    head = np.zeros((m, 6), dtype=np.int64)
    ok = parse_headers(data, starts, sizes, kind, version, max_bytes, head)
    owner, block, offset, rows = parse_directories(
        data, starts, sizes, head, ok, row_bytes, max_rows
    )
    local = np.empty(m, dtype=np.int64)
    f = 0
    for i in range(m):
        local[i] = f
        if ok[i]:
            f += 1
    n_slots = len(slot_bytes)
    rows_at = np.zeros((n_slots, f + 1), dtype=np.int64)
    has = np.zeros(n_slots, dtype=np.bool_)
    for e in range(len(block)):
        j = slot_of[block[e]]
        rows_at[j, local[owner[e]] + 1] = rows[e]
        has[j] = True
    byte_at = np.zeros(n_slots + 1, dtype=np.int64)
    for j in range(n_slots):
        total = 0
        for g in range(f):
            total += rows_at[j, g + 1]
            rows_at[j, g + 1] = total
        nbytes = total * slot_bytes[j]
        byte_at[j + 1] = byte_at[j] + ((nbytes + 7) & ~7)
    buf = np.zeros(byte_at[n_slots] // 8, dtype=np.int64).view(np.uint8)
    for e in range(len(block)):
        j = slot_of[block[e]]
        at = byte_at[j] + rows_at[j, local[owner[e]]] * slot_bytes[j]
        n = rows[e] * slot_bytes[j]
        buf[at : at + n] = data[offset[e] : offset[e] + n]
    return head, ok, rows_at, has, byte_at, buf


@njit(cache=True, nogil=True)
def write_blocks(
    kind: int,
    version: int,
    fields: IntArray,
    ids: IntArray,
    row_bytes: IntArray,
    rows_at: IntArray,
    src: Bytes,
    src_at: IntArray,
) -> tuple[Bytes, IntArray, bool]:  # pragma: no cover - compiled
    """F messages of one kind in the wire format, end to end: message g's header from
    fields[:, g] (ident, incarnation, tick, round, degree), then for each block b (ids
    ascending) it has rows of, rows rows_at[b, g]:rows_at[b, g + 1] (`row_bytes[b]` bytes
    each, at src[src_at[b]:] row 0), each padded to 8 bytes with zeros.

    Returns (bytes, each message's size, whether every header field fit its width)."""
    nb, f = len(ids), fields.shape[1]
    sizes = np.zeros(f, dtype=np.int64)
    k = np.zeros(f, dtype=np.int64)
    for g in range(f):
        size = HEADER_BYTES
        for b in range(nb):
            n = (rows_at[b, g + 1] - rows_at[b, g]) * row_bytes[b]
            if rows_at[b, g + 1] > rows_at[b, g]:
                k[g] += 1
                size += ENTRY_BYTES + ((n + 7) & ~7)
        sizes[g] = size
    offsets = np.zeros(f + 1, dtype=np.int64)
    for g in range(f):
        offsets[g + 1] = offsets[g] + sizes[g]
    buf = np.zeros(offsets[f], dtype=np.uint8)
    if not write_headers(buf, offsets, kind, version, k, fields):
        return buf, sizes, False
    for g in range(f):
        entry = offsets[g] + HEADER_BYTES
        at = entry + ENTRY_BYTES * k[g]
        for b in range(nb):
            rows = rows_at[b, g + 1] - rows_at[b, g]
            if rows <= 0:
                continue
            _put(buf, entry, ids[b], 2)
            _put(buf, entry + 4, rows, 4)
            entry += ENTRY_BYTES
            n = rows * row_bytes[b]
            first = src_at[b] + rows_at[b, g] * row_bytes[b]
            buf[at : at + n] = src[first : first + n]
            at += (n + 7) & ~7
    return buf, sizes, True
