"""A process full of sensors: one bus, many actors, one stop (see `protocol.lifecycle`).

`SensorHost` runs the actors and applies the faults that name them (admin/fault): kill is a
crash-stop (the actor and all it held are gone; its token goes with it), restart brings a
killed sensor back as a new incarnation with its last checkpoint restored, pause freezes one
(`SensorActor.pause`). Every `emulator.checkpoint_every` ticks each sensor's checkpoint is
written to `checkpoint_dir` (write to a temporary file, then rename: a crash mid-write leaves
the previous checkpoint whole). A fault for sensors this process does not run is ignored.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import tempfile
from pathlib import Path

from agents.actor import SensorActor
from protocol.bus import Bus, BusConfig
from protocol.inbound import RejectLog, accept
from protocol.keys import Keys
from protocol.lifecycle import run_parts
from protocol.messages import Context, Fault
from protocol.scenario import Scenario

log = logging.getLogger("coopsense.sensors")
_CHECK_EVERY = 0.5  # seconds between looks at whether a checkpoint is due


class SensorHost:
    """The sensors `ids` of one process, with their faults and checkpoints."""

    def __init__(
        self,
        bus: Bus,
        scenario: Scenario,
        swarm: str,
        ids: list[int],
        checkpoint_dir: Path | None = None,
    ) -> None:
        self.bus, self.scenario, self.swarm = bus, scenario, swarm
        self.keys = Keys(swarm)
        self.ids = list(ids)
        self.every = scenario.emulator.checkpoint_every
        self.dir = checkpoint_dir or Path(tempfile.gettempdir()) / f"coopsense-{swarm}-checkpoints"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.ctx = Context(scenario.sensors.count, scenario.grid.n_cells, scenario.sensors.dims)
        self.rejects = RejectLog("sensor host")
        self.faults = bus.subscribe(self.keys.fault)
        self.actors: dict[int, SensorActor] = {}
        self.tasks: dict[int, asyncio.Task[None]] = {}
        self.incarnation = dict.fromkeys(self.ids, 0)
        self.saved_tick = dict.fromkeys(self.ids, -1)
        self.stopping = False
        self.pending: list[Fault] = []

    def _start(self, i: int, checkpoint: bytes | None = None) -> None:
        try:
            actor = SensorActor(
                self.bus, self.scenario, self.swarm, i, self.incarnation[i], checkpoint
            )
        except ValueError as err:  # a damaged checkpoint: start afresh rather than not at all
            log.error("sensor %d: checkpoint not restored: %s", i, err)
            actor = SensorActor(self.bus, self.scenario, self.swarm, i, self.incarnation[i])
        self.actors[i] = actor
        self.tasks[i] = asyncio.create_task(actor.run(), name=f"sensor-{i}")

    async def run(self) -> None:
        for i in self.ids:
            self._start(i)
        faults = asyncio.create_task(self.faults.get_batch())
        try:
            while not self.stopping:
                done, _ = await asyncio.wait(
                    [faults, *self.tasks.values()],
                    timeout=_CHECK_EVERY,
                    return_when=asyncio.FIRST_COMPLETED,
                )
                for i, task in list(self.tasks.items()):
                    if task in done:
                        del self.tasks[i]
                        if task.exception() is not None:
                            raise RuntimeError(f"sensor {i} failed") from task.exception()
                if faults in done:
                    if faults.exception() is not None:
                        return  # the fault inbox was closed: we are stopping
                    for item in faults.result():
                        fault = accept(item.payload, Fault, self.ctx, self.rejects, key=item.key)
                        if fault is not None:
                            self.pending.append(fault)
                    faults = asyncio.create_task(self.faults.get_batch())
                await self._apply_due()
                self._checkpoint_due()
        finally:
            faults.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await faults
            for actor in self.actors.values():
                actor.stop()
            await asyncio.gather(*self.tasks.values(), return_exceptions=True)

    def stop(self) -> None:
        self.stopping = True
        self.faults.close()

    async def _apply_due(self) -> None:
        """Apply the faults that are due. A kill or pause `at_tick` T waits until the sensor
        has done tick T - 1 (in lockstep the world sends a killed one no tick T), so a lockstep
        run with a kill is reproducible; a restart applies at once."""
        waiting = []
        for fault in self.pending:
            if fault.kind in ("kill", "pause") and fault.at_tick is not None:
                behind = [
                    i
                    for i in fault.sensors
                    if i in self.actors and self.actors[i].node.completed_tick < fault.at_tick - 1
                ]
                if behind:
                    waiting.append(fault)
                    continue
            await self._apply(fault)
        self.pending = waiting

    async def _apply(self, fault: Fault) -> None:
        mine = [i for i in fault.sensors if i in self.incarnation]
        for i in mine:
            if fault.kind == "kill" and i in self.actors:
                actor = self.actors.pop(i)
                actor.stop()
                task = self.tasks.pop(i, None)
                if task is not None:
                    await asyncio.gather(task, return_exceptions=True)
                log.warning("sensor %d killed", i)
            elif fault.kind == "restart" and i not in self.actors:
                self.incarnation[i] += 1
                self._start(i, self._load(i))
                log.warning("sensor %d restarted as incarnation %d", i, self.incarnation[i])
            elif fault.kind == "pause" and i in self.actors:
                self.actors[i].pause(fault.seconds)
                log.warning("sensor %d paused for %.1f s", i, fault.seconds)

    def _path(self, i: int) -> Path:
        return self.dir / f"sensor-{i}.npz"

    def _checkpoint_due(self) -> None:
        for i, actor in self.actors.items():
            done = actor.node.completed_tick
            if done >= 0 and done // self.every > self.saved_tick[i] // self.every:
                self._save(i, actor.node.checkpoint())
                self.saved_tick[i] = done

    def _save(self, i: int, data: bytes) -> None:
        path = self._path(i)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(data)
        os.replace(tmp, path)  # atomic: a reader sees the old checkpoint or the new one

    def _load(self, i: int) -> bytes | None:
        try:
            return self._path(i).read_bytes()
        except FileNotFoundError:
            return None


async def run_sensors(
    config: BusConfig,
    scenario: Scenario,
    swarm: str,
    ids: list[int],
    stop: asyncio.Event | None = None,
    checkpoint_dir: Path | None = None,
) -> int:
    """Run the sensors `ids` until stopped; 0 after a stop, 1 if an actor failed."""
    async with await Bus.open(config) as bus:
        host = SensorHost(bus, scenario, swarm, ids, checkpoint_dir)
        return await run_parts(bus, swarm, [host], stop or asyncio.Event())
