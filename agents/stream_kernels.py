"""The streaming filter's per-entry loops, compiled: one pass where numpy would make twenty.

Crediting a round's frames touches every (link, cell) a frame carries: a few hundred cells a
frame, seven or so receivers each, every round. In numpy each step over those entries (find
the cell, check the link knows it, gather rho, subtract, scatter rho, add into the row's sums)
is a pass of its own; compiled with numba they are one loop, with the same float operations in
the same order (no fast-math: every addition is the IEEE one numpy would do, in the order
written here), so the results are the bits numpy's would be. The compiled code is cached next
to this file, so a process compiles it once.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
_NO_ROWS = np.zeros(0, dtype=np.int64)


@njit(cache=True, nogil=True)
def _credit(
    pair_row: IntArray,
    pair_slot: IntArray,
    first: IntArray,
    count: IntArray,
    cells: IntArray,
    sigma: FloatArray,
    known: BoolArray,
    rho: FloatArray,
    total: FloatArray,
    credited: FloatArray,
    mass: FloatArray,
) -> None:  # pragma: no cover - compiled; the oracle holds it to DESIGN.md §3.4
    c = mass.shape[1]
    for p in range(len(pair_row)):
        row, slot = pair_row[p], pair_slot[p]
        for q in range(first[p], first[p] + count[p]):
            cell = cells[q]
            if not known[slot, cell]:
                continue  # a cell unchanged since the link's birth credits nothing
            dy = sigma[q, 0] - rho[slot, cell, 0]
            dz = sigma[q, 1] - rho[slot, cell, 1]
            rho[slot, cell, 0] = sigma[q, 0]
            rho[slot, cell, 1] = sigma[q, 1]
            total[row, cell, 0] += dy
            total[row, cell, 1] += dz
            credited[row, 0] += dy
            credited[row, 1] += dz
        if p + 1 == len(pair_row) or pair_row[p + 1] != row:  # the row's last sender: mass +
            for k in range(c):
                mass[row, k, 0] = mass[row, k, 0] + total[row, k, 0]
                mass[row, k, 1] = mass[row, k, 1] + total[row, k, 1]
                total[row, k, 0] = 0.0
                total[row, k, 1] = 0.0


def credit(
    pair_row: IntArray,
    pair_slot: IntArray,
    first: IntArray,
    count: IntArray,
    cells: NDArray[Any],
    sigma: FloatArray,
    links: tuple[BoolArray, FloatArray],
    rows: tuple[FloatArray, FloatArray, FloatArray],
) -> None:
    """For each pair p (rows ascending, each row's senders in id order): credit row
    pair_row[p] with sigma - rho on the cells[q] its frame carries, q in
    first[p]..first[p]+count[p]-1, on its link `pair_slot[p]` where the link knows the cell,
    and set rho to sigma there; each row's credits are summed per cell from 0 in sender order,
    then added to its mass (DESIGN.md §3.4).

    `links`: the in-links' (known (slots, C), rho (slots, C, 2)); `rows`: (mass (rows, C, 2),
    a scratch of its shape, zero, and each row's credited (y, z) books)."""
    known, rho = links
    mass, total, credited = rows
    _credit(
        pair_row, pair_slot, first, count, np.asarray(cells, dtype=np.int64),
        np.ascontiguousarray(sigma), known, rho, total, credited, mass,
    )  # fmt: skip


@njit(cache=True, nogil=True)
def find_in(
    values: IntArray, starts: IntArray, frame: IntArray, ident: IntArray
) -> tuple[IntArray, BoolArray]:  # pragma: no cover - compiled
    """Where id `ident[k]` is among frame `frame[k]`'s rows of a column of sorted ids
    (`values`, frame f's at starts[f]:starts[f + 1]), and whether it is there at all."""
    at = np.zeros(len(frame), dtype=np.int64)
    found = np.zeros(len(frame), dtype=np.bool_)
    for k in range(len(frame)):
        lo, hi = starts[frame[k]], starts[frame[k] + 1]
        want = ident[k]
        a, b = lo, hi
        while a < b:
            mid = (a + b) // 2
            if values[mid] < want:
                a = mid + 1
            else:
                b = mid
        if a < hi and values[a] == want:
            at[k], found[k] = a, True
    return at, found


@njit(cache=True, nogil=True)
def take_baselines(
    row_ids: IntArray,
    frame: IntArray,
    slot: IntArray,
    base_to: IntArray,
    base_to_starts: IntArray,
    base_sizes: IntArray,
    base_cells: IntArray,
    base_cells_starts: IntArray,
    base: FloatArray,
    rho: FloatArray,
    start: FloatArray,
    known: BoolArray,
) -> None:  # pragma: no cover - compiled; the oracle holds it to DESIGN.md §3.5
    """For each pair k (sensor row_ids[k] heard frame frame[k] on in-link slot[k]): the
    baselines the frame brings for it start rho on the cells its link did not know."""
    for k in range(len(frame)):
        f = frame[k]
        lo, hi = base_to_starts[f], base_to_starts[f + 1]
        at = base_cells_starts[f]
        for r in range(lo, hi):
            if base_to[r] == row_ids[k]:
                s = slot[k]
                for q in range(at, at + base_sizes[r]):
                    cell = base_cells[q]
                    if not known[s, cell]:
                        rho[s, cell, 0], rho[s, cell, 1] = base[q, 0], base[q, 1]
                        start[s, cell, 0], start[s, cell, 1] = base[q, 0], base[q, 1]
                        known[s, cell] = True
                break
            at += base_sizes[r]


@njit(cache=True, nogil=True)
def _owes(fresh: IntArray, synced: IntArray, s: int, cell: int, c: int) -> bool:  # pragma: no cover
    """Whether out-link `s` may still owe its receiver `cell`'s baseline: the cell first
    changed on it after the key the receiver is synced at (DESIGN.md §3.5, §3.7)."""
    f = fresh[s, cell]
    return bool(f >= 0 and f * (c + 1) + cell > synced[s])


@njit(cache=True, nogil=True)
def _spread(mass: FloatArray) -> float:  # pragma: no cover - compiled
    """max - min of a row's estimates y / z where it holds information (0 where none)."""
    lo, hi = np.inf, -np.inf
    for k in range(mass.shape[0]):
        z = mass[k, 1]
        if z > 0:
            e = mass[k, 0] / z
            lo, hi = min(lo, e), max(hi, e)
    spread = hi - lo
    return spread if np.isfinite(spread) else 0.0


@njit(cache=True, nogil=True)
def _held(
    cell: int,
    changed: int,
    c: int,
    carried_upto: int,
    owed: IntArray,
    fresh: IntArray,
    synced: IntArray,
) -> bool:  # pragma: no cover - compiled; DESIGN.md §3.7
    """Under a budget, whether `cell` (last pushed at seq `changed`, of C = c cells) waits:
    its last push not carried yet, or its baseline owed on one of the links `owed` (those of
    the row with baselines pending)."""
    if changed >= 0 and changed * (c + 1) + cell > carried_upto:
        return True
    for s in owed:  # noqa: SIM110 - numba compiles a loop, not a generator
        if _owes(fresh, synced, s, cell, c):
            return True
    return False


@njit(cache=True, nogil=True)
def _push(
    rows: IntArray,
    degree: IntArray,
    due: int,
    tolerance: float,
    seq: int,
    mass: FloatArray,
    sigma: FloatArray,
    last_pushed: FloatArray,
    changed: IntArray,
    phase: NDArray[np.int32],
    newest: IntArray,
    slots: IntArray,
    by_row: IntArray,
    slot_epoch: IntArray,
    fresh: IntArray,
    fresh_any: BoolArray,
    synced: IntArray,
    budgeted: bool,
    carried_upto: IntArray,
    pushed: IntArray,
    sent: FloatArray,
) -> None:  # pragma: no cover - compiled; the oracle holds it to DESIGN.md §3.7
    c = mass.shape[1]
    for g in range(len(rows)):
        d = degree[g]
        if d == 0:
            continue  # no receivers: it keeps everything
        row = rows[g]
        threshold = tolerance * _spread(mass[row]) if tolerance != 0.0 else 0.0
        links_of = slots[by_row[g] : by_row[g + 1]]
        owed = links_of[fresh_any[links_of]] if budgeted else links_of[:0]  # baselines due
        divisor = 1.0 + d
        count, sy, sz = 0, 0.0, 0.0
        for k in range(c):
            z = mass[row, k, 1]
            if not z > 0:
                continue
            if budgeted and _held(k, changed[row, k], c, carried_upto[row], owed, fresh, synced):
                continue
            y = mass[row, k, 0]
            est = y / z
            if tolerance != 0.0:
                still = abs(est - last_pushed[row, k]) <= threshold  # never pushed: NaN, moved
                if still and phase[row, k] != due:
                    continue
            share_y, share_z = y / divisor, z / divisor
            mass[row, k, 0], mass[row, k, 1] = share_y, share_z
            sigma[row, k, 0] = sigma[row, k, 0] + share_y
            sigma[row, k, 1] = sigma[row, k, 1] + share_z
            last_pushed[row, k] = est
            before = changed[row, k]
            changed[row, k] = seq
            count += 1
            sy += share_y
            sz += share_z
            if before < newest[row]:  # first changed since some link's birth: its baseline
                for s in slots[by_row[g] : by_row[g + 1]]:
                    if before < slot_epoch[s]:
                        fresh[s, k] = seq
                        fresh_any[s] = True
        pushed[row] += count
        sent[row, 0] += d * sy
        sent[row, 1] += d * sz


def push(
    rows: IntArray,
    degree: IntArray,
    counter: int,
    refresh: int,
    tolerance: float,
    seq: int,
    state: tuple[FloatArray, FloatArray, FloatArray, IntArray, NDArray[np.int32], IntArray],
    links: tuple[IntArray, IntArray, IntArray, IntArray, BoolArray, IntArray],
    books: tuple[IntArray, FloatArray],
    carried_upto: IntArray | None = None,
) -> None:
    """The push rule (DESIGN.md §3.7) and the split, for every row of `rows` with receivers
    (`degree[k]` of them): where it holds mass (z > 0), a cell whose estimate y/z moved by
    more than `tolerance` times the spread of the row's estimates since its last push (or
    never pushed), or whose refresh is due (every `refresh` rounds, phase (cell + sensor) mod
    refresh; the round's `counter`), splits its mass into 1 + |D| shares: one kept, one added
    to sigma. With tolerance 0 every cell with mass is pushed. A cell first changed since a
    link's birth is marked fresh on that link (its receiver will need the baseline).

    `carried_upto` (per row, given when frames are cut to a budget): the key up to which the
    row's last frame carried its changes. Under a budget a cell is held (not pushed) while
    its last push is above it, or while a receiver may lack its baseline (its fresh key above
    the receiver's synced key): so a cut frame's backlog does not pile mass up in flight, and
    a cell a receiver does not hold yet does not move to a later key, where a cut frame could
    pass its old one without it (DESIGN.md §3.7).

    `state`: (mass, sigma, last_pushed, changed, phase, newest out-link epoch), per row;
    `links`: (slots of the rows' links, row k's at by_row[k]:by_row[k + 1], their epochs,
    fresh, fresh_any, synced keys); `books`: (pushed, sent), per row."""
    mass, sigma, last_pushed, changed, phase, newest = state
    slots, by_row, slot_epoch, fresh, fresh_any, synced = links
    pushed, sent = books
    _push(
        rows, degree, (-counter) % refresh, tolerance, seq, mass, sigma, last_pushed, changed,
        phase, newest, slots, by_row, slot_epoch, fresh, fresh_any, synced,
        carried_upto is not None, _NO_ROWS if carried_upto is None else carried_upto, pushed,
        sent,
    )  # fmt: skip


@njit(cache=True, nogil=True)
def fresh_baselines(
    slots: IntArray,
    owner: IntArray,
    upto: IntArray,
    changed: IntArray,
    fresh: IntArray,
    synced: IntArray,
    baseline: FloatArray,
) -> tuple[IntArray, IntArray, IntArray, FloatArray]:  # pragma: no cover - compiled; §3.5
    """For each out-link slots[k] of row owner[k], whose frame carries the cells up to key
    upto[k]: the cells first changed on it after the key its receiver is synced at (fresh
    key > synced), ascending, with their baselines, among those the frame carries (key <=
    upto). Returns (each link's pending count, carried or not; each link's count; the cells
    end to end; their (y, z) baselines). A key is seq * (C + 1) + cell (DESIGN.md §3.7)."""
    pending = np.zeros(len(slots), dtype=np.int64)
    sizes = np.zeros(len(slots), dtype=np.int64)
    c = fresh.shape[1]
    for k in range(len(slots)):
        s, row = slots[k], owner[k]
        for cell in range(c):
            if _owes(fresh, synced, s, cell, c):
                pending[k] += 1
                if changed[row, cell] * (c + 1) + cell <= upto[k]:
                    sizes[k] += 1
    total = 0
    for k in range(len(slots)):
        total += sizes[k]
    cells = np.empty(total, dtype=np.int64)
    values = np.empty((total, 2), dtype=np.float64)
    at = 0
    for k in range(len(slots)):
        s, row = slots[k], owner[k]
        if sizes[k] == 0:
            continue
        for cell in range(c):
            due = _owes(fresh, synced, s, cell, c)
            if due and changed[row, cell] * (c + 1) + cell <= upto[k]:
                cells[at] = cell
                values[at, 0], values[at, 1] = baseline[s, cell, 0], baseline[s, cell, 1]
                at += 1
    return pending, sizes, cells, values


@njit(cache=True, nogil=True)
def carried(
    rows: IntArray, changed: IntArray, threshold: IntArray, sigma: FloatArray
) -> tuple[IntArray, IntArray, FloatArray]:  # pragma: no cover - compiled; DESIGN.md §3.4
    """For each row rows[k]: the cells whose key (seq * (C + 1) + cell, from the seq of the
    last change) is above threshold[k], ascending, with their sigma. Returns (where each row's
    cells start, R + 1 of them; the cells; their sigma)."""
    c = changed.shape[1]
    starts = np.zeros(len(rows) + 1, dtype=np.int64)
    for k in range(len(rows)):
        n = 0
        for cell in range(c):
            ch = changed[rows[k], cell]
            if ch >= 0 and ch * (c + 1) + cell > threshold[k]:
                n += 1
        starts[k + 1] = starts[k] + n
    cells = np.empty(starts[len(rows)], dtype=np.int64)
    values = np.empty((starts[len(rows)], 2), dtype=np.float64)
    at = 0
    for k in range(len(rows)):
        row = rows[k]
        for cell in range(c):
            ch = changed[row, cell]
            if ch >= 0 and ch * (c + 1) + cell > threshold[k]:
                cells[at] = cell
                values[at, 0], values[at, 1] = sigma[row, cell, 0], sigma[row, cell, 1]
                at += 1
    return starts, cells, values


CELL_BYTES = 20  # a carried cell: its id (i4) and its sigma (2 x f8)
BASE_BYTES = 20  # a baseline: its cell (i4) and its value (2 x f8)


@njit(cache=True, nogil=True)
def _candidates(
    changed: IntArray,
    threshold: int,
    slots: IntArray,
    fresh: IntArray,
    fresh_any: BoolArray,
    synced: IntArray,
) -> tuple[IntArray, IntArray]:  # pragma: no cover - compiled
    """A row's cells above `threshold` (`changed`: its row), ascending: their keys, and the
    bytes each would take, its baselines to the receivers of `slots` included."""
    c = len(changed)
    n = 0
    for cell in range(c):
        if changed[cell] >= 0 and changed[cell] * (c + 1) + cell > threshold:
            n += 1
    keys = np.empty(n, dtype=np.int64)
    cost = np.empty(n, dtype=np.int64)
    q = 0
    for cell in range(c):
        key = changed[cell] * (c + 1) + cell
        if changed[cell] >= 0 and key > threshold:
            keys[q], cost[q] = key, CELL_BYTES
            for s in slots:
                if fresh_any[s] and _owes(fresh, synced, s, cell, c):
                    cost[q] += BASE_BYTES
            q += 1
    return keys, cost


@njit(cache=True, nogil=True)
def _prefix(keys: IntArray, cost: IntArray, room: int, c: int) -> tuple[IntArray, int]:
    """The cells of the longest prefix of `keys` in key order whose `cost` fits `room` (at
    least the first), ascending, and the key of its last."""
    if len(keys) == 0 or cost.sum() <= room:  # all of them fit: in cell order already
        return keys % (c + 1), keys[-1] if len(keys) else -1
    order = np.argsort(keys)  # keys differ (the cell is in them): any sort is this one
    used, take = 0, 0
    while take < len(keys) and (take == 0 or used + cost[order[take]] <= room):
        used += cost[order[take]]
        take += 1
    return np.sort(keys[order[:take]] % (c + 1)), keys[order[take - 1]]


@njit(cache=True, nogil=True)
def carried_within(
    rows: IntArray,
    changed: IntArray,
    threshold: IntArray,
    sigma: FloatArray,
    room: IntArray,
    whole: IntArray,
    links: tuple[IntArray, IntArray, IntArray, BoolArray, IntArray],
) -> tuple[IntArray, IntArray, FloatArray, IntArray]:  # pragma: no cover - compiled; §3.7
    """`carried`, cut to a budget: row rows[k] carries, of the cells above threshold[k],
    the longest prefix in key order (oldest change first, then cell) whose cells and
    baselines fit room[k] bytes (CELL_BYTES a cell, BASE_BYTES a baseline it brings a
    receiver, `fresh_baselines`' rule), and always the first (so that every frame moves its
    receivers on, even one over the budget). Returns `carried`'s three and each row's upto:
    the key of its last cell carried, whole[k] if it carries every one (a whole frame's key).

    `links`: (the rows' out-link slots, row k's at by_row[k]:by_row[k + 1], fresh, fresh_any,
    synced keys)."""
    slots, by_row, fresh, fresh_any, synced = links
    c = changed.shape[1]
    r = len(rows)
    starts = np.zeros(r + 1, dtype=np.int64)
    upto = np.empty(r, dtype=np.int64)
    most = 0
    for k in range(r):
        for cell in range(c):
            ch = changed[rows[k], cell]
            if ch >= 0 and ch * (c + 1) + cell > threshold[k]:
                most += 1
    cells = np.empty(most, dtype=np.int64)
    values = np.empty((most, 2), dtype=np.float64)
    at = 0
    for k in range(r):
        row = rows[k]
        keys, cost = _candidates(
            changed[row], threshold[k], slots[by_row[k] : by_row[k + 1]], fresh, fresh_any,
            synced,
        )  # fmt: skip
        chosen, last = _prefix(keys, cost, room[k], c)
        upto[k] = whole[k] if len(chosen) == len(keys) else last
        for cell in chosen:
            cells[at] = cell
            values[at, 0], values[at, 1] = sigma[row, cell, 0], sigma[row, cell, 1]
            at += 1
        starts[k + 1] = at
    return starts, cells[:at].copy(), values[:at].copy(), upto
