"""The channel, sans-IO: what a receiver's share of the air carries in a phase (DESIGN.md §4.5).

Every receiver is a collision domain of its own. The frames of the senders it hears in a phase
(a tick's beacon, or one of its rounds) share its airtime: `capacity` bytes per second over the
phase's 1 / (tick_rate * (1 + rounds)) seconds. They go out in an order of transmission drawn
per link from (seed, tick, round, sender, receiver), as the loss models draw, so the radio of a
lockstep run and the reference decide every link alike; the receiver gets those that end within
the phase, and the rest are lost to the channel. A frame larger than the phase's airtime ends
after it: it reaches no one, as no sender can send more than the channel carries in a phase.

In real time frames come one by one, so a receiver takes them in the order they come while
its phase's airtime lasts (`Airtime`), and each takes bytes / capacity seconds to arrive on top
of the latency.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from coopsense.broker_sim.streams import Stream, uniform
from coopsense.protocol.scenario import Scenario

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def phase_bytes(scenario: Scenario) -> float | None:
    """Bytes a receiver's channel carries in one phase (None: unlimited)."""
    capacity = scenario.radio.channel.capacity
    if capacity is None:
        return None
    phases = 1 + scenario.consensus.iterations
    return capacity / (scenario.emulator.tick_rate * phases)


def carried(
    seed: int,
    tick: int,
    round_: int,
    pairs: tuple[IntArray, IntArray],
    size: IntArray,
    budget: float,
) -> BoolArray:
    """Which deliveries `pairs` = (src, dst) of frames of `size[k]` bytes end within their
    receiver's `budget` bytes, each receiver's frames sent in the order of their draws."""
    src, dst = pairs
    if not len(src):
        return np.zeros(0, dtype=bool)
    order = np.lexsort((uniform(seed, Stream.CHANNEL, tick, round_, src, dst), dst))
    ends = np.cumsum(size[order])
    first = np.r_[True, dst[order][1:] != dst[order][:-1]]
    group_start = np.maximum.accumulate(np.where(first, np.arange(len(order)), 0))
    before = np.r_[0, ends[:-1]]  # what went out before each, counted from its group's start
    used = ends - before[group_start]
    ok = np.empty(len(src), dtype=bool)
    ok[order] = used <= budget
    return ok


@dataclass
class Airtime:
    """Real time: the bytes each receiver's channel has carried in each recent phase."""

    budget: float
    capacity: float
    used: dict[tuple[int, int], dict[int, float]] = field(default_factory=dict)

    def take(self, tick: int, round_: int, dst: IntArray, size: IntArray) -> BoolArray:
        """Deliveries to dst[k] of a frame of size[k] bytes, in the order they came: those that
        end within their receiver's phase. One that does not takes the air to the phase's end,
        as in lockstep: nothing after it gets through."""
        used = self.used.setdefault((tick, round_), {})
        ok = np.zeros(len(dst), dtype=bool)
        for k, (d, b) in enumerate(zip(dst.tolist(), size.tolist(), strict=True)):
            after = used.get(d, 0.0) + b
            ok[k] = after <= self.budget
            used[d] = after if ok[k] else math.inf
        return ok

    def delay(self, size: IntArray) -> FloatArray:
        """Seconds each frame takes on the air."""
        return np.asarray(size, dtype=np.float64) / self.capacity

    def forget_before(self, tick: int) -> None:
        for old in [k for k in self.used if k[0] < tick]:
            del self.used[old]
