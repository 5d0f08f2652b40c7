"""The world, sans-IO: physics and ground truth, driven by controls, producing messages.

Per tick: `begin_tick()` gives every live sensor its state and readings, the radio the true
positions and the fusion centre every reading; `on_control()` takes each sensor's u_i; once
`ready()` (or the caller's timeout), `end_tick()` integrates eq 31 with the latest control of
each sensor (zero-order hold: a live sensor that sent none this tick keeps its last one) and
records the tick, with who was in the mission during it (`alive`).

A sensor out of the mission (killed, its token gone: crashed, paused, its process dead) is
crash-stopped (DESIGN.md §2.4): its control and its velocity are zeroed at every tick it is
out, so its body stays exactly where it stopped, and one that comes back starts from rest
there. A late control is a different thing: the sensor is still in the mission, and its last
control is held.

Who takes part, and the faults, are kept here too, told by the shell as they come: `on_token()`
for each liveliness token that comes or goes, `take()` for each fault heard, then at the start
of each tick `apply_due()` (the faults due now), the tokens come since, and `rejoin()` (the
sensors back from this tick on). Every fault applied and every sensor's token gone or back is
logged in `faults`, with the tick and the wall time the shell says it is (seconds since the
start).
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.coverage import CoveragePath, mission_ticks
from coopsense.broker_sim.dynamics import initial_state, integrate
from coopsense.broker_sim.sensing import Sensing
from coopsense.protocol.fault_schedule import FaultSchedule, when
from coopsense.protocol.frames import ControlMsg, TickMsg
from coopsense.protocol.keys import spec_of
from coopsense.protocol.messages import Fault, FaultAck, ReadingsMsg, WorldState, f64, i32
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
        self.alive: list[NDArray[np.bool_]] = []  # per tick done: who was in the mission
        self.leader: list[FloatArray] = []
        self.present: set[str] = set()  # the parts whose token is alive: "sensor/3", "radio/0"
        self.rejoining: set[int] = set()  # sensors back, to tick again from the next tick
        self.schedule = FaultSchedule()  # faults heard, not due yet
        self.faults: list[dict[str, Any]] = []  # the log: faults applied, tokens gone and back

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
        """Integrate eq 31 over dt and move to the next tick; a sensor out of the mission is
        crash-stopped first (no control, no velocity: q + 0 dt + 0 dt^2 / 2 is q, exactly)."""
        for i in self.missing():
            self.late[i] += 1
        out = ~self.live
        self.u[out] = 0.0
        self.p[out] = 0.0
        self.alive.append(self.live.copy())
        self.leader.append(self.path.leader(self.tick)[0])
        self.q, self.p = integrate(self.q, self.p, self.u, self.scenario.dt)
        self.trajectory.append(self.q.copy())
        self.tick += 1

    # -- who takes part, and the faults --------------------------------------------------------

    def needed(self) -> set[str]:
        """The parts whose tokens the mission starts with: the radio, the fusion centre and
        every sensor."""
        return {"radio/0", "fusion/0"} | {f"sensor/{i}" for i in range(self.n)}

    def absent(self) -> list[str]:
        """The needed parts whose token is not alive, sorted."""
        return sorted(self.needed() - self.present)

    def on_token(self, who: str, *, alive: bool, wall: float) -> int | None:
        """The token of part `who` ("sensor/3", "radio/0", "host/0-9") came or went. A sensor
        whose token came while it is out of the mission is back from the next `rejoin()`, or,
        with a restart of it pending at a tick, from that tick (its batch restarts it as soon
        as it hears the fault, ahead of the tick: so a lockstep mission with restarts at ticks
        is reproducible); one whose token went is out at once (no longer waited for) and logged
        "gone". Returns the sensor whose token went, else None."""
        role, _, ident = who.partition("/")
        sensor = int(ident) if role == "sensor" and ident.isdigit() else None
        if sensor is not None and sensor >= self.n:
            sensor = None
        if alive:
            self.present.add(who)
            if sensor is not None and not self.live[sensor] and not self._restart_pending(sensor):
                self.rejoining.add(sensor)  # back (restarted): from the next tick
            return None
        self.present.discard(who)
        if sensor is None:
            return None
        self.live[sensor] = False
        self._note("gone", sensor, wall)
        return sensor

    def take(self, fault: Fault) -> FaultAck:
        """A fault heard, pending until its tick; the answer says what the world does. It
        refuses only a restart of sensors that are all in the mission, with no kill of theirs
        pending (as their batch does: a restart brings back a killed sensor), which is then
        neither applied nor logged; a kill it never refuses, since a kill applied at once at
        the batch may have taken the sensor's token before the world reads the fault."""
        named = fault.sensors
        if fault.kind == "restart":
            named = [i for i in fault.sensors if not self.live[i] or self._kill_pending(i)]
            if not named:
                running = f"sensors {spec_of(fault.sensors)} are in the mission"
                said = f"{running} (a restart brings back a killed one)"
                return FaultAck.of(fault, "world", said, taken=False)
        ids = spec_of(named)
        self.schedule.add(fault)
        does = {"kill": f"takes sensors {ids} out", "restart": f"takes sensors {ids} back"}
        said = f"{does.get(fault.kind, 'logs it')} {when(fault, self.tick)}"
        return FaultAck.of(fault, "world", said)

    def _kill_pending(self, sensor: int) -> bool:
        return any(f.kind == "kill" and sensor in f.sensors for f in self.schedule.pending)

    def _restart_pending(self, sensor: int) -> bool:
        """A restart of `sensor` at a tick to come: it takes the sensor back then."""
        return any(
            f.kind == "restart" and sensor in f.sensors and (f.at_tick or 0) > self.tick
            for f in self.schedule.pending
        )

    def apply_due(self, wall: float) -> list[Fault]:
        """Apply the faults due at the current tick, in the order heard, each logged: a kill
        takes its sensors out from this tick; a restart brings back from the next `rejoin()`
        those whose token is alive (the others come back when their token comes). Returns
        the faults applied."""
        due = self.schedule.due(self.tick)
        for fault in due:
            for i in fault.sensors:
                if fault.kind == "kill":
                    self.live[i] = False
                elif fault.kind == "restart" and f"sensor/{i}" in self.present:
                    self.rejoining.add(i)  # else its token, when it comes, brings it back
            at = {"tick": self.tick, "wall": wall}
            self.faults.append({**at, **fault.model_dump(mode="json")})
        return due

    def rejoin(self, wall: float) -> list[int]:
        """The sensors back in the mission from the current tick (their token came, or a
        restart found it), in id order, each logged "back"; call it before `begin_tick()`."""
        back = [i for i in sorted(self.rejoining) if not self.live[i]]
        for i in back:
            self.live[i] = True
            self._note("back", i, wall)
        self.rejoining.clear()
        return back

    def _note(self, what: str, sensor: int, wall: float) -> None:
        """A sensor's token went or came: logged with the faults, as what the swarm saw."""
        self.faults.append({"tick": self.tick, "wall": wall, "kind": what, "sensors": [sensor]})
