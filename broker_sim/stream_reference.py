"""The streaming running-sums filter (agents.streaming) for the whole swarm at once.

The reference simulation's copy of what every sensor does, vectorised over links: the same
push rule, split and credit order (agents.push, agents.edges.add_in_order), so the emulator's
sensors compute the same numbers. (Which cells a frame carries is the sensors' business: a
frame that arrives brings its receiver level with its sender on every cell, here as there.)
Because it sees every link at once it can also keep the books the sensors cannot: mass in
flight on live links and mass stranded on links that died. It also plays the
close handshake (agents.streaming): a dead link's rest goes back to its sender once the receiver
has heard a frame of the sender's after the close, and the sender then hears one of the
receiver's; the reference knows the amount at once, the handshake only decides when.

It does the work where the numbers move, as a sensor does. A sensor pushes a few of its cells a
round (agents.push), and on a link only the cells its sender pushed since the link's last
delivered frame carry anything: elsewhere sigma - rho is exactly 0.0. So the filter keeps,
per link and cell, whether it is `dirty` (pushed since), and credits, strands and takes back
only dirty cells. That changes no bit: adding 0.0 leaves a float as it is (no sigma or rho is
ever -0.0, so no difference is either), and every sum that skips zeros is a sequential one:
the credit order below, and the books' sums, which numpy always did row after row (a sum over
a leading axis is not pairwise: `_sequential_sum`). A link keeps its rho and dirty rows in a
slot of its own for its whole life, so that links coming and going move no rows.

Most links never lose a frame, and such a link is in step: its rho is its sender's sigma to
the bit, and a round's frame credits it with its sender's pushes of the round (sigma after
less sigma before, one array per sender, shared by all its links in step). Only a link that
lost a frame since (`behind`) copies its sender's sigma into its rho row and marks its dirty
cells, until a frame arrives and it is in step again; without loss no link ever does.

Credits go in the order a sensor node adds them (agents.edges.add_in_order): for each
receiver and cell, ((0 + d_1) + d_2) + ... over its senders ascending, then mass + that; the
links are kept sorted by (receiver, sender), and np.add.at adds in index order. Rows of the
(y, z) arrays are read and written as 16-byte items through complex128 views, as agents.rows
does, at the speed of 1-D indexing; the only complex arithmetic on them is addition, which is
the two float additions of y and z.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.edges import expand
from coopsense.agents.push import push_cells, refresh_phase
from coopsense.agents.streaming import epoch_of
from coopsense.broker_sim.swarm_links import SwarmLinks, lookup
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
Items = NDArray[np.complex128]  # (y, z) pairs as 16-byte items: a container, never arithmetic

NOT_YET = -1  # a dead link whose receiver has not heard its sender since the close
# take(out=) into a buffer: numpy buffers the output once more to check the indices unless
# told to clip them (these are in range: clipping changes none)
CLIP: Final = "clip"


def _items(a: FloatArray) -> Items:
    """A C-contiguous (..., 2) float64 array as a flat array of (y, z) items: a view, so that
    writes go through (reshape raises rather than copy)."""
    return a.view(np.complex128).reshape(-1, copy=False)


def _pairs(items: Items) -> FloatArray:
    """(y, z) items as a (k, 2) float64 array, a view, to do arithmetic on."""
    return items.view(np.float64).reshape(-1, 2)


class _Buffers:
    """Arrays kept from round to round for the hot path's temporaries, by name.

    A temporary with an entry per (link, cell) credited runs to 100 kB and more: malloc
    serves it from fresh pages and gives them back to the kernel when it is freed, so each
    round would fault them in again, at as much cost as the arithmetic done on them.
    """

    def __init__(self) -> None:
        self._ints: dict[str, IntArray] = {}
        self._items: dict[str, Items] = {}

    def ints(self, name: str, size: int) -> IntArray:
        """An int64 array of `size` (contents undefined)."""
        have = self._ints.get(name)
        if have is None or len(have) < size:
            have = self._ints[name] = np.empty(size + size // 4, dtype=np.int64)
        return have[:size]

    def items(self, name: str, size: int) -> Items:
        """`size` (y, z) items (contents undefined)."""
        have = self._items.get(name)
        if have is None or len(have) < size:
            have = self._items[name] = np.empty(size + size // 4, dtype=np.complex128)
        return have[:size]


class DeadLinks:
    """Dead links not yet taken back, in (sender, receiver, close) order.

    Per link: its ends, what it still carried when it died on the cells where that was
    anything (`cells`, ascending, and `rest`, (len(cells), 2)), and `noticed`, the seq of the
    round its receiver first heard its sender after the close (NOT_YET: not yet).
    """

    def __init__(self) -> None:
        self.src = np.zeros(0, dtype=np.int64)
        self.dst = np.zeros(0, dtype=np.int64)
        self.noticed = np.zeros(0, dtype=np.int64)
        self.cells: list[IntArray] = []
        self.rest: list[FloatArray] = []
        # where the frames back (receiver -> sender) and forth are among a tick's in-range
        # pairs (`lookup`), and the pairs they were looked up in (None: not yet)
        self._geo: tuple[IntArray, IntArray] | None = None
        self.back_at = self.forth_at = np.zeros(0, dtype=np.int64)
        self.back_in_range = self.forth_in_range = np.zeros(0, dtype=bool)

    def __len__(self) -> int:
        return len(self.src)

    def add(
        self,
        src: IntArray,
        dst: IntArray,
        cells: Sequence[IntArray],
        rest: Sequence[FloatArray],
        n: int,
    ) -> None:
        """Links that died now, behind those already dead; a pair's closes stay in order."""
        src, dst = np.concatenate([self.src, src]), np.concatenate([self.dst, dst])
        noticed = np.concatenate([self.noticed, np.full(len(cells), NOT_YET, dtype=np.int64)])
        order = np.argsort(src * n + dst, kind="stable")
        every_cells, every_rest = [*self.cells, *cells], [*self.rest, *rest]
        self.src, self.dst, self.noticed = src[order], dst[order], noticed[order]
        self.cells = [every_cells[k] for k in order.tolist()]
        self.rest = [every_rest[k] for k in order.tolist()]
        self._geo = None

    def look_up(self, geo_src: IntArray, geo_dst: IntArray, n: int) -> bool:
        """Find the links' frames among the in-range pairs `geo_*` (the same for all rounds of
        a tick: looked up once); whether any link has an end in range of the other."""
        if self._geo is None or self._geo[0] is not geo_src or self._geo[1] is not geo_dst:
            self._geo = geo_src, geo_dst
            self.back_at, self.back_in_range = lookup(geo_src, geo_dst, self.dst, self.src, n)
            self.forth_at, self.forth_in_range = lookup(geo_src, geo_dst, self.src, self.dst, n)
        return bool(self.back_in_range.any() or self.forth_in_range.any())

    def keep(self, mask: BoolArray) -> None:
        """Only the links where `mask` is set (the others were taken back)."""
        kept = np.flatnonzero(mask).tolist()
        self.src, self.dst, self.noticed = self.src[mask], self.dst[mask], self.noticed[mask]
        self.cells = [self.cells[k] for k in kept]
        self.rest = [self.rest[k] for k in kept]
        self.back_at, self.back_in_range = self.back_at[mask], self.back_in_range[mask]
        self.forth_at, self.forth_in_range = self.forth_at[mask], self.forth_in_range[mask]


class RunningSumSwarm:
    """Mass, running sums and per-link rho/baseline of every sensor."""

    def __init__(self, n: int, n_cells: int, scenario: Scenario) -> None:
        self.n, self.c = n, n_cells
        cons = scenario.consensus
        self.rounds, self.tolerance, self.refresh = (
            cons.iterations,
            cons.push_tolerance,
            cons.push_refresh,
        )
        self.phase = refresh_phase(np.arange(n, dtype=np.int64), n_cells, self.refresh)
        self.last_pushed = np.full((n, n_cells), np.nan)  # each cell's estimate at its last push
        self.pushed = 0  # cell-pushes so far, over all sensors
        self.mass = np.zeros((n, n_cells, 2))
        self.sigma = np.zeros((n, n_cells, 2))
        self.injected = np.zeros(2)
        self.scale = np.zeros(2)  # sum of |mass| injected: what relative errors are taken of
        self.stranded = np.zeros(2)
        # the live links j -> i, sorted by (receiver, sender)
        self.src = np.zeros(0, dtype=np.int64)  # sender j of link j -> i
        self.dst = np.zeros(0, dtype=np.int64)  # receiver i
        # Per link, in a slot of its own for its whole life (so that links coming and going
        # move no rows): rho, what its receiver has credited so far, starting at the baseline;
        # and dirty[., c], its sender pushed c since rho there was taken (elsewhere sigma[src]
        # equals rho to the bit, and the link carries nothing). A link whose every frame
        # arrived since its birth or its last lag is in step: its rho is its sender's sigma
        # to the bit, so it needs neither row (they hold anything), and what a frame credits
        # on it is its sender's sigma now less before the round's push, the same on every
        # such link of one sender. Only a link `behind` (a frame lost since) keeps its rows.
        self.slot = np.zeros(0, dtype=np.int64)  # of link k
        self._rho = np.zeros((0, n_cells, 2))
        self._dirty = np.zeros((0, n_cells), dtype=bool)
        self._behind = np.zeros(0, dtype=bool)
        self._slot_src = np.zeros(0, dtype=np.int64)  # the sender of a slot's link
        # the round's pushes: (sensor, cell) flat indices ascending, sigma after less before
        self._pushed = np.zeros(0, dtype=np.int64)
        self._pushed_by = np.zeros(n + 1, dtype=np.int64)  # where each sensor's start
        self._pushed_diff = np.zeros(0, dtype=np.complex128)
        self._free = np.zeros(0, dtype=np.int64)
        self.out_degree = np.zeros(n)
        # per sensor, twice (y, z): a pushed cell's mass splits into 1 + |D| shares
        self._divisor = np.ones((n, 2))
        self.closing = DeadLinks()
        self.reclaimed = np.zeros(2)
        # scratch of the credit sums, one item per (sensor, cell), all zero between rounds
        self._total = np.zeros(n * n_cells, dtype=np.complex128)
        self._links = np.zeros(0, dtype=np.int64)
        self._buffers = _Buffers()

    @property
    def rho(self) -> FloatArray:
        """(links, C, 2): rho of every live link, in link order (a copy)."""
        behind = self._behind.take(self.slot)
        return np.where(
            behind[:, None, None],
            self._rho.take(self.slot, axis=0),
            self.sigma.take(self.src, axis=0),
        )

    @property
    def dirty(self) -> BoolArray:
        """(links, C): where each live link's sender pushed since rho was taken (a copy)."""
        return self._dirty.take(self.slot, axis=0) & self._behind.take(self.slot)[:, None]

    def inject(self, sensor: IntArray, cell: IntArray, value: FloatArray, var: FloatArray) -> None:
        flat, size = sensor * self.c + cell, self.n * self.c
        self.mass[..., 0] += np.bincount(flat, value / var, size).reshape(self.n, self.c)
        self.mass[..., 1] += np.bincount(flat, 1.0 / var, size).reshape(self.n, self.c)
        self.injected += [float(np.sum(value / var)), float(np.sum(1.0 / var))]
        self.scale += [float(np.sum(np.abs(value) / var)), float(np.sum(1.0 / var))]

    def relink(self, heard_src: IntArray, heard_dst: IntArray) -> None:
        """This tick's links: j -> i for every i whose beacon j heard (heard_src -> heard_dst).

        A link that stays keeps its rho and dirty cells; a new one starts at the baseline, its
        sender's sigma before the first share owed on it; one that died is closed."""
        new_src, new_dst = heard_dst, heard_src  # j heard i, so j sends to i
        order = np.lexsort((new_src, new_dst))
        new_src, new_dst = new_src[order], new_dst[order]
        old_key, new_key = self.dst * self.n + self.src, new_dst * self.n + new_src
        if np.array_equal(old_key, new_key):
            return  # the links of last tick, as most ticks: nothing to move
        # both key arrays ascend (the links are sorted by receiver, then sender)
        was = np.minimum(np.searchsorted(old_key, new_key), max(len(old_key) - 1, 0))
        stays = old_key[was] == new_key if len(old_key) else np.zeros(len(new_key), dtype=bool)
        kept, born, was = np.flatnonzero(stays), np.flatnonzero(~stays), was[stays]
        died = np.ones(len(old_key), dtype=bool)
        died[was] = False
        self._close(np.flatnonzero(died))
        free = np.concatenate([self._free, self.slot[died]])
        if len(free) < len(born):
            free = np.concatenate([free, self._grow(len(born) - len(free))])
        slot = np.empty(len(new_key), dtype=np.int64)
        slot[kept], slot[born], self._free = self.slot[was], free[: len(born)], free[len(born) :]
        self._behind[slot[born]] = False  # in step from birth: rho starts at sigma
        self._slot_src[slot[born]] = new_src[born]
        self.src, self.dst, self.slot = new_src, new_dst, slot
        self.out_degree = np.bincount(new_src, minlength=self.n).astype(np.float64)
        self._divisor = np.repeat(1.0 + self.out_degree, 2).reshape(-1, 2)

    def _grow(self, more: int) -> IntArray:
        """`more` new slots and a quarter again, so that their rows are copied at few of the
        ticks links come and go; returns the new ones."""
        old = len(self._slot_src)
        new = old + more + (old + more) // 4
        rho, dirty = np.empty((new, self.c, 2)), np.zeros((new, self.c), dtype=bool)
        rho[:old], dirty[:old] = self._rho, self._dirty
        self._rho, self._dirty = rho, dirty
        self._behind = np.concatenate([self._behind, np.zeros(new - old, dtype=bool)])
        self._slot_src = np.concatenate([self._slot_src, np.zeros(new - old, dtype=np.int64)])
        return np.arange(old, new, dtype=np.int64)

    def _close(self, died: IntArray) -> None:
        """Links `died` (indices of the current links, ascending) died: what each carried and
        was not credited, sigma - rho on its dirty cells, is stranded, link after link."""
        if not len(died):
            return
        slots = self.slot.take(died)
        f, starts = _entries(self._lagging(slots), self.c)
        rest = self._owed(self.src.take(died), slots, f, starts)
        ends = starts[1:-1]
        cells, rests = (
            np.split(_rebased(f, starts, np.zeros_like(died), self.c), ends),
            np.split(rest, ends),
        )
        for r in rests:  # each link's sum, sequential over its cells, as the books always did
            self.stranded += _sequential_sum(r)
        self.closing.add(self.src.take(died), self.dst.take(died), cells, rests, self.n)

    def begin_tick(self, links: SwarmLinks) -> None:
        """After the beacon round: relink to the links chosen for the tick."""
        self.relink(links.dst, links.src)

    def round_on_radio(
        self,
        t: int,
        links: SwarmLinks,
        ok_geo: BoolArray | None,
        geo_src: IntArray,
        geo_dst: IntArray,
        round_: int = 1,
    ) -> None:
        """One round, its frames delivered on the in-range pairs `ok_geo` says (None: all)."""
        self.round(links.delivered(ok_geo), t * self.rounds + round_ - 1)
        self._handshake(epoch_of(t, round_), ok_geo, geo_src, geo_dst)

    def _handshake(
        self, seq: int, ok_geo: BoolArray | None, geo_src: IntArray, geo_dst: IntArray
    ) -> None:
        """Take back the dead links this round settles, then note which were noticed."""
        dead = self.closing
        if not len(dead) or not dead.look_up(geo_src, geo_dst, self.n):
            return  # no dead link's ends in range of each other: nothing heard, nothing settles
        back, forth = dead.back_in_range, dead.forth_in_range
        if ok_geo is not None:
            back, forth = back & ok_geo[dead.back_at], forth & ok_geo[dead.forth_at]
        noticed = dead.noticed
        settled = (noticed != NOT_YET) & (noticed < seq) & back
        dead.noticed = np.where((noticed == NOT_YET) & forth, seq, noticed)
        if settled.any():
            self._take_back(np.flatnonzero(settled))
            dead.keep(~settled)

    def _take_back(self, settled: IntArray) -> None:
        """The senders of the dead links `settled` (ascending) take back their rest: each
        sender's in close order, summed from 0, then mass + that; after the round's credits."""
        dead, c = self.closing, self.c
        links = settled.tolist()  # each sender's in close order: its terms in that order
        keys = np.concatenate([dead.src[k] * c + dead.cells[k] for k in links])
        rest = np.concatenate([dead.rest[k] for k in links])
        self._credit(keys, rest)
        # the books: every cell of every link, sequentially, in (sender, receiver, close) order
        total = _sequential_sum(rest)
        self.stranded -= total
        self.reclaimed += total

    def stranded_fraction(self) -> float:
        """Share of the information injected so far that was stranded on dead links."""
        z_in = self.injected[1]
        return float(self.stranded[1] / z_in) if z_in > 0 else 0.0

    def round(self, delivered: BoolArray | None, counter: int) -> None:
        """Every sensor splits the cells it pushes (agents.push) and sends; `delivered[k]`:
        link k's frame arrived (None: all); `counter`: the round's number in the mission."""
        if delivered is not None:
            self._fall_behind(np.flatnonzero(~delivered))
        self._push(counter)
        if len(self.src):
            self._deliver(self._all_links() if delivered is None else np.flatnonzero(delivered))

    def _fall_behind(self, lost: IntArray) -> None:
        """Links `lost` miss this round's frame: those in step take rows of their own, rho
        their sender's sigma before the push (as it is now) and nothing dirty yet."""
        slots = self.slot.take(lost)
        slots = slots[~self._behind.take(slots)]
        if len(slots):
            self._rho[slots] = self.sigma.take(self._slot_src.take(slots), axis=0)
            self._dirty[slots] = False
            self._behind[slots] = True

    def _lagging(self, slots: IntArray) -> BoolArray:
        """The dirty rows of the links in `slots` (a copy), none for a link in step."""
        rows = self._dirty.take(slots, axis=0)
        rows[~self._behind.take(slots)] = False
        return rows

    def _push(self, counter: int) -> None:
        """Split the pushed cells' mass as agents.streaming's `_push` does: a sensor keeps one
        share of mass / (1 + |D|) and adds one to sigma; its links' rho fall behind there."""
        push, est = push_cells(
            self.mass, self.last_pushed, self.out_degree > 0, counter, self.phase,
            self.tolerance, self.refresh,
        )  # fmt: skip
        flat = np.flatnonzero(push)  # (sensor, cell) items, sensor by sensor
        self._pushed = flat
        self._pushed_by = np.searchsorted(flat, np.arange(self.n + 1) * self.c)
        if not len(flat):
            self._pushed_diff = np.zeros(0, dtype=np.complex128)
            return
        mass, sigma = _items(self.mass), _items(self.sigma)
        # (the divisor's rows are pairs too: numpy broadcasts over rows of 2 slowly)
        share = _pairs(mass.take(flat)) / _pairs(_items(self._divisor).take(flat // self.c))
        mass[flat] = _items(share)
        before = sigma.take(flat)
        after = _pairs(before) + share
        sigma[flat] = _items(after)
        # what a link in step is credited: after - rho, and its rho is `before` to the bit
        self._pushed_diff = _items(np.subtract(after, _pairs(before), out=after))
        self.last_pushed.reshape(-1, copy=False)[flat] = est.reshape(-1).take(flat)
        self.pushed += len(flat)
        behind = self.slot[self._behind.take(self.slot)]
        if len(behind):
            self._dirty[behind] |= push.take(self._slot_src.take(behind), axis=0)

    def _all_links(self) -> IntArray:
        """0 .. links - 1 (kept: most rounds deliver every link)."""
        if len(self._links) != len(self.src):
            self._links = np.arange(len(self.src), dtype=np.int64)
        return self._links

    def _deliver(self, links: IntArray) -> None:
        """Credit sigma - rho on the dirty cells of `links` (ascending), whose frames arrived;
        their rho catch up with their senders' sigma on every cell, and they are in step.

        A link in step is credited its sender's pushes of the round (`_pushed_diff`); a link
        behind, sigma - rho on its dirty cells. Both go into one list, link by link, so that
        every receiver's cells get their senders' terms in sender order."""
        c, slots = self.c, self.slot.take(links)
        behind = self._behind.take(slots)
        src = self.src.take(links)
        start = self._pushed_by.take(src)
        count = self._pushed_by.take(src + 1) - start
        cells, values = self._pushed, self._pushed_diff
        if behind.any():
            late = np.flatnonzero(behind)
            f, starts = _entries(self._dirty.take(slots[late], axis=0), c)
            self._behind[slots[late]] = False
            start[late] = len(cells) + starts[:-1]
            count[late] = np.diff(starts)
            # their cells as (sender, cell) indices, as the pushes are
            cells = np.concatenate([cells, _rebased(f, starts, src[late], c)])
            values = np.concatenate([values, _items(self._owed(src[late], slots[late], f, starts))])
        link, at = expand(start, count)
        if not len(at):
            return
        total = len(at)
        keys = self._buffers.ints("keys", total)
        np.take(cells, at, out=keys, mode=CLIP)
        # sender's (j, cell) index to the receiver's (i, cell): + (i - j) * C per entry
        keys += ((self.dst.take(links) - src) * c).take(link)
        credits = values.take(at, out=self._buffers.items("new", total), mode=CLIP)
        self._credit(keys, _pairs(credits))

    def _credit(self, keys: IntArray, values: FloatArray) -> None:
        """mass[key] += the sum of its values, each (sensor, cell) item's summed from 0 in the
        order its values come (every key's in sender order), then mass + that:
        agents.edges.add_in_order's order, the one a sensor node credits in.

        np.add.at adds unbuffered, element after element in index order, so a key met twice
        gets ((0 + d_1) + d_2); on the (y, z) items a complex add is the two float adds.
        """
        total = self._total
        np.add.at(total, keys, _items(np.ascontiguousarray(values)))
        # + 0.0 elsewhere, as the sensors (and a dense sum) add it
        self.mass.reshape(-1, copy=False)[:] += total.view(np.float64)
        total[keys] = 0

    def _owed(self, src: IntArray, slots: IntArray, f: IntArray, starts: IntArray) -> FloatArray:
        """sigma - rho on the entries (`_entries`) of the links of senders `src` in slots
        `slots`: what each carries uncredited there."""
        c = self.c
        sent = _pairs(_items(self.sigma).take(_rebased(f, starts, src, c)))
        return sent - _pairs(_items(self._rho).take(_rebased(f, starts, slots, c)))

    def in_flight(self) -> FloatArray:
        """(y, z) sent on live links and not yet credited."""
        f, starts = _entries(self._lagging(self.slot), self.c)  # link by link
        return _sequential_sum(self._owed(self.src, self.slot, f, starts))

    def held(self) -> FloatArray:
        return _sequential_sum(self.mass.reshape(-1, 2))

    def mass_error(self) -> float:
        """|held + in flight + stranded - injected|, relative to the mass injected (y and z)."""
        books = self.held() + self.in_flight() + self.stranded
        scale = np.where(self.scale > 0, self.scale, 1.0)
        return float(np.max(np.abs(books - self.injected) / scale))

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        y, z = self.mass[..., 0], self.mass[..., 1]
        out = np.full(y.shape, np.nan)
        np.divide(y, z, out=out, where=z > 0)
        return out, z.copy()


def _sequential_sum(rows: FloatArray) -> FloatArray:
    """The (y, z) sums of (k, 2) rows added one after another, ((r_0 + r_1) + r_2) + ...:
    what numpy's sum over a leading axis does (not pairwise), at twice its speed; 0 if none."""
    if not len(rows):
        return np.zeros(2)
    return np.asarray(np.add.accumulate(rows, axis=0)[-1], dtype=np.float64)


def _entries(mask: BoolArray, c: int) -> tuple[IntArray, IntArray]:
    """The set entries of a (rows, c) mask, row by row and cell by cell, as flat indices
    row * c + cell, and where each row's entries start (rows + 1 of them: the end last)."""
    f = np.flatnonzero(mask)
    return f, np.searchsorted(f, np.arange(len(mask) + 1) * c)


def _rebased(f: IntArray, starts: IntArray, rows: IntArray, c: int) -> IntArray:
    """The entries (`_entries`) of row r as indices into row rows[r] of a (., c) array:
    rows[r] * c + cell (rows all 0: the cells)."""
    rebased: IntArray = f + np.repeat((rows - np.arange(len(rows))) * c, np.diff(starts))
    return rebased
