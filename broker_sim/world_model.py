"""The world, sans-IO: physics and ground truth, driven by controls, producing messages.

Per tick: `begin_tick()` gives every live sensor its state and readings, the radio the true
positions and the fusion centre every reading; `on_control()` takes each sensor's u_i; once
`ready()` (or the caller's timeout), `end_tick()` integrates eq 31 with the latest control of
each sensor (zero-order hold: a sensor that sent none this tick keeps its last one) and records
the tick.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.coverage import CoveragePath, mission_ticks
from coopsense.broker_sim.dynamics import initial_state, integrate
from coopsense.broker_sim.sensing import Sensing
from coopsense.protocol.frames import ControlMsg, TickMsg
from coopsense.protocol.messages import ReadingsMsg, WorldState, f64, i32
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]


class WorldModel:
    """The world's state and the mission record."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.n = scenario.sensors.count
        self.sensing = Sensing(scenario)
        self.path = CoveragePath(scenario)
        self.total_ticks = mission_ticks(scenario)
        self.quiet_from = self.total_ticks - scenario.consensus.quiet_ticks
        self.q, self.p = initial_state(scenario)
        self.u = np.zeros_like(self.q)
        self.live = np.ones(self.n, dtype=bool)
        self.tick = 0
        self.heard: set[int] = set()
        self.late: Counter[int] = Counter()
        self.counts: Counter[str] = Counter()
        self.trajectory: list[FloatArray] = [self.q.copy()]
        self.leader: list[FloatArray] = []

    @property
    def finished(self) -> bool:
        return self.tick >= self.total_ticks

    @property
    def live_ids(self) -> NDArray[np.int64]:
        return np.flatnonzero(self.live)

    def begin_tick(self) -> tuple[list[TickMsg], WorldState, ReadingsMsg]:
        """Messages that open the current tick."""
        ids = self.live_ids
        readings = self.sensing.read(
            self.q[ids], self.tick, ids, sensing=self.tick < self.quiet_from
        )
        ticks = []
        for i in ids.tolist():
            mine = readings.of(i)
            blocks = {
                "q": self.q[i],
                "p": self.p[i],
                "cells": mine.cell,
                "values": mine.value,
                "variances": mine.variance,
            }
            ticks.append(TickMsg(i, self.tick, blocks))
        state = WorldState(tick=self.tick, ids=i32(ids), q=f64(self.q[ids]))
        report = ReadingsMsg(
            tick=self.tick,
            sensors=i32(readings.sensor),
            cells=i32(readings.cell),
            values=f64(readings.value),
            variances=f64(readings.variance),
        )
        self.heard = set()
        return ticks, state, report

    def on_control(self, msg: ControlMsg) -> None:
        """Take u_i for the current tick; a control for another tick is counted and ignored."""
        if msg.tick != self.tick or not self.live[msg.sender]:
            self.counts["stale-control"] += 1
            return
        self.u[msg.sender] = msg.u
        self.heard.add(msg.sender)

    def ready(self) -> bool:
        """Every live sensor has sent its control for this tick."""
        return self.heard >= set(self.live_ids.tolist())

    def missing(self) -> list[int]:
        return sorted(set(self.live_ids.tolist()) - self.heard)

    def end_tick(self) -> None:
        """Integrate eq 31 over dt and move to the next tick."""
        for i in self.missing():
            self.late[i] += 1
        self.leader.append(self.path.leader(self.tick)[0])
        self.q, self.p = integrate(self.q, self.p, self.u, self.scenario.dt)
        self.trajectory.append(self.q.copy())
        self.tick += 1
