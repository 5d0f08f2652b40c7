"""Streaming ratio consensus with running sums (SPEC 2.8), sans-IO.

Each sensor holds, per cell, a value mass y and an information mass z; a measurement m with
variance V adds (m / V, 1 / V). Every round a sensor splits its mass into 1 + |D| equal shares
(D: the neighbours it sends to, the ones whose beacon it heard this tick), keeps one, and adds
one share to its running sum sigma; its frame carries sigma. A receiver credits
sigma - rho, rho being the sigma it last credited on that link, so a lost frame loses nothing:
the next one carries the difference (Hadjicostis, Dominguez-Garcia, Vaidya, IEEE TAC 2016).

Links come and go as the sensors move. A link j -> i is born when i joins D_j; its baseline is
j's sigma just before the first share it owes i, and j sends that baseline (tagged with the
link's epoch) until i acknowledges the epoch. A frame names its receivers, so i credits nothing
once it is no longer one: what was in flight is stranded on the dead link.

Stranded mass is taken back by a handshake. When i leaves D_j, j keeps the link's final sigma
(that of the last frame naming i) and the sequence number of the first frame that did not. The
first frame of j's that i takes at or after that number closes the link at i for good (frames
are taken in sequence order only), and i then reports the link's final rho in its frames until
j acknowledges; every frame also says, per sender, the newest sequence number taken from it.
j takes back sigma_final - rho on the report, or sigma_final - baseline when i's frame shows it
has taken j's frames past the close without reporting the link (it never held it). Nothing is
counted twice: i never credits a closed link again, and j takes back a link once. What stays
stranded is what was on a link whose ends never hear each other again:
total injected = mass held + in flight on live links + stranded on dead ones.

y_i / z_i then tracks the inverse-variance mean over every measurement the sensor's part of
the swarm has made: the centralized estimate (SPEC 2.6).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.edges import Groups

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


def split(mass: FloatArray, out_degree: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(kept, share): mass / (1 + |D|) each; rows without receivers keep everything."""
    share = mass / (1.0 + out_degree).reshape(-1, *([1] * (mass.ndim - 1)))
    sends = (out_degree > 0).reshape(-1, *([1] * (mass.ndim - 1)))
    return share, np.where(sends, share, 0.0)


def credit(mass: FloatArray, groups: Groups, sigma_src: FloatArray, rho: FloatArray) -> FloatArray:
    """mass_i + sum over delivered links j -> i of (sigma_j - rho_ij), summed link by link."""
    return mass + groups.sum(sigma_src - rho)


def epoch_of(tick: int, round_: int) -> int:
    """A (tick, round) as one sortable number: a link's epoch, a frame's sequence number."""
    return tick * 1024 + round_


_NEVER = -(2**40)
ACK_TICKS = 5  # ticks a sender keeps acknowledging a link it took back


class LinkMemory:
    """What hearers (rows) remember of every sensor (columns), to choose whom they send to.

    The reference keeps one row per sensor, a sensor node just its own; both choose with
    `receivers`, so they choose alike.
    """

    def __init__(self, rows: int, n: int, dims: int) -> None:
        self.last_heard = np.full((rows, n), _NEVER, dtype=np.int64)  # any frame, last tick
        self.last_missed = np.full((rows, n), _NEVER, dtype=np.int64)  # an expected frame lost
        self.beacon_tick = np.full((rows, n), _NEVER, dtype=np.int64)
        self.beacon_q = np.zeros((rows, n, dims))
        self.beacon_p = np.zeros((rows, n, dims))

    def note_beacons(
        self, t: int, rows: IntArray, cols: IntArray, q: FloatArray, p: FloatArray
    ) -> None:
        """Row `rows[k]` heard the beacon of `cols[k]`, which put it at q[k] moving at p[k]."""
        self.last_heard[rows, cols] = t
        self.beacon_q[rows, cols] = q
        self.beacon_p[rows, cols] = p
        self.beacon_tick[rows, cols] = t

    def guess(self, t: int, dt: float) -> FloatArray:
        """(rows, n, dims): where each sensor's last beacon, dead-reckoned, puts it at tick t."""
        return self.beacon_q + self.beacon_p * (dt * (t - self.beacon_tick))[..., None]

    def receivers(
        self,
        t: int,
        q: FloatArray,
        me: IntArray,
        hold: int,
        r: float,
        dt: float,
        *,
        late_beacons: bool = False,
    ) -> BoolArray:
        """(rows, n): column i is in the row's D this tick; `me[row]` is the row's own column.

        i is in D if its beacon was heard this tick; or, over a lost beacon, for up to `hold`
        ticks, if that link lost frames lately and i's last beacon, dead-reckoned, puts it
        within 0.9 r of the hearer at q[row] (a hold on a clean link would strand shares sent
        to a sensor that has really left). With `late_beacons` (real time) a beacon of one of
        the two ticks before, heard in time or late, also counts if it puts i within 0.9 r: a
        sensor whose beacons are always late is not shut out of the consensus.
        """
        now = self.beacon_tick == t
        recent = (self.last_heard >= t - hold + 1) & (self.last_missed >= t - hold)
        if late_beacons:
            recent |= self.beacon_tick >= t - 2
        near = np.linalg.norm(self.guess(t, dt) - q[:, None, :], axis=-1) <= 0.9 * r
        chosen = now | (recent & near)
        chosen[np.arange(len(me)), me] = False
        return np.asarray(chosen, dtype=bool)


@dataclass
class _Outgoing:
    epoch: int
    baseline: FloatArray
    acked: bool = False


@dataclass
class _Incoming:
    epoch: int
    rho: FloatArray


@dataclass
class _Closing:
    """A dead link j -> i at j, until its uncredited rest is taken back."""

    sigma: FloatArray  # j's sigma in the last frame that named i
    baseline: FloatArray
    closed_seq: int  # seq of j's first frame that did not name i


@dataclass
class StreamFrame:
    """What one round's frame carries for this filter (see protocol.messages.RoundFrame)."""

    seq: int  # epoch_of(tick, round) of the frame: a late one is older than one credited
    sigma: FloatArray  # (C, 2)
    receivers: IntArray
    epochs: IntArray
    baseline_of: IntArray  # receivers whose baseline is attached, in this order
    baselines: FloatArray  # (k, C, 2)
    acks_to: IntArray  # senders whose link epoch I hold
    acks_epoch: IntArray
    # the close handshake (see the module docstring)
    seen_from: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    seen_seq: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    closed_to: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    closed_epoch: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    closed_rho: list[FloatArray] = field(default_factory=list)  # (C, 2) where closed_to is me
    reclaimed_to: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    reclaimed_epoch: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


@dataclass
class RunningSumSensor:
    """One sensor's side of the filter: its mass, its running sum, its links' bookkeeping."""

    n_cells: int
    mass: FloatArray = field(init=False)
    sigma: FloatArray = field(init=False)
    out: dict[int, _Outgoing] = field(default_factory=dict)
    into: dict[int, _Incoming] = field(default_factory=dict)
    seen: dict[int, int] = field(default_factory=dict)  # per sender: newest frame's seq
    # the close handshake: my dead out-links by (receiver, epoch); my dead in-links' final rho
    # by (sender, epoch), reported until acknowledged; acknowledgements I send, by the tick
    closing: dict[int, dict[int, _Closing]] = field(default_factory=dict)
    closed: dict[tuple[int, int], FloatArray] = field(default_factory=dict)
    reclaim_acks: dict[tuple[int, int], int] = field(default_factory=dict)
    waiting_baseline: int = 0
    stale: int = 0
    links_born: int = 0
    links_died: int = 0
    # the books, as (y, z) totals: injected = held + sent - credited over the whole swarm
    injected: FloatArray = field(default_factory=lambda: np.zeros(2))
    sent: FloatArray = field(default_factory=lambda: np.zeros(2))
    credited: FloatArray = field(default_factory=lambda: np.zeros(2))  # reclaimed included
    reclaimed: FloatArray = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self) -> None:
        self.mass = np.zeros((self.n_cells, 2))
        self.sigma = np.zeros((self.n_cells, 2))

    def inject(self, cells: IntArray, value: FloatArray, variance: FloatArray) -> None:
        """Fold own measurements in: (m / V, 1 / V) per observed cell."""
        self.mass[cells, 0] += value / variance
        self.mass[cells, 1] += 1.0 / variance
        self.injected += [float(np.sum(value / variance)), float(np.sum(1.0 / variance))]

    def send(self, tick: int, round_: int, receivers: IntArray) -> StreamFrame:
        """Split the mass over `receivers` (sorted ids) and return this round's frame."""
        current = set(receivers.tolist())
        for gone in [i for i in self.out if i not in current]:
            link = self.out.pop(gone)
            self.closing.setdefault(gone, {})[link.epoch] = _Closing(
                self.sigma.copy(), link.baseline, epoch_of(tick, round_)
            )
            self.links_died += 1
        for i in receivers.tolist():
            if i not in self.out:
                self.out[i] = _Outgoing(epoch_of(tick, round_), self.sigma.copy())
                self.links_born += 1
        kept, share = split(self.mass[None], np.array([float(len(receivers))]))
        self.mass, self.sigma = kept[0], self.sigma + share[0]
        self.sent += len(receivers) * share[0].sum(axis=0)
        for key in [k for k, at in self.reclaim_acks.items() if at < tick - ACK_TICKS]:
            del self.reclaim_acks[key]
        pending = [i for i in receivers.tolist() if not self.out[i].acked]
        return StreamFrame(
            seq=epoch_of(tick, round_),
            sigma=self.sigma,
            receivers=receivers,
            epochs=np.array([self.out[i].epoch for i in receivers.tolist()], dtype=np.int64),
            baseline_of=np.array(pending, dtype=np.int64),
            baselines=np.array([self.out[i].baseline for i in pending]).reshape(
                len(pending), self.n_cells, 2
            ),
            acks_to=np.array(sorted(self.into), dtype=np.int64),
            acks_epoch=np.array([self.into[j].epoch for j in sorted(self.into)], dtype=np.int64),
            seen_from=np.array(sorted(self.seen), dtype=np.int64),
            seen_seq=np.array([self.seen[j] for j in sorted(self.seen)], dtype=np.int64),
            closed_to=np.array([j for j, _ in sorted(self.closed)], dtype=np.int64),
            closed_epoch=np.array([e for _, e in sorted(self.closed)], dtype=np.int64),
            closed_rho=[self.closed[k] for k in sorted(self.closed)],
            reclaimed_to=np.array([i for i, _ in sorted(self.reclaim_acks)], dtype=np.int64),
            reclaimed_epoch=np.array([e for _, e in sorted(self.reclaim_acks)], dtype=np.int64),
        )

    def receive(self, me: int, frames: dict[int, StreamFrame], tick: int = 0) -> None:
        """Credit every frame that names me, close links that no longer do, and take back
        the rest of my own dead links that these frames settle (`tick`: now, for the acks).

        A frame no newer than one already taken from its sender (late, or a duplicate) is
        counted in `stale` and changes nothing: its sigma is already covered.
        """
        senders, rhos, sigmas = [], [], []
        taken: list[tuple[int, StreamFrame]] = []
        for j in sorted(frames):
            f = frames[j]
            if f.seq <= self.seen.get(j, -1):
                self.stale += 1
                continue
            self.seen[j] = f.seq
            taken.append((j, f))
            self._note_acks(j, f, me)
            for e in f.reclaimed_epoch[f.reclaimed_to == me].tolist():
                self.closed.pop((j, int(e)), None)
            where = np.flatnonzero(f.receivers == me)
            link = self.into.get(j)
            epoch = int(f.epochs[where[0]]) if len(where) else -1
            if link is not None and link.epoch != epoch:
                # j no longer sends to me on that link: it is closed here for good
                self.closed[(j, link.epoch)] = link.rho
                del self.into[j]
                link = None
            if not len(where):
                continue
            if link is None:
                at = np.flatnonzero(f.baseline_of == me)
                if not len(at):
                    self.waiting_baseline += 1  # a newer link whose baseline has not come yet
                    continue
                link = self.into[j] = _Incoming(epoch, f.baselines[at[0]].copy())
            senders.append(j)
            rhos.append(link.rho)
            sigmas.append(f.sigma)
            link.rho = f.sigma.copy()
        if senders:
            groups = Groups(np.zeros(len(senders), dtype=np.int64), 1)
            sigma_src, rho = np.array(sigmas), np.array(rhos)
            self.mass = credit(self.mass[None], groups, sigma_src, rho)[0]
            self.credited += (sigma_src - rho).sum(axis=(0, 1))
        self._reclaim(me, taken, tick)

    def _reclaim(self, me: int, frames: list[tuple[int, StreamFrame]], tick: int) -> None:
        """Take back what my dead links to these frames' senders still carried."""
        amounts = []
        for i, f in frames:  # sorted by sender, then (below) by epoch
            mine = self.closing.get(i, {})
            pairs = zip(f.closed_to.tolist(), f.closed_epoch.tolist(), strict=True)
            reported = {int(e): f.closed_rho[k] for k, (to, e) in enumerate(pairs) if to == me}
            at = np.flatnonzero(f.seen_from == me)
            seen = int(f.seen_seq[at[0]]) if len(at) else -1
            for e in reported:
                if e not in mine:
                    self.reclaim_acks[(i, e)] = tick  # taken back already: say so again
            for e in sorted(mine):
                c, rho = mine[e], reported.get(e)
                if rho is None and seen < c.closed_seq:
                    continue  # i may still hold that link: wait
                amounts.append(c.sigma - (c.baseline if rho is None else rho))
                del mine[e]
                self.reclaim_acks[(i, e)] = tick
            if not mine:
                self.closing.pop(i, None)
        if amounts:
            back = np.array(amounts)
            self.mass = self.mass + Groups(np.zeros(len(back), dtype=np.int64), 1).sum(back)[0]
            total = back.sum(axis=(0, 1))
            self.credited += total
            self.reclaimed += total

    def forget(self, j: int) -> None:
        """Sensor j is gone (or reborn as a new incarnation): drop both links with it."""
        self.out.pop(j, None)
        self.into.pop(j, None)
        self.seen.pop(j, None)

    def books(self) -> dict[str, float]:
        """This sensor's share of the swarm's books (see `RunningSumSwarm.mass_error`)."""
        held = self.mass.sum(axis=0)
        return {
            "links_born": float(self.links_born),
            "links_died": float(self.links_died),
            "waiting_baseline": float(self.waiting_baseline),
            "injected_y": float(self.injected[0]),
            "injected_z": float(self.injected[1]),
            "held_y": float(held[0]),
            "held_z": float(held[1]),
            "sent_y": float(self.sent[0]),
            "sent_z": float(self.sent[1]),
            "credited_y": float(self.credited[0]),
            "credited_z": float(self.credited[1]),
            "reclaimed_z": float(self.reclaimed[1]),
            "closing": float(sum(map(len, self.closing.values()))),
        }

    def link_books(self) -> dict[str, list[list[float]]]:
        """Both ends' view of every link this sensor is on, as information (z) totals, for
        `swarm_mass_error` to match up across the swarm."""
        z = float(self.sigma[:, 1].sum())
        return {
            "sigma": [[z]],
            "out": [[i, o.epoch, float(o.baseline[:, 1].sum())] for i, o in self.out.items()],
            "closing": [
                [i, e, float(c.sigma[:, 1].sum()), float(c.baseline[:, 1].sum())]
                for i, by_epoch in self.closing.items()
                for e, c in by_epoch.items()
            ],
            "into": [[j, link.epoch, float(link.rho[:, 1].sum())] for j, link in self.into.items()],
            "closed": [[j, e, float(rho[:, 1].sum())] for (j, e), rho in self.closed.items()],
        }

    def _note_acks(self, j: int, f: StreamFrame, me: int) -> None:
        link = self.out.get(j)
        if link is None or link.acked:
            return
        at = np.flatnonzero(f.acks_to == me)
        if len(at) and int(f.acks_epoch[at[0]]) == link.epoch:
            link.acked = True

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        """(y / z, z): the estimate (NaN where no information) and the confidence."""
        y, z = self.mass[:, 0], self.mass[:, 1]
        out = np.full(self.n_cells, np.nan)
        np.divide(y, z, out=out, where=z > 0)
        return out, z.copy()


def swarm_mass_error(books: dict[int, dict[str, float]], links: dict[int, dict[str, Any]]) -> float:
    """|held + in flight - injected| of the information (z) over the whole swarm, relative to
    what was injected, from each sensor's `books` and `link_books` (a run with no crash: every
    sensor that ever held mass reports).

    In flight on a live link j -> i is sigma_j - rho_ij (sigma_j - baseline while i has not
    taken it up); on a dead one not yet taken back, j's final sigma on it minus what i credited
    on it (its report, or its live rho if it has not noticed, or the baseline if it never held
    it). A frame counted twice, or a share created, shows here; the local books cannot see it.
    """
    rho_into: dict[tuple[int, int, int], float] = {}
    for i, book in links.items():
        for j, epoch, rho in [*book["into"], *book["closed"]]:
            rho_into[(int(j), i, int(epoch))] = rho
    in_flight = 0.0
    for j, book in links.items():
        sigma = book["sigma"][0][0]
        for i, epoch, baseline in book["out"]:
            in_flight += sigma - rho_into.get((j, int(i), int(epoch)), baseline)
        for i, epoch, final, baseline in book["closing"]:
            in_flight += final - rho_into.get((j, int(i), int(epoch)), baseline)
    total_in = sum(b["injected_z"] for b in books.values())
    balance = sum(b["held_z"] for b in books.values()) + in_flight
    return abs(balance - total_in) / total_in if total_in > 0 else 0.0
