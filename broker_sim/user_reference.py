"""A user filter over the whole swarm, for the reference: one instance per sensor, in Python.

The reference's built-in filters are vectorised over the swarm; a user filter is not: each
sensor has its own `GuardedFilter`, called in the order a node calls it (`agents.filter_api`),
and fed by the reference's neighbour sets, links (`broker_sim.swarm_links`) and delivery
decisions, so a deterministic filter gives the emulator's maps in lockstep, to the last bit.
A filter that hears all in range is given every frame delivered on a pair in range, as the
radio delivers it to a node; one that does not, its neighbours' only.
"""

from __future__ import annotations

from collections import Counter
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.filter_api import FloatArray, IntArray, SensorFilter
from coopsense.agents.user_filter import GuardedFilter
from coopsense.broker_sim.sensing import Readings
from coopsense.protocol.scenario import Scenario

BoolArray = NDArray[np.bool_]


class UserFilterSwarm:
    """Every sensor's instance of the user filter `cls` (its map `name`); `counts` adds up
    their failures."""

    def __init__(self, cls: type[SensorFilter], scenario: Scenario, name: str) -> None:
        self.counts: Counter[str] = Counter()
        n = scenario.sensors.count
        self.sensors = [GuardedFilter(cls, scenario, i, self.counts, name) for i in range(n)]
        self.heard: list[tuple[IntArray, IntArray]] = []  # per sensor: (its sources, link rows)
        self.in_range = cls.HEARS == "in_range"
        self.wants_links = cls.LINKS

    def begin_tick(
        self,
        tick: int,
        readings: Readings,
        src: IntArray,
        dst: IntArray,
        receivers: list[IntArray] | None = None,
    ) -> None:
        """The tick's readings, every sensor's beacon part, its beacon links (src -> dst,
        heard at the beacon) and, with LINKS, its receivers (per sensor, D_j): each receiver
        is given its sources' parts in id order."""
        order = np.lexsort((src, dst))  # per receiver, its senders in id order
        starts = np.searchsorted(dst[order], np.arange(len(self.sensors) + 1))
        if tick == 0:
            for sensor in self.sensors:
                sensor.start(tick)
        for i, sensor in enumerate(self.sensors):
            mine = readings.sensor == i
            sensor.sense(tick, readings.cell[mine], readings.value[mine], readings.variance[mine])
        beacons = [sensor.beacon(tick) for sensor in self.sensors]
        self.heard = []
        for i, sensor in enumerate(self.sensors):
            rows = order[starts[i] : starts[i + 1]]
            self.heard.append((src[rows], rows))
            for j in src[rows].tolist():
                part = beacons[j]
                if part is not None:
                    sensor.heard_beacon(j, part)
            sensor.begin_tick(tick, src[rows])
            if receivers is not None:
                sensor.links(tick, receivers[i])

    def round(
        self,
        tick: int,
        round_: int,
        ok: BoolArray | None,
        ok_geo: BoolArray | None,
        geo_src: IntArray,
        geo_dst: IntArray,
    ) -> None:
        """One round: every sensor's frame, then each one heard given to its receiver: from
        the beacon links (`ok` per beacon link; None: all), or if the filter hears all in
        range, from the pairs in range (`geo_*`, sorted by dst, src; `ok_geo` per pair)."""
        frames = [sensor.frame(tick, round_) for sensor in self.sensors]
        heard = self.heard
        if self.in_range:
            delivered = np.arange(len(geo_src)) if ok_geo is None else np.flatnonzero(ok_geo)
            src, dst = geo_src[delivered], geo_dst[delivered]
            starts = np.searchsorted(dst, np.arange(len(self.sensors) + 1))
            heard = [(src[a:b], np.arange(a, b)) for a, b in pairwise(starts.tolist())]
            ok = None  # every pair kept is one delivered
        for sensor, (sources, rows) in zip(self.sensors, heard, strict=True):
            for j, row in zip(sources.tolist(), rows.tolist(), strict=True):
                section = frames[j]
                if section is not None and (ok is None or ok[row]):
                    sensor.receive(j, section)
            sensor.end_round(tick, round_)

    def end_tick(self, tick: int) -> None:
        for sensor in self.sensors:
            sensor.end_tick(tick)

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        """(maps, confidences), (n, C) each."""
        got = [sensor.estimate() for sensor in self.sensors]
        return np.vstack([e for e, _ in got]), np.vstack([c for _, c in got])
