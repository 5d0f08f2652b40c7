"""Streaming ratio consensus with running sums, one sensor, sans-IO.

Each sensor holds, per cell, a value mass y and an information mass z; a measurement m with
variance V adds (m / V, 1 / V). Every round a sensor splits the mass of the cells it pushes
(`agents.push`) into 1 + |D| equal shares (D: the neighbours it sends to), keeps one, and adds
one share to its running sum sigma; its frame carries sigma. A receiver credits sigma - rho,
rho being the sigma it last credited on that link, so a lost frame loses nothing: the next one
carries the difference (Hadjicostis, Dominguez-Garcia, Vaidya, IEEE TAC 2016). y / z then
tracks the inverse-variance mean of every measurement the sensor's part of the swarm has made:
the centralized estimate.

Frames carry only what changed. A receiver credits sigma - rho, so a cell whose sigma did not
move since the receiver's rho was taken carries nothing and is left out. Each receiver says,
per link, the newest frame up to which its rho equals the sender's sigma on every cell (it is
*synced* there: the newest frame of the sender's it credited); a frame carries every cell
changed since the oldest synced frame among its receivers (a new link: since its birth). So
every frame that arrives brings its receiver's rho level with the sender's sigma on every cell,
exactly as a frame carrying the whole map would: a lost frame still loses nothing, and the
receiver's mass is, to the last bit, what it would be if frames carried everything. A frame
names each receiver's base (the synced frame it was built on); a receiver synced at or past it
is synced at the frame once it has credited it, one that is not (a frame of a forger, say)
credits what came and stays synced where it was.

Links come and go as the sensors move. A link j -> i is born when i joins D_j; its baseline
is j's sigma just before its first frame to i, the receiver's rho to start from. Only the
cells that changed since the link's birth need it: j attaches the baseline of a cell to the
frames that carry it until i is synced past the frame that first carried it. A frame names its
receivers, so i credits nothing once it is no longer one: what was in flight is stranded on
the dead link.

Stranded mass is taken back by a handshake. When i leaves D_j, j keeps the link's final sigma
and the sequence number of its first frame that did not name i. The first frame of j's that i
takes at or after that number closes the link at i for good (frames are taken in sequence
order only), and i then reports the link's final rho until j acknowledges; every frame also
says, per sender, the newest frame taken from it. j takes back sigma_final - rho on the
report, or sigma_final - baseline once i has taken j's frames past the close without
reporting the link (it never held it). What stays stranded is what was on a link whose ends
never hear each other again: total injected = mass held + in flight on live links + stranded.

A sensor that crashes takes its mass with it. Its new incarnation starts from the mass of its
last checkpoint (`restore`), counted in the books as put in anew (`restored`), and starts every
link afresh. Were it not restored, the loss would compound: a crash takes the sensor's share of
every cell the swarm knows (1/N near consensus), so after k crashes a cell no one has read for
a while holds (1 - 1/N)^k of its information and its next reading outweighs all the earlier
ones. Near consensus a sensor's mass has the swarm's ratio y / z in every cell, so restoring it
gives such a cell back, to rounding, the share it lost; only what changed between the
checkpoint and the crash is lost or counted twice. Its neighbours, hearing the new incarnation,
forget their links with the old one in both directions (`forget`): what was on them is
stranded, and each end keeps the link's total in its books (`link_books`' "forgot_out" and
"forgot_in"), so the swarm's books still match up. The new incarnation takes no link born
before its first tick (`since`): those were the old one's. `swarm_mass_error` then balances to
rounding once each crashed incarnation's books, taken at its crash, are counted: its mass held
then as lost, and each restored mass as put in.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.edges import add_in_order
from coopsense.agents.fusion import Index
from coopsense.agents.push import push_cells, refresh_phase, round_counter
from coopsense.agents.rows import put_rows, take_rows
from coopsense.protocol.frames import RoundFrame
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
Blocks = dict[str, NDArray[Any]]

NEVER = -(2**62)  # a sequence number before every frame
ACK_TICKS = 5  # ticks a sensor keeps saying what it took from a sender, or that it took back


def split(
    mass: FloatArray, out_degree: FloatArray, push: BoolArray
) -> tuple[FloatArray, FloatArray]:
    """(kept, share) of every row's mass (rows, C, 2): on a pushed cell mass / (1 + |D|) each,
    elsewhere the row keeps everything (`push` is False wherever a row has no receivers)."""
    share = mass / (1.0 + out_degree).reshape(-1, *([1] * (mass.ndim - 1)))
    pushed = push[..., None]
    return np.where(pushed, share, mass), np.where(pushed, share, 0.0)


def epoch_of(tick: int, round_: int) -> int:
    """A (tick, round) as one sortable number: a link's epoch, a frame's sequence number."""
    return tick * 1024 + round_


@dataclass
class _Outgoing:
    """Link me -> receiver, at me."""

    epoch: int  # seq of its first frame
    baseline: FloatArray  # my sigma just before that frame
    synced: int  # the newest frame of mine the receiver says it holds in full
    fresh: list[tuple[int, IntArray]] = field(default_factory=list)  # (seq, cells first sent)

    def sent(self, sigma: FloatArray) -> float:
        """Information (z) sent on this link so far: what sigma gained since its birth."""
        return float(np.add.reduce(sigma[:, 1] - self.baseline[:, 1]))


@dataclass
class _Incoming:
    """Link sender -> me, at me."""

    epoch: int
    rho: FloatArray  # what I credited, per cell (where `known`; elsewhere the baseline)
    known: BoolArray
    start: FloatArray  # the baseline, where known
    synced: int  # the newest frame of the sender's up to which rho equals its sigma

    def credited(self) -> float:
        """Information (z) credited on this link so far: what rho gained since the baseline."""
        return float(np.add.reduce((self.rho[:, 1] - self.start[:, 1])[self.known]))


@dataclass
class _Closing:
    """A dead link me -> i, at me, until its uncredited rest is taken back."""

    sigma: FloatArray  # my sigma in the last frame that named i
    baseline: FloatArray
    closed_seq: int  # seq of my first frame that did not name i


@dataclass
class _Report:
    """A dead link j -> me: its final rho on the cells I knew, reported until j takes it back."""

    cells: IntArray
    rho: FloatArray
    credited: float


@dataclass
class RunningSumSensor:
    """One sensor's side of the filter: its mass, running sum, links and books.

    `me` is the sensor's id, `rounds` the consensus rounds per tick, `tolerance` and `refresh`
    the push rule's (`agents.push`).
    """

    n_cells: int
    me: int = 0
    rounds: int = 5
    tolerance: float = 0.0
    refresh: int = 50
    mass: FloatArray = field(init=False)
    sigma: FloatArray = field(init=False)
    changed: IntArray = field(init=False)  # per cell: seq of its last push
    last_pushed: FloatArray = field(init=False)  # per cell: the estimate at its last push
    out: dict[int, _Outgoing] = field(default_factory=dict)
    into: dict[int, _Incoming] = field(default_factory=dict)
    seen: dict[int, int] = field(default_factory=dict)  # per sender: newest frame's seq
    seen_tick: dict[int, int] = field(default_factory=dict)  # ... and the tick it came
    closing: dict[int, dict[int, _Closing]] = field(default_factory=dict)  # by (i, epoch)
    closed: dict[tuple[int, int], _Report] = field(default_factory=dict)  # by (j, epoch)
    reclaim_acks: dict[tuple[int, int], int] = field(default_factory=dict)  # -> tick said
    # links into me born before this (my first tick's seq) were my previous incarnation's
    since: int = NEVER
    # links with a previous incarnation of their other end: (other end, epoch, z total)
    forgot_out: list[tuple[int, int, float]] = field(default_factory=list)  # sent on them
    forgot_in: list[tuple[int, int, float]] = field(default_factory=list)  # credited on them
    stale: int = 0
    links_born: int = 0
    links_died: int = 0
    pushed: int = 0  # cell-pushes so far
    carried: int = 0  # cells carried in frames so far
    # the books, as (y, z) totals: injected = held + sent - credited over the whole swarm
    injected: FloatArray = field(default_factory=lambda: np.zeros(2))
    sent: FloatArray = field(default_factory=lambda: np.zeros(2))
    credited: FloatArray = field(default_factory=lambda: np.zeros(2))  # reclaimed included
    reclaimed: FloatArray = field(default_factory=lambda: np.zeros(2))
    restored: FloatArray = field(default_factory=lambda: np.zeros(2))  # from a checkpoint

    def __post_init__(self) -> None:
        c = self.n_cells
        self.mass, self.sigma = np.zeros((c, 2)), np.zeros((c, 2))
        self.changed = np.full(c, NEVER, dtype=np.int64)
        self.last_pushed = np.full(c, np.nan)
        self._phase = refresh_phase(np.array([self.me], dtype=np.int64), c, self.refresh)

    @classmethod
    def of(cls, scenario: Scenario, me: int) -> RunningSumSensor:
        cons = scenario.consensus
        return cls(
            scenario.grid.n_cells, me, cons.iterations, cons.push_tolerance, cons.push_refresh
        )

    def inject(self, cells: Index, value: FloatArray, variance: FloatArray) -> None:
        """Fold own measurements in: (m / V, 1 / V) per observed cell."""
        self.mass[cells, 0] += value / variance
        self.mass[cells, 1] += 1.0 / variance
        self.injected += [float(np.sum(value / variance)), float(np.sum(1.0 / variance))]

    def restore(self, mass: FloatArray) -> None:
        """Start from a checkpoint's `mass` (cells, 2), before the first tick: the books count
        it as injected anew (`restored`); every link starts afresh all the same."""
        self.mass = mass.copy()
        self.restored += mass.sum(axis=0)

    # -- sending --------------------------------------------------------------------------

    def send(self, tick: int, round_: int, receivers: IntArray) -> Blocks:
        """Push over `receivers` (sorted ids) and return this round's frame blocks."""
        seq = epoch_of(tick, round_)
        self._relink(seq, receivers)
        self._push(tick, round_, len(receivers), seq)
        bases = [self.out[i].synced for i in receivers.tolist()]
        cells = (self.changed > min(bases, default=seq)).nonzero()[0]
        self.carried += len(cells)
        for key in [k for k, at in self.reclaim_acks.items() if at < tick - ACK_TICKS]:
            del self.reclaim_acks[key]
        blocks: Blocks = {
            "stream.cells": cells.astype("<i4"),
            "stream.sigma": take_rows(self.sigma, cells),
            "stream.to": receivers.astype("<i4"),
            "stream.to_link": np.array(
                [(self.out[i].epoch, b) for i, b in zip(receivers.tolist(), bases, strict=True)],
                dtype="<i8",
            ).reshape(-1, 2),
        }
        blocks |= self._heard_blocks(tick)
        blocks |= self._baseline_blocks(receivers)
        blocks |= self._handshake_blocks()
        return blocks

    def _relink(self, seq: int, receivers: IntArray) -> None:
        """Close the links to those no longer in D, open links to those new in it."""
        current = set(receivers.tolist())
        for gone in [i for i in self.out if i not in current]:
            link = self.out.pop(gone)
            self.closing.setdefault(gone, {})[link.epoch] = _Closing(
                self.sigma.copy(), link.baseline, seq
            )
            self.links_died += 1
        for i in current - self.out.keys():
            self.out[i] = _Outgoing(seq, self.sigma.copy(), seq - 1)
            self.links_born += 1

    def _push(self, tick: int, round_: int, degree: int, seq: int) -> None:
        """Split the mass of the cells the push rule picks over `degree` receivers."""
        counter = round_counter(tick, round_, self.rounds)
        sends = np.array([degree > 0])
        push, est = push_cells(
            self.mass[None], self.last_pushed[None], sends, counter, self._phase,
            self.tolerance, self.refresh,
        )  # fmt: skip
        cells = push[0].nonzero()[0]
        if not len(cells):
            return
        share = take_rows(self.mass, cells) / (1.0 + float(degree))
        put_rows(self.mass, cells, share)
        put_rows(self.sigma, cells, take_rows(self.sigma, cells) + share)
        self.last_pushed[cells] = est[0].take(cells)
        # a cell whose last change came before a link's birth changes now for the first
        # time on that link: the receiver needs its baseline
        before = self.changed[cells]
        self.changed[cells] = seq
        self.pushed += len(cells)
        self.sent += degree * np.add.reduce(share, axis=0)
        for link in self.out.values():
            first = before < link.epoch
            if first.any():
                link.fresh.append((seq, cells[first]))

    def _heard_blocks(self, tick: int) -> Blocks:
        """Per sender heard in the last ACK_TICKS ticks (or that I hold a link from): the
        newest frame taken, and my link from it (epoch and the frame up to which I am synced;
        -1 for none)."""
        lately = tick - ACK_TICKS
        senders = sorted(j for j, at in self.seen_tick.items() if at >= lately or j in self.into)
        rows = []
        for j in senders:
            link = self.into.get(j)
            rows.append(
                (self.seen[j], -1, -1) if link is None else (self.seen[j], link.epoch, link.synced)
            )
        return {
            "stream.from": np.array(senders, dtype="<i4"),
            "stream.from_link": np.array(rows, dtype="<i8").reshape(-1, 3),
        }

    def _baseline_blocks(self, receivers: IntArray) -> Blocks:
        """The baselines of the cells a receiver may not hold: first changed on its link after
        the frame it is synced at. Each was changed since every receiver's base, so it is
        among the carried cells."""
        to, sizes, where, values = [], [], [], []
        for i in receivers.tolist():
            link = self.out[i]
            if link.fresh and link.fresh[0][0] <= link.synced:
                link.fresh = [(s, c) for s, c in link.fresh if s > link.synced]
            if not link.fresh:
                continue
            # each entry is sorted, and no cell is in two (it changes for the first time once)
            fresh = link.fresh
            mine = (
                fresh[0][1] if len(fresh) == 1 else np.sort(np.concatenate([c for _, c in fresh]))
            )
            to.append(i)
            sizes.append(len(mine))
            where.append(mine)
            values.append(take_rows(link.baseline, mine))
        if not to:
            return {}
        return {
            "stream.base_to": np.array(to, dtype="<i4"),
            "stream.base_sizes": np.array(sizes, dtype="<i4"),
            "stream.base_cells": np.concatenate(where).astype("<i4"),
            "stream.base": np.concatenate(values),
        }

    def _handshake_blocks(self) -> Blocks:
        """My dead in-links' final rho, until taken back, and what I took back, for a while."""
        blocks: Blocks = {}
        if self.closed:
            keys = sorted(self.closed)
            reports = [self.closed[k] for k in keys]
            blocks["stream.closed_to"] = np.array([j for j, _ in keys], dtype="<i4")
            blocks["stream.closed_link"] = np.array(
                [(e, len(r.cells)) for (_, e), r in zip(keys, reports, strict=True)], dtype="<i8"
            )
            blocks["stream.closed_cells"] = np.concatenate([r.cells for r in reports]).astype("<i4")
            blocks["stream.closed_rho"] = np.concatenate([r.rho for r in reports])
        if self.reclaim_acks:
            keys = sorted(self.reclaim_acks)
            blocks["stream.reclaimed_to"] = np.array([i for i, _ in keys], dtype="<i4")
            blocks["stream.reclaimed_epoch"] = np.array([e for _, e in keys], dtype="<i8")
        return blocks

    # -- receiving ------------------------------------------------------------------------

    def receive(self, frames: list[RoundFrame], tick: int = 0) -> None:
        """Credit every frame (sorted by sender) that names me, close links that no longer do,
        and take back the rest of my own dead links that these frames settle (`tick`: now).

        A frame no newer than one already taken from its sender (late, or a duplicate) is
        counted in `stale` and changes nothing: its sigma is already covered.
        """
        segments: list[tuple[IntArray, FloatArray]] = []
        taken: list[tuple[RoundFrame, int]] = []  # with what it says it took from me
        for f in frames:
            j, seq = f.sender, epoch_of(f.tick, f.round)
            if seq <= self.seen.get(j, -1):
                self.stale += 1
                continue
            self.seen[j], self.seen_tick[j] = seq, tick
            seen, epoch, synced = self._heard_of_me(f)
            taken.append((f, seen))
            link = self.out.get(j)
            if link is not None and epoch == link.epoch and synced > link.synced:
                link.synced = synced  # j holds my sums in full up to that frame of mine
            if "stream.reclaimed_to" in f.blocks:
                mine = f.get("stream.reclaimed_to") == self.me
                for e in f.get("stream.reclaimed_epoch")[mine].tolist():
                    self.closed.pop((j, int(e)), None)
            segment = self._credit(j, f, seq)
            if segment is not None:
                segments.append(segment)
        if segments:
            total = np.zeros((self.n_cells, 2))
            add_in_order(total, segments)
            self.mass = self.mass + total
            self.credited += np.add.reduce(total, axis=0)
        self._reclaim(taken, tick)

    def _credit(self, j: int, f: RoundFrame, seq: int) -> tuple[IntArray, FloatArray] | None:
        """What frame f of sender j credits me with (cells, sigma - rho), if it names me."""
        to = f.get("stream.to").tolist()
        row = to.index(self.me) if self.me in to else -1
        epoch, base = f.get("stream.to_link")[row].tolist() if row >= 0 else (-1, -1)
        link = self.into.get(j)
        if link is not None and link.epoch != epoch:
            # j no longer sends to me on that link: it is closed here for good
            cells = link.known.nonzero()[0]
            self.closed[(j, link.epoch)] = _Report(cells, link.rho[cells], link.credited())
            del self.into[j]
            link = None
        if row < 0 or epoch < self.since:
            return None  # not for me, or for my previous incarnation
        if link is None:
            c = self.n_cells
            link = self.into[j] = _Incoming(
                epoch, np.zeros((c, 2)), np.zeros(c, dtype=bool), np.zeros((c, 2)), epoch - 1
            )
        if "stream.base_to" in f.blocks:
            self._take_baselines(link, f)
        take, new = f.get("stream.cells").astype(np.intp), f.get("stream.sigma")
        held = link.known[take]
        if not held.all():  # cells unchanged since the link's birth credit nothing
            take, new = take[held], new[held]
        diff = new - take_rows(link.rho, take)
        put_rows(link.rho, take, new)
        if link.synced >= base:
            link.synced = seq
        return take, diff

    def _take_baselines(self, link: _Incoming, f: RoundFrame) -> None:
        """Start rho from the baseline on the cells f brings one for and I did not know."""
        to = f.get("stream.base_to").tolist()
        if self.me not in to:
            return
        k = to.index(self.me)
        sizes = f.get("stream.base_sizes").tolist()
        at = sum(sizes[:k])
        cells = f.get("stream.base_cells")[at : at + sizes[k]].astype(np.intp)
        values = f.get("stream.base")[at : at + sizes[k]]
        new = ~link.known[cells]
        cells, values = cells[new], values[new]
        put_rows(link.rho, cells, values)
        put_rows(link.start, cells, values)
        link.known[cells] = True

    def _heard_of_me(self, f: RoundFrame) -> tuple[int, int, int]:
        """(seen, epoch, synced) of f's sender about me: the newest frame of mine it took, its
        link from me and how far it is synced on it (-1: none)."""
        heard = f.get("stream.from").tolist()
        if self.me not in heard:
            return -1, -1, -1
        seen, epoch, synced = f.get("stream.from_link")[heard.index(self.me)].tolist()
        return int(seen), int(epoch), int(synced)

    def _reclaim(self, frames: list[tuple[RoundFrame, int]], tick: int) -> None:
        """Take back what my dead links to these frames' senders still carried."""
        amounts: list[FloatArray] = []
        for f, seen in frames:  # sorted by sender, then (below) by epoch
            i = f.sender
            mine = self.closing.get(i, {})
            if not mine and "stream.closed_to" not in f.blocks:
                continue
            reported = self._reports_for_me(f)
            for e in reported:
                if e not in mine:
                    self.reclaim_acks[(i, e)] = tick  # taken back already: say so again
            for e in sorted(mine):
                c, report = mine[e], reported.get(e)
                if report is None and seen < c.closed_seq:
                    continue  # i may still hold that link: wait
                amount = c.sigma - c.baseline
                if report is not None:
                    cells, rho = report
                    amount[cells] = c.sigma[cells] - rho
                amounts.append(amount)
                del mine[e]
                self.reclaim_acks[(i, e)] = tick
            if not mine:
                self.closing.pop(i, None)
        if amounts:
            back = np.zeros_like(self.mass)
            add_in_order(back, ((_EVERY_CELL, a) for a in amounts))
            self.mass = self.mass + back
            total = np.sum(amounts, axis=(0, 1))
            self.credited += total
            self.reclaimed += total

    def _reports_for_me(self, f: RoundFrame) -> dict[int, tuple[IntArray, FloatArray]]:
        """The closed-link reports in f meant for me, by epoch: (cells, final rho)."""
        to = f.get("stream.closed_to")
        if not len(to) or self.me not in to.tolist():
            return {}
        link = f.get("stream.closed_link")
        starts = np.concatenate([[0], np.cumsum(link[:, 1])]).tolist()
        cells, rho = f.get("stream.closed_cells"), f.get("stream.closed_rho")
        out = {}
        for k in np.flatnonzero(to == self.me).tolist():
            lo, hi = starts[k], starts[k + 1]
            out[int(link[k, 0])] = (cells[lo:hi].astype(np.int64), rho[lo:hi])
        return out

    def forget(self, j: int) -> None:
        """Sensor j is reborn as a new incarnation: drop every link with the old one, live or
        closing, in both directions. What they carried is stranded; their totals stay in the
        books (`forgot_out`, `forgot_in`), for `swarm_mass_error` to match with the old
        incarnation's books at its crash."""
        out = self.out.pop(j, None)
        if out is not None:
            self.forgot_out.append((j, out.epoch, out.sent(self.sigma)))
        for e, c in sorted(self.closing.pop(j, {}).items()):
            self.forgot_out.append((j, e, float(np.add.reduce(c.sigma[:, 1] - c.baseline[:, 1]))))
        into = self.into.pop(j, None)
        if into is not None:
            self.forgot_in.append((j, into.epoch, into.credited()))
        for key in [k for k in sorted(self.closed) if k[0] == j]:
            self.forgot_in.append((j, key[1], self.closed.pop(key).credited))
        self.seen.pop(j, None)
        self.seen_tick.pop(j, None)

    # -- what it knows ---------------------------------------------------------------------

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        """(y / z, z): the estimate (NaN where no information) and the confidence."""
        y, z = self.mass[:, 0], self.mass[:, 1]
        out = np.full(self.n_cells, np.nan)
        np.divide(y, z, out=out, where=z > 0)
        return out, z.copy()

    def books(self) -> dict[str, float]:
        """This sensor's share of the swarm's books (see `swarm_mass_error`)."""
        held = self.mass.sum(axis=0)
        return {
            "links_born": float(self.links_born),
            "links_died": float(self.links_died),
            "pushed": float(self.pushed),
            "carried": float(self.carried),
            "injected_y": float(self.injected[0]),
            "injected_z": float(self.injected[1]),
            "held_y": float(held[0]),
            "held_z": float(held[1]),
            "sent_y": float(self.sent[0]),
            "sent_z": float(self.sent[1]),
            "credited_y": float(self.credited[0]),
            "credited_z": float(self.credited[1]),
            "reclaimed_z": float(self.reclaimed[1]),
            "restored_y": float(self.restored[0]),
            "restored_z": float(self.restored[1]),
            "closing": float(sum(map(len, self.closing.values()))),
        }

    def link_books(self) -> dict[str, list[list[float]]]:
        """Both ends' view of every link this sensor is on, as information (z) totals, for
        `swarm_mass_error` to match up across the swarm: what I sent on each of my links
        (live and dead, not yet taken back) and what I credited on each link into me."""
        return {
            "out": [[i, o.epoch, o.sent(self.sigma)] for i, o in self.out.items()],
            "closing": [
                [i, e, float(np.add.reduce(c.sigma[:, 1] - c.baseline[:, 1]))]
                for i, by_epoch in self.closing.items()
                for e, c in by_epoch.items()
            ],
            "into": [[j, link.epoch, link.credited()] for j, link in self.into.items()],
            "closed": [[j, e, r.credited] for (j, e), r in self.closed.items()],
            "forgot_out": [[i, e, z] for i, e, z in self.forgot_out],
            "forgot_in": [[j, e, z] for j, e, z in self.forgot_in],
        }


_EVERY_CELL = slice(None)


Books = dict[str, float]
LinkBooks = dict[str, Any]


def swarm_mass_error(
    books: dict[int, Books],
    links: dict[int, LinkBooks],
    crashed: Sequence[tuple[int, Books, LinkBooks]] = (),
) -> float:
    """|held + lost + in flight - injected| of the information (z) over the whole swarm,
    relative to what was injected, from each running sensor's `books` and `link_books` and
    each crashed incarnation's, taken at its crash (`crashed`: (sensor, books, link books));
    what a crashed one held then is lost (`lost_mass`).

    In flight on a link j -> i, live or dead and not yet taken back, is what j sent on it
    minus what i credited on it (nothing, if i never held it). A frame counted twice, or a
    share created, shows here; the local books cannot see it.
    """
    every = [*links.items(), *((i, lb) for i, _, lb in crashed)]
    credited = _credited(every)
    in_flight = 0.0
    for j, book in every:
        for i, epoch, sent in [*book["out"], *book["closing"], *book.get("forgot_out", ())]:
            in_flight += sent - credited.get((j, int(i), int(epoch)), 0.0)
    ledgers = _ledgers(books, crashed)
    total_in = sum(_taken_in(b) for b in ledgers)
    balance = sum(b["held_z"] for b in ledgers) + in_flight
    return abs(balance - total_in) / total_in if total_in > 0 else 0.0


def stranded_mass(
    books: dict[int, Books],
    links: dict[int, LinkBooks],
    crashed: Sequence[tuple[int, Books, LinkBooks]] = (),
) -> float:
    """What the links forgotten on a restart carried uncredited (sent less credited, as
    `swarm_mass_error` counts it), relative to what the whole swarm took in: stranded for
    good, since neither end will ever take it back."""
    every = [*links.items(), *((i, lb) for i, _, lb in crashed)]
    credited = _credited(every)
    stranded = sum(
        sent - credited.get((j, int(i), int(epoch)), 0.0)
        for j, book in every
        for i, epoch, sent in book.get("forgot_out", ())
    )
    return _share(stranded, books, crashed)


def _credited(every: list[tuple[int, LinkBooks]]) -> dict[tuple[int, int, int], float]:
    """(sender, receiver, epoch) -> what the receiver credited on that link, from every
    receiver's link books."""
    credited: dict[tuple[int, int, int], float] = {}
    for i, book in every:
        for j, epoch, z in [*book["into"], *book["closed"], *book.get("forgot_in", ())]:
            credited[(int(j), i, int(epoch))] = z
    return credited


def _ledgers(
    books: dict[int, Books], crashed: Sequence[tuple[int, Books, LinkBooks]]
) -> list[Books]:
    """Every incarnation's books: the running sensors', then the crashed ones' at their crash."""
    return [*books.values(), *(b for _, b, _ in crashed)]


def _share(
    z: float, books: dict[int, Books], crashed: Sequence[tuple[int, Books, LinkBooks]]
) -> float:
    """`z` relative to what the whole swarm took in (0 if nothing was)."""
    total_in = sum(_taken_in(b) for b in _ledgers(books, crashed))
    return z / total_in if total_in > 0 else 0.0


def _taken_in(book: Books) -> float:
    """Information (z) a sensor put into the swarm: its readings and any restored mass."""
    return book["injected_z"] + book.get("restored_z", 0.0)


def lost_mass(books: dict[int, Books], crashed: Sequence[tuple[int, Books, LinkBooks]]) -> float:
    """The information (z) crashed incarnations held at their crash, relative to what the
    whole swarm took in (theirs included, restored mass too)."""
    return _share(sum(b["held_z"] for _, b, _ in crashed), books, crashed)


def restored_mass(
    books: dict[int, Books], crashed: Sequence[tuple[int, Books, LinkBooks]]
) -> float:
    """The information (z) incarnations restored from checkpoints, relative to what the whole
    swarm took in."""
    restored = sum(b.get("restored_z", 0.0) for b in _ledgers(books, crashed))
    return _share(restored, books, crashed)
