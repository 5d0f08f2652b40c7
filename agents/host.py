"""A process full of sensors: one bus, many actors, their traffic in one message per phase.

`SensorHost` is the sensors' way onto Zenoh. It is named by the ids it runs (`keys.spec_of`)
and speaks on that name's keys: the world's ticks for its sensors come in one `Batch`
(world/tick/<host>), the radio's deliveries for one (tick, round) in one `Delivery`
(radio/rx/<host>); what its actors say in one loop turn goes out as one Batch of frames
(radio/tx/<host>) and one of controls (world/control/<host>). The messages of a swarm per
phase are then a few per host, not a few per sensor: on this 2-core machine a message costs
about as much CPU as a sensor's whole round, and counting per sensor set the emulator's speed.
Every message is checked where it comes in; frames heard by several of its sensors are
checked once (`SharedFrames`).

It applies the faults that name its sensors (admin/fault): kill is a crash-stop (the actor
and all it held are gone; its token goes with it), restart brings a killed sensor back as a
new incarnation with its last checkpoint restored, pause freezes one (`SensorActor.pause`).
Every `emulator.checkpoint_every` ticks each sensor's checkpoint is written to
`checkpoint_dir` (write to a temporary file, then rename: a crash mid-write leaves the previous
checkpoint whole). A fault for sensors this process does not run is ignored.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from coopsense.agents.actor import Heard, SensorActor
from coopsense.agents.coverage import mission_ticks
from coopsense.agents.node import SensorNode
from coopsense.protocol.bus import Bus, BusConfig, InboxClosed, IncomingQuery, Received, Token
from coopsense.protocol.checks import Context
from coopsense.protocol.claims import SETTLE, Claim, refused
from coopsense.protocol.codec import encode
from coopsense.protocol.fault_schedule import FaultSchedule, when
from coopsense.protocol.frames import Batch, ControlMsg, Delivery, TickMsg, WireMessage, batch
from coopsense.protocol.inbound import RejectLog, SharedFrames, accept
from coopsense.protocol.keys import KeyError_, Keys, spec_of
from coopsense.protocol.lifecycle import (
    Departures,
    Link,
    StatedFailure,
    Waiting,
    acknowledge,
    presence,
    run_parts,
)
from coopsense.protocol.messages import Fault, FaultAck, HostStats
from coopsense.protocol.scenario import Scenario

log = logging.getLogger("coopsense.sensors")
_CHECK_EVERY = 0.5  # seconds between looks at faults due and checkpoints
WORLD_GRACE = 2.0  # seconds a batch waits, once the world's token went, for a Stop


class SensorHost:
    """The sensors `ids` of one process, with their traffic, faults and checkpoints."""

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
        self.ids = sorted(ids)
        self.name = spec_of(self.ids)
        self.every = scenario.emulator.checkpoint_every
        self.dir = checkpoint_dir or Path(tempfile.gettempdir()) / f"coopsense-{swarm}-checkpoints"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.ctx = Context(
            scenario.sensors.count,
            scenario.grid.n_cells,
            scenario.sensors.dims,
            len(scenario.consensus.user_filters),
        )
        self.shared = SharedFrames(self.ctx)  # frames checked once for all these sensors
        self.rejects = RejectLog(f"sensor host {self.name}")
        self.inbox = bus.subscribe(self.keys.tick(self.name))
        bus.subscribe(self.keys.rx(self.name), into=self.inbox)
        bus.subscribe(self.keys.fault, into=self.inbox)
        self.tx = bus.publisher(self.keys.tx(self.name), block=True)
        self.control = bus.publisher(self.keys.control(self.name), block=True)
        self.stats_queries = bus.queryable(self.keys.host_stats(self.name))
        self.actors: dict[int, SensorActor] = {}
        self.tasks: dict[int, asyncio.Task[None]] = {}
        self.incarnation = dict.fromkeys(self.ids, 0)
        self.saved_tick = dict.fromkeys(self.ids, -1)
        self.stopping = False
        self.pending = FaultSchedule()  # faults taken, not applied yet
        self.crashed: list[dict[str, Any]] = []  # the books of the sensors killed here
        self.outbox: list[tuple[int, WireMessage]] = []
        self._flush_due = False
        self.world = bus.watch_liveliness(self.keys.alive("world", 0))
        # the sensors' tokens: one that goes is not sent to any more (`SensorNode.neighbour_gone`)
        self.sensor_tokens = bus.watch_liveliness(self.keys.alive("sensor", "*"), history=False)
        self.departures = Departures()  # tokens gone, not yet taken for their sensors' going
        self.world_seen = False
        self.world_gone_at: float | None = None  # when its token went, if it has
        self.last_tick = mission_ticks(scenario) - 1
        self.ticked = False  # a tick came from the world
        self.joined: set[int] = set()  # sensors that took their first tick in this process
        self.waiting = Waiting(time.monotonic())
        self.link = Link()  # this process's link to the router, which its actors share

    # -- the actors' traffic ------------------------------------------------------------------

    def post(self, sensor: int, messages: list[WireMessage]) -> None:
        """What an actor says; sent with everything else said in this loop turn."""
        self.outbox += [(sensor, m) for m in messages]
        if not self._flush_due:
            self._flush_due = True
            asyncio.get_running_loop().call_soon(self._flush)

    def _flush(self) -> None:
        self._flush_due = False
        out, self.outbox = self.outbox, []
        frames = [(i, m.encode()) for i, m in out if not isinstance(m, ControlMsg)]
        controls = [(i, m.encode()) for i, m in out if isinstance(m, ControlMsg)]
        with contextlib.suppress(Exception):  # a bus closing under us: the mission is over
            if frames:
                self.tx.put(batch(frames))
            if controls:
                self.control.put(batch(controls))

    def _on_item(self, item: Received) -> None:
        if item.key == self.keys.fault:
            fault = accept(item.payload, Fault, self.ctx, self.rejects, key=item.key)
            mine = [] if fault is None else [i for i in fault.sensors if i in self.incarnation]
            if fault is not None and mine:
                self._ack(fault, mine)
            return
        if item.key == self.keys.tick(self.name):
            self._on_ticks(item)
        else:
            self._on_delivery(item)

    def _rejoin(self, actor: SensorActor, tick: int) -> None:
        """This process started while the mission was under way (after a crash, say): the
        sensor comes back as a newer incarnation, from its checkpoint if there is one."""
        i = actor.id
        at = actor.node.rejoin(tick, self._load(i))
        self.incarnation[i] = actor.node.incarnation
        restored = f"its checkpoint of tick {at} restored" if at is not None else "no checkpoint"
        log.warning(
            "sensor %d rejoins the mission at tick %d as incarnation %d (%s)",
            i, tick, self.incarnation[i], restored,
        )  # fmt: skip

    def _ack(self, fault: Fault, mine: list[int]) -> None:
        """Take a fault that names sensors of this batch, or refuse it, and say which."""
        running = [i for i in mine if i in self.actors]
        now = max(self._sensor_ticks().values(), default=0)
        refusal = {
            "kill": ("" if running else f"sensors {spec_of(mine)} are not running"),
            "pause": ("" if running else f"sensors {spec_of(mine)} are not running"),
            "restart": (
                f"sensors {spec_of(running)} are running (a restart brings back a killed one)"
                if running == mine
                else ""
            ),
        }.get(fault.kind, "")
        if refusal:
            ack = FaultAck.of(fault, f"sensors-{self.name}", refusal, taken=False)
        else:
            self.pending.add(fault)
            chosen = running if fault.kind != "restart" else sorted(set(mine) - set(running))
            how = f" for {fault.seconds:g} s" if fault.kind == "pause" else ""
            at = "at once" if fault.kind == "restart" else when(fault, now)
            said = f"{fault.kind}s sensors {spec_of(chosen)}{how} {at}"
            ack = FaultAck.of(fault, f"sensors-{self.name}", said)
        acknowledge(self.bus, self.keys, ack)

    def _on_ticks(self, item: Received) -> None:
        ticks = accept(item.payload, Batch, self.ctx, self.rejects, key=item.key)
        if ticks is None:
            return
        now = time.monotonic()
        for sensor, raw in ticks.messages():
            tick = accept(raw, TickMsg, self.ctx, self.rejects, key=item.key)
            if tick is None:
                continue
            if tick.sensor != sensor:
                self.rejects.reject("impersonation", f"tick of {tick.sensor} as {sensor}", item.key)
                continue
            actor = self.actors.get(sensor)
            if actor is None:
                if sensor not in self.incarnation:
                    self.rejects.reject("not-mine", f"a tick for sensor {sensor}", item.key)
                continue
            if sensor not in self.joined:
                self.joined.add(sensor)
                if tick.tick > 0 and self.incarnation[sensor] == 0:
                    self._rejoin(actor, tick.tick)
            actor.take_tick(tick, now)
            self.ticked = True

    def _on_delivery(self, item: Received) -> None:
        got = accept(item.payload, Delivery, self.ctx, self.rejects, key=item.key)
        if got is None:
            return
        take = self.shared.take
        for receiver, frames in got.bundles():
            actor = self.actors.get(receiver)
            if actor is None:
                if receiver not in self.incarnation:
                    self.rejects.reject("not-mine", f"frames for sensor {receiver}", item.key)
                continue
            # each checked as it comes, once for all the sensors here that hear it
            checked = [take(raw, s, actor.rejects, item.key) for s, raw in frames]
            actor.take_bundle(Heard(got.tick, got.round, [f for f in checked if f is not None]))

    # -- the host's own loop ------------------------------------------------------------------

    def _world_went(self) -> bool:
        """Whether to stop because the world went away: True after the mission's end (a
        world stopped when it was over); raises WorldGoneError before it. A Stop that comes
        with the world's going (`coopsense run` ending) has WORLD_GRACE seconds to arrive. A
        world's token that went with this process's link to the router (the router lost)
        is not the world's going: it comes back with the link (`Link.settled`)."""
        now = time.monotonic()
        if self.link.observe(self.bus.routers(), now):
            log.warning("sensors %s: back on the router after losing it", self.name)
        for event in self.world.get_nowait_all():
            self.world_seen |= event.alive
            self.world_gone_at = None if event.alive else now
        if self.world_gone_at is None or not self.world_seen:
            return False
        if not self.link.settled(self.world_gone_at, now, WORLD_GRACE):
            return False
        # the world ends the mission once it has every control of the last tick: its rounds
        # may still be under way when it goes, the radio with it
        done = min((a.node.tick for a in self.actors.values()), default=self.last_tick)
        if done >= self.last_tick:
            log.warning("sensors %s: the world went away after the mission's end", self.name)
            return True
        raise WorldGoneError(
            f"the world of swarm {self.swarm} on {self.bus.config.where} went away with the "
            f"mission under way (these sensors were at tick {done} of {self.last_tick}): "
            "it cannot go on without it"
        )

    def _say_if_waiting(self) -> None:
        """Until the world's first tick, say every few seconds what this batch waits for."""
        now = time.monotonic()
        if not self.ticked and self.waiting.due(now):
            log.warning(
                "sensors %s of swarm %s on %s: no tick from the world after %.0f s "
                "(is the world running, with --swarm %s?)",
                self.name, self.swarm, self.bus.config.where, now - self.waiting.since, self.swarm,
            )  # fmt: skip

    def _start(self, i: int, checkpoint: bytes | None = None) -> None:
        def make(restored: bytes | None) -> SensorActor:
            return SensorActor(
                self.bus, self.scenario, self.swarm, i, self.post, self.incarnation[i],
                restored, self.link,
            )  # fmt: skip

        try:
            actor = make(checkpoint)
        except ValueError as err:  # a damaged checkpoint: start afresh rather than not at all
            log.error("sensor %d: checkpoint not restored: %s", i, err)
            actor = make(None)
        self.actors[i] = actor
        self.tasks[i] = asyncio.create_task(actor.run(), name=f"sensor-{i}")

    async def run(self) -> None:
        alive = self.keys.alive("host", self.name)
        async with presence(self.bus, alive, self._serve_stats()):
            for i in self.ids:
                self._start(i)
            await self._loop()

    async def _loop(self) -> None:
        wait = asyncio.create_task(self.inbox.get_batch())
        try:
            while not self.stopping:
                done, _ = await asyncio.wait(
                    [wait, *self.tasks.values()],
                    timeout=_CHECK_EVERY,
                    return_when=asyncio.FIRST_COMPLETED,
                )
                for i, task in list(self.tasks.items()):
                    if task in done:
                        del self.tasks[i]
                        if task.exception() is not None:
                            raise RuntimeError(f"sensor {i} failed") from task.exception()
                if wait in done:
                    if isinstance(wait.exception(), InboxClosed):
                        return  # we are stopping
                    for item in wait.result():
                        self._on_item(item)
                    wait = asyncio.create_task(self.inbox.get_batch())
                self._on_sensor_tokens()
                await self._apply_due()
                self._checkpoint_due()
                self._say_if_waiting()
                if self._world_went():
                    return
        finally:
            wait.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await wait
            for actor in self.actors.values():
                actor.stop()
            await asyncio.gather(*self.tasks.values(), return_exceptions=True)

    def stop(self) -> None:
        self.stopping = True
        self.inbox.close()
        self.stats_queries.close()
        self.world.close()
        self.sensor_tokens.close()

    def _on_sensor_tokens(self) -> None:
        """Tell every actor here of each sensor whose token went, once its going is settled
        (`Departures`: not while this process's own link to the router is down)."""
        events = self.sensor_tokens.get_nowait_all()
        prefix = self.keys.alive("sensor", "")
        for who, alive in self.departures.changes(events, prefix, self.link, time.monotonic()):
            if alive or not who.isdigit():
                continue
            for actor in self.actors.values():
                actor.node.neighbour_gone(int(who))

    async def _serve_stats(self) -> None:
        query: IncomingQuery
        async for query in self.stats_queries:
            stats = HostStats(
                host=self.name,
                rejected=dict(self.rejects.counts),
                published_bytes=self.tx.bytes + self.control.bytes,
                published=self.tx.published + self.control.published,
                crashed=self.crashed,
            )
            query.reply(encode(stats))

    # -- faults and checkpoints ---------------------------------------------------------------

    def _sensor_ticks(self) -> dict[int, int]:
        """The tick each running sensor does next (its completed tick + 1)."""
        return {i: a.node.completed_tick + 1 for i, a in self.actors.items()}

    async def _apply_due(self) -> None:
        """Apply the faults that are due (`FaultSchedule.due_at_sensors`: a kill or pause
        `at_tick` T waits until the sensor has done tick T - 1, so a lockstep run with a kill is
        reproducible; a restart applies at once), each seeing what the one before did."""
        for fault in self.pending.due_at_sensors(self._sensor_ticks):
            await self._apply(fault)

    async def _apply(self, fault: Fault) -> None:
        mine = [i for i in fault.sensors if i in self.incarnation]
        for i in mine:
            if fault.kind == "kill" and i in self.actors:
                actor = self.actors.pop(i)
                actor.stop()
                task = self.tasks.pop(i, None)
                if task is not None:
                    await asyncio.gather(task, return_exceptions=True)
                self.crashed.append(crash_record(actor.node))
                log.warning("sensor %d killed", i)
            elif fault.kind == "restart" and i not in self.actors:
                self.incarnation[i] += 1
                self._start(i, self._load(i))
                log.warning("sensor %d restarted as incarnation %d", i, self.incarnation[i])
            elif fault.kind == "pause" and i in self.actors:
                self.actors[i].pause(fault.seconds)
                log.warning("sensor %d paused for %g s", i, fault.seconds)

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


def crash_record(node: SensorNode) -> dict[str, Any]:
    """What a killed sensor held, at its crash, for the books (`HostStats.crashed`)."""
    stream = node.stream
    return {
        "sensor": node.id,
        "incarnation": node.incarnation,
        "tick": node.completed_tick,
        "books": {} if stream is None else stream.books(),
        "links": {} if stream is None else stream.link_books(),
    }


class WorldGoneError(StatedFailure):
    """The world's process went away in the middle of the mission."""


class ClaimRefusedError(RuntimeError):
    """Another live batch of the swarm claimed some of these sensor ids first."""


async def claim(bus: Bus, keys: Keys, ids: list[int]) -> Token:
    """Claim the sensors `ids` for this process (`protocol.claims`): the claim's token, held
    for as long as the process runs them. Raises ClaimRefusedError naming the ids an older
    live claim holds."""
    mine = Claim.new(ids)
    token = bus.token(keys.claim(mine.name))
    seen = bus.watch_liveliness(keys.claims, history=True)
    try:
        await asyncio.sleep(SETTLE)
        live = {mine}
        for event in seen.get_nowait_all():
            try:
                other = Claim.parse(keys.claim_of(event.key))
            except KeyError_:
                continue  # a malformed claim holds nothing
            (live.add if event.alive else live.discard)(other)
    finally:
        seen.close()
    held = refused(mine, live)
    if held:
        token.undeclare()
        by = sorted(set(held.values()))
        raise ClaimRefusedError(
            f"sensors {spec_of(held)} are run by another batch of this swarm ("
            + "; ".join(f"ids {spec_of(c.ids)} since {c.since}" for c in by)
            + "): stop it first, or leave them out"
        )
    return token


async def run_sensors(
    config: BusConfig,
    scenario: Scenario,
    swarm: str,
    ids: list[int],
    stop: asyncio.Event | None = None,
    checkpoint_dir: Path | None = None,
) -> int:
    """Run the sensors `ids` until stopped; 0 after a stop, 1 if an actor failed. Raises
    ClaimRefusedError when another live batch of the swarm runs some of them."""
    async with await Bus.open(config.with_lease(scenario.emulator.lease)) as bus:
        keys = Keys(swarm)
        held = await claim(bus, keys, ids)
        try:
            host = SensorHost(bus, scenario, swarm, ids, checkpoint_dir)
            return await run_parts(bus, swarm, [host], stop or asyncio.Event())
        finally:
            held.undeclare()


__all__ = ["ClaimRefusedError", "KeyError_", "SensorHost", "run_sensors"]
