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
once it is no longer one: what was in flight is stranded on the dead link, which leaves every
estimate unbiased but less informed. Nothing is ever counted twice and nothing is created:
total injected = mass held + in flight on live links + stranded on dead ones.

y_i / z_i then tracks the inverse-variance mean over every measurement the sensor's part of
the swarm has made: the centralized estimate (SPEC 2.6).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from agents.edges import Groups

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def split(mass: FloatArray, out_degree: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(kept, share): mass / (1 + |D|) each; rows without receivers keep everything."""
    share = mass / (1.0 + out_degree).reshape(-1, *([1] * (mass.ndim - 1)))
    sends = (out_degree > 0).reshape(-1, *([1] * (mass.ndim - 1)))
    return share, np.where(sends, share, 0.0)


def credit(mass: FloatArray, groups: Groups, sigma_src: FloatArray, rho: FloatArray) -> FloatArray:
    """mass_i + sum over delivered links j -> i of (sigma_j - rho_ij), summed link by link."""
    return mass + groups.sum(sigma_src - rho)


def epoch_of(tick: int, round_: int) -> int:
    """A link's epoch: the (tick, round) it was born in, as one sortable number."""
    return tick * 1024 + round_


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
class StreamFrame:
    """What one round's frame carries for this filter (see protocol.messages.RoundFrame)."""

    sigma: FloatArray  # (C, 2)
    receivers: IntArray
    epochs: IntArray
    baseline_of: IntArray  # receivers whose baseline is attached, in this order
    baselines: FloatArray  # (k, C, 2)
    acks_to: IntArray  # senders whose link epoch I hold
    acks_epoch: IntArray


@dataclass
class RunningSumSensor:
    """One sensor's side of the filter: its mass, its running sum, its links' bookkeeping."""

    n_cells: int
    mass: FloatArray = field(init=False)
    sigma: FloatArray = field(init=False)
    out: dict[int, _Outgoing] = field(default_factory=dict)
    into: dict[int, _Incoming] = field(default_factory=dict)
    waiting_baseline: int = 0

    def __post_init__(self) -> None:
        self.mass = np.zeros((self.n_cells, 2))
        self.sigma = np.zeros((self.n_cells, 2))

    def inject(self, cells: IntArray, value: FloatArray, variance: FloatArray) -> None:
        """Fold own measurements in: (m / V, 1 / V) per observed cell."""
        self.mass[cells, 0] += value / variance
        self.mass[cells, 1] += 1.0 / variance

    def send(self, tick: int, round_: int, receivers: IntArray) -> StreamFrame:
        """Split the mass over `receivers` (sorted ids) and return this round's frame."""
        current = set(receivers.tolist())
        for gone in [i for i in self.out if i not in current]:
            del self.out[gone]
        for i in receivers.tolist():
            if i not in self.out:
                self.out[i] = _Outgoing(epoch_of(tick, round_), self.sigma.copy())
        kept, share = split(self.mass[None], np.array([float(len(receivers))]))
        self.mass, self.sigma = kept[0], self.sigma + share[0]
        pending = [i for i in receivers.tolist() if not self.out[i].acked]
        return StreamFrame(
            sigma=self.sigma,
            receivers=receivers,
            epochs=np.array([self.out[i].epoch for i in receivers.tolist()], dtype=np.int64),
            baseline_of=np.array(pending, dtype=np.int64),
            baselines=np.array([self.out[i].baseline for i in pending]).reshape(
                len(pending), self.n_cells, 2
            ),
            acks_to=np.array(sorted(self.into), dtype=np.int64),
            acks_epoch=np.array([self.into[j].epoch for j in sorted(self.into)], dtype=np.int64),
        )

    def receive(self, me: int, frames: dict[int, StreamFrame]) -> None:
        """Credit every frame of this round that names me; forget links that no longer do."""
        senders, rhos, sigmas = [], [], []
        for j in sorted(frames):
            f = frames[j]
            self._note_acks(j, f, me)
            where = np.flatnonzero(f.receivers == me)
            if not len(where):
                self.into.pop(j, None)  # I am no longer j's receiver: that link is dead
                continue
            epoch = int(f.epochs[where[0]])
            link = self.into.get(j)
            if link is None or link.epoch != epoch:
                at = np.flatnonzero(f.baseline_of == me)
                if not len(at):
                    self.waiting_baseline += 1  # a newer link whose baseline has not come yet
                    self.into.pop(j, None)
                    continue
                link = self.into[j] = _Incoming(epoch, f.baselines[at[0]].copy())
            senders.append(j)
            rhos.append(link.rho)
            sigmas.append(f.sigma)
            link.rho = f.sigma.copy()
        if senders:
            groups = Groups(np.zeros(len(senders), dtype=np.int64), 1)
            self.mass = credit(self.mass[None], groups, np.array(sigmas), np.array(rhos))[0]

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
