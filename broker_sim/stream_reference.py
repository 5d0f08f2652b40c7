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
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.edges import add_in_order, by_rank
from coopsense.agents.link_memory import LinkMemory
from coopsense.agents.push import push_cells, refresh_phase
from coopsense.agents.streaming import epoch_of, split
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


class RunningSumSwarm:
    """Mass, running sums and per-link rho/baseline of every sensor."""

    def __init__(self, n: int, n_cells: int, dims: int, scenario: Scenario) -> None:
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
        # who heard whom lately, and where their beacons put them (rows: hearers)
        self.memory = LinkMemory(n, n, dims)
        self._geo_index = np.zeros(0, dtype=np.int64)
        self._in_range = np.zeros(0, dtype=bool)
        self._back_index = np.zeros(0, dtype=np.int64)
        self._back_in_range = np.zeros(0, dtype=bool)
        self.mass = np.zeros((n, n_cells, 2))
        self.sigma = np.zeros((n, n_cells, 2))
        self.injected = np.zeros(2)
        self.scale = np.zeros(2)  # sum of |mass| injected: what relative errors are taken of
        self.stranded = np.zeros(2)
        self.src = np.zeros(0, dtype=np.int64)  # sender j of link j -> i
        self.dst = np.zeros(0, dtype=np.int64)  # receiver i
        # rho of link k: what its receiver has credited so far, starting at the baseline
        self.rho = np.zeros((0, n_cells, 2))
        self.out_degree = np.zeros(n)
        # dead links not yet taken back, in (sender, receiver, close) order: the amount each
        # still carried, and the seq of the round the receiver first heard the sender after
        # the close (None: not yet)
        self.closing: list[tuple[int, int, FloatArray, int | None]] = []
        self.reclaimed = np.zeros(2)

    def inject(self, sensor: IntArray, cell: IntArray, value: FloatArray, var: FloatArray) -> None:
        flat, size = sensor * self.c + cell, self.n * self.c
        self.mass[..., 0] += np.bincount(flat, value / var, size).reshape(self.n, self.c)
        self.mass[..., 1] += np.bincount(flat, 1.0 / var, size).reshape(self.n, self.c)
        self.injected += [float(np.sum(value / var)), float(np.sum(1.0 / var))]
        self.scale += [float(np.sum(np.abs(value) / var)), float(np.sum(1.0 / var))]

    def relink(self, heard_src: IntArray, heard_dst: IntArray) -> None:
        """This tick's links: j -> i for every i whose beacon j heard (heard_src -> heard_dst)."""
        new_src, new_dst = heard_dst, heard_src  # j heard i, so j sends to i
        order = np.lexsort((new_src, new_dst))
        new_src, new_dst = new_src[order], new_dst[order]
        old = {(int(a), int(b)): k for k, (a, b) in enumerate(zip(self.src, self.dst, strict=True))}
        rho = np.zeros((len(new_src), self.c, 2))
        kept = set()
        for k, key in enumerate(zip(new_src.tolist(), new_dst.tolist(), strict=True)):
            was = old.get(key)
            if was is None:
                rho[k] = self.sigma[key[0]]  # the baseline: sigma before the first share owed
            else:
                rho[k] = self.rho[was]
                kept.add(was)
        for key, was in old.items():
            if was not in kept:  # died: what it carried and was not credited is stranded
                rest = self.sigma[key[0]] - self.rho[was]
                self.stranded += rest.sum(axis=0)
                self.closing.append((key[0], key[1], rest, None))
        self.closing.sort(key=lambda c: (c[0], c[1]))  # stable: a pair's closes stay in order
        self.src, self.dst, self.rho = new_src, new_dst, rho
        self.out_degree = np.bincount(new_src, minlength=self.n).astype(np.float64)

    def begin_tick(
        self,
        t: int,
        q: FloatArray,
        p: FloatArray,
        heard_src: IntArray,
        heard_dst: IntArray,
        geo_src: IntArray,
        geo_dst: IntArray,
        sc: Scenario,
    ) -> None:
        """After the beacon round: note who heard whom, then choose every D_j and relink.

        `heard_*` are the beacon deliveries, `geo_*` every pair in range (sorted by dst, src).
        """
        self.memory.note_beacons(t, heard_dst, heard_src, q[heard_src], p[heard_src])
        hearer, heard_from = self.receivers(t, q, sc)
        self.relink(heard_from, hearer)
        # a link held over from an earlier tick may be out of range now: never delivered
        self._geo_index, self._in_range = _lookup(geo_src, geo_dst, self.src, self.dst, self.n)
        # and the frames each sender j expects back from its receivers i (i -> j)
        self._back_index, self._back_in_range = _lookup(
            geo_src, geo_dst, self.dst, self.src, self.n
        )

    def receivers(self, t: int, q: FloatArray, sc: Scenario) -> tuple[IntArray, IntArray]:
        """(hearer j, sender i) pairs: i is in D_j this tick (`LinkMemory.receivers`)."""
        hold, r = sc.consensus.link_hold_ticks, sc.sensors.comm_range
        chosen = self.memory.receivers(t, q, np.arange(self.n), hold, r, sc.dt)
        hearer, heard_from = np.nonzero(chosen)
        return hearer.astype(np.int64), heard_from.astype(np.int64)

    def round_on_radio(
        self,
        t: int,
        ok_geo: BoolArray | None,
        geo_src: IntArray,
        geo_dst: IntArray,
        round_: int = 1,
    ) -> None:
        """One round, its frames delivered on the in-range pairs `ok_geo` says (None: all)."""
        delivered = self._in_range if ok_geo is None else self._in_range & ok_geo[self._geo_index]
        self.round(delivered, t * self.rounds + round_ - 1)
        self._handshake(epoch_of(t, round_), ok_geo, geo_src, geo_dst)
        got = slice(None) if ok_geo is None else ok_geo
        self.memory.last_heard[geo_dst[got], geo_src[got]] = t
        back = self._back_in_range
        heard_back = back if ok_geo is None else back & ok_geo[self._back_index]
        self.memory.last_missed[self.src[~heard_back], self.dst[~heard_back]] = t

    def _handshake(
        self, seq: int, ok_geo: BoolArray | None, geo_src: IntArray, geo_dst: IntArray
    ) -> None:
        """Take back the dead links this round settles, then note which were noticed."""
        if not self.closing:
            return
        j = np.array([c[0] for c in self.closing], dtype=np.int64)
        i = np.array([c[1] for c in self.closing], dtype=np.int64)

        def heard(src: IntArray, dst: IntArray) -> BoolArray:
            index, in_range = _lookup(geo_src, geo_dst, src, dst, self.n)
            return in_range if ok_geo is None else in_range & ok_geo[index]

        back, forth = heard(i, j), heard(j, i)
        settled = [
            k for k, c in enumerate(self.closing) if c[3] is not None and c[3] < seq and back[k]
        ]
        if settled:
            amounts = np.array([self.closing[k][2] for k in settled])
            returned = np.zeros_like(self.mass)
            senders = j[settled]
            add_in_order(returned, ((senders[s], amounts[s]) for s in by_rank(senders)))
            self.mass = self.mass + returned
            total = amounts.sum(axis=(0, 1))
            self.stranded -= total
            self.reclaimed += total
        gone = set(settled)
        self.closing = [
            (a, b, rest, seq if noticed is None and forth[k] else noticed)
            for k, (a, b, rest, noticed) in enumerate(self.closing)
            if k not in gone
        ]

    def stranded_fraction(self) -> float:
        """Share of the information injected so far that was stranded on dead links."""
        z_in = self.injected[1]
        return float(self.stranded[1] / z_in) if z_in > 0 else 0.0

    def round(self, delivered: BoolArray | None, counter: int) -> None:
        """Every sensor splits the cells it pushes (agents.push) and sends; `delivered[k]`:
        link k's frame arrived (None: all); `counter`: the round's number in the mission."""
        sends = self.out_degree > 0
        push, est = push_cells(
            self.mass, self.last_pushed, sends, counter, self.phase, self.tolerance, self.refresh
        )
        kept, share = split(self.mass, self.out_degree, push)
        self.mass, self.sigma = kept, self.sigma + share
        self.last_pushed = np.where(push, est, self.last_pushed)
        self.pushed += int(push.sum())
        ok = np.ones(len(self.src), dtype=bool) if delivered is None else delivered
        src, dst = self.src[ok], self.dst[ok]
        sigma_src = self.sigma[src]
        diff = sigma_src - self.rho[ok]
        total = np.zeros_like(self.mass)
        add_in_order(total, ((dst[s], diff[s]) for s in by_rank(dst)))
        self.mass = self.mass + total
        self.rho[ok] = sigma_src

    def in_flight(self) -> FloatArray:
        """(y, z) sent on live links and not yet credited."""
        if not len(self.src):
            return np.zeros(2)
        return np.asarray((self.sigma[self.src] - self.rho).sum(axis=(0, 1)), dtype=np.float64)

    def held(self) -> FloatArray:
        return np.asarray(self.mass.sum(axis=(0, 1)), dtype=np.float64)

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


def _lookup(
    geo_src: IntArray, geo_dst: IntArray, src: IntArray, dst: IntArray, n: int
) -> tuple[IntArray, BoolArray]:
    """Index of each pair (src, dst) among the in-range pairs (sorted by dst, src), and
    whether it is there at all."""
    keys, want = geo_dst * n + geo_src, dst * n + src
    if not len(keys):
        return np.zeros(len(want), dtype=np.int64), np.zeros(len(want), dtype=bool)
    index = np.minimum(np.searchsorted(keys, want), len(keys) - 1)
    return index.astype(np.int64), np.asarray(keys[index] == want, dtype=bool)
