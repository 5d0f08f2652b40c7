"""Whom every sensor sends to, D_j(t), over the whole swarm: the reference's link rule.

A node chooses its receivers from what it remembers of the others (`agents.link_memory`);
the reference keeps one row of that memory per sensor and chooses for all of them at once
with the same `LinkMemory.receivers`, so the two choose alike. The streaming filter's links
are these (`broker_sim.stream_reference`), and so are the receivers a user filter with LINKS
is told (`broker_sim.user_reference`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.link_memory import LinkMemory
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


class SwarmLinks:
    """Every sensor's memory of the others and the tick's links j -> i (i in D_j), sorted by
    (receiver i, sender j), with where each link's frames, and the frames back, are among the
    tick's in-range pairs."""

    def __init__(self, n: int, scenario: Scenario) -> None:
        self.n = n
        self.hold = scenario.consensus.link_hold_ticks
        self.r, self.dt = scenario.sensors.comm_range, scenario.dt
        self.memory = LinkMemory(n, n, scenario.sensors.dims)
        self.src = np.zeros(0, dtype=np.int64)  # sender j of link j -> i
        self.dst = np.zeros(0, dtype=np.int64)  # receiver i
        self._geo_index = np.zeros(0, dtype=np.int64)
        self._in_range = np.zeros(0, dtype=bool)
        self._back_index = np.zeros(0, dtype=np.int64)
        self._back_in_range = np.zeros(0, dtype=bool)

    def begin_tick(
        self,
        t: int,
        q: FloatArray,
        p: FloatArray,
        heard_src: IntArray,
        heard_dst: IntArray,
        geo_src: IntArray,
        geo_dst: IntArray,
    ) -> None:
        """After the beacon round (`heard_*`: its deliveries; `geo_*`: every pair in range,
        sorted by dst, src): note who heard whom, then choose every D_j."""
        self.memory.note_beacons(t, heard_dst, heard_src, q[heard_src], p[heard_src])
        chosen = self.memory.receivers(t, q, np.arange(self.n), self.hold, self.r, self.dt)
        hearer, heard_from = np.nonzero(chosen)  # heard_from is in D_hearer
        order = np.lexsort((hearer, heard_from))
        self.src = hearer[order].astype(np.int64)
        self.dst = heard_from[order].astype(np.int64)
        # a link held over from an earlier tick may be out of range now: never delivered
        self._geo_index, self._in_range = lookup(geo_src, geo_dst, self.src, self.dst, self.n)
        # and the frames each sender j expects back from its receivers i (i -> j)
        self._back_index, self._back_in_range = lookup(geo_src, geo_dst, self.dst, self.src, self.n)

    def receivers(self) -> list[IntArray]:
        """Per sensor j, D_j this tick (sorted ids)."""
        by_sender = np.lexsort((self.dst, self.src))
        starts = np.searchsorted(self.src[by_sender], np.arange(self.n + 1))
        dst = self.dst[by_sender]
        return [dst[starts[j] : starts[j + 1]] for j in range(self.n)]

    def delivered(self, ok_geo: BoolArray | None) -> BoolArray:
        """Per link, whether its frame of the round arrived (`ok_geo`: per in-range pair;
        None: every one did)."""
        return self._in_range if ok_geo is None else self._in_range & ok_geo[self._geo_index]

    def after_round(
        self, t: int, ok_geo: BoolArray | None, geo_src: IntArray, geo_dst: IntArray
    ) -> None:
        """Every sensor notes whom it heard this round, and which of its receivers not."""
        got = slice(None) if ok_geo is None else ok_geo
        self.memory.last_heard[geo_dst[got], geo_src[got]] = t
        back = self._back_in_range
        heard_back = back if ok_geo is None else back & ok_geo[self._back_index]
        self.memory.last_missed[self.src[~heard_back], self.dst[~heard_back]] = t


def lookup(
    geo_src: IntArray, geo_dst: IntArray, src: IntArray, dst: IntArray, n: int
) -> tuple[IntArray, BoolArray]:
    """Index of each pair (src, dst) among the in-range pairs (sorted by dst, src), and
    whether it is there at all."""
    keys, want = geo_dst * n + geo_src, dst * n + src
    if not len(keys):
        return np.zeros(len(want), dtype=np.int64), np.zeros(len(want), dtype=bool)
    index = np.minimum(np.searchsorted(keys, want), len(keys) - 1)
    return index.astype(np.int64), np.asarray(keys[index] == want, dtype=bool)
