"""A process full of sensors: one bus, many actors, their traffic in one message per phase.

`SensorHost` is the sensors' way onto Zenoh. It is named by the ids it runs (`keys.spec_of`)
and speaks on that name's keys: the world's ticks for its sensors come in one `Batch`
(world/tick/<host>), the radio's deliveries for one (tick, round) in one `Delivery`
(radio/rx/<host>); what its sensors say in one loop turn goes out as one Batch of frames
(radio/tx/<host>) and one of controls (world/control/<host>). The messages of a swarm per
phase are then a few per host, not a few per sensor: on this 2-core machine a message costs
about as much CPU as a sensor's whole round. Every message is checked where it comes in;
the frames of a Delivery are read and checked at once, each once for all the sensors here that
hear it (`inbound.frames_heard`), and what its sensors say is written at once
(`frame_batch.write_frames`).

It drives its sensors' phases (`agents.nodes.SensorNodes`, sans-IO): every sensor that ends a
phase in one loop turn does so in the same call, so their arithmetic is done in rows at once.
Lockstep: a Delivery ends its receivers' phase; a sensor whose phase hears nothing new
(`resender.news_to`) says its frame again every second (`Resender`) and, after
`round_timeout`, goes on without it. Real
time: each sensor has its phase clock (`PhaseClock`, sans-IO), which holds its bundles until
its phase's deadline; the host sleeps until the earliest deadline. The sensors of a host take
a tick at the same moment, so their phases end together. A sensor is still an actor of its own
(`agents.actor`: its task, token, map queryable, pauses).

It applies the faults that name its sensors (admin/fault): kill is a crash-stop (the actor
and all it held are gone; its token goes with it), restart brings a killed sensor back as a
new incarnation with its last checkpoint restored, pause freezes one. Every
`emulator.checkpoint_every` ticks each sensor's checkpoint is written to `checkpoint_dir`
(write to a temporary file, then rename: a crash mid-write leaves the previous checkpoint
whole). A fault for sensors this process does not run is ignored.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.actor import Heard, SensorActor
from coopsense.agents.coverage import mission_ticks
from coopsense.agents.nodes import Phase, Said, SensorNodes
from coopsense.agents.phase_clock import PhaseClock
from coopsense.agents.resender import Resender, news_to
from coopsense.agents.resender import Said as Said1
from coopsense.protocol.bus import Bus, BusConfig, InboxClosed, IncomingQuery, Received, Token
from coopsense.protocol.checks import Context
from coopsense.protocol.claims import SETTLE, Claim, refused
from coopsense.protocol.codec import encode
from coopsense.protocol.fault_schedule import FaultSchedule, when
from coopsense.protocol.frame_batch import batch_bytes, cut, write_frames
from coopsense.protocol.frames import Batch, ControlMsg, Delivery, TickMsg
from coopsense.protocol.inbound import RejectLog, accept, frames_heard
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
IntArray = NDArray[np.int64]
_CHECK_EVERY = 0.5  # seconds between looks at faults due and checkpoints
_RESEND = 1.0  # lockstep: seconds in a phase with nothing heard before its frame goes again
_BUSY_SHARE = 0.9  # real time: the share of a tick its phases take
WORLD_GRACE = 2.0  # seconds a batch waits, once the world's token went, for a Stop


@dataclass
class _Running:
    """What the host keeps of one running sensor besides its row: its actor, and in lockstep
    when its phase last heard something (a give-up counts from then) and what to say again."""

    actor: SensorActor
    task: asyncio.Task[None]
    since: float
    resender: Resender
    resent_at: float = 0.0


class SensorHost:
    """The sensors `ids` of one process, with their traffic, phases, faults and checkpoints."""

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
        self.dir = checkpoint_dir or Path(tempfile.gettempdir()) / f"coopsense-{swarm}-checkpoints"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.ctx = Context(
            scenario.sensors.count,
            scenario.grid.n_cells,
            scenario.sensors.dims,
            len(scenario.consensus.user_filters),
        )
        self.realtime = scenario.emulator.timing == "realtime"
        self.round_timeout = scenario.emulator.round_timeout
        phase = _BUSY_SHARE * scenario.emulator.tick_seconds / (scenario.consensus.iterations + 1)
        self.nodes = SensorNodes(scenario, self.ids)
        self.clocks: dict[int, PhaseClock[Heard]] = {i: PhaseClock(phase) for i in self.ids}
        self.rejects = RejectLog(f"sensor host {self.name}")
        self.inbox = bus.subscribe(self.keys.tick(self.name))
        bus.subscribe(self.keys.rx(self.name), into=self.inbox)
        bus.subscribe(self.keys.fault, into=self.inbox)
        self.tx = bus.publisher(self.keys.tx(self.name), block=True)
        self.control = bus.publisher(self.keys.control(self.name), block=True)
        self.stats_queries = bus.queryable(self.keys.host_stats(self.name))
        self.running: dict[int, _Running] = {}
        self.incarnation = dict.fromkeys(self.ids, 0)
        self.saved_tick = dict.fromkeys(self.ids, -1)
        self.stopping = False
        self.pending = FaultSchedule()  # faults taken, not applied yet
        self.crashed: list[dict[str, Any]] = []  # the books of the sensors killed here
        # what its sensors said this loop turn: (senders, their messages end to end, sizes)
        self.out_frames: list[tuple[IntArray, bytes, IntArray]] = []
        self.out_controls: list[tuple[IntArray, bytes, IntArray]] = []
        self.world = bus.watch_liveliness(self.keys.alive("world", 0))
        # the sensors' tokens: one that goes is not sent to any more (`SensorNodes.neighbour_gone`)
        self.sensor_tokens = bus.watch_liveliness(self.keys.alive("sensor", "*"), history=False)
        self.departures = Departures()  # tokens gone, not yet taken for their sensors' going
        self.world_seen = False
        self.world_gone_at: float | None = None  # when its token went, if it has
        self.last_tick = mission_ticks(scenario) - 1
        self.ticked = False  # a tick came from the world
        self.joined: set[int] = set()  # sensors that took their first tick in this process
        self.waiting = Waiting(time.monotonic())
        self.link = Link()  # this process's link to the router, which its sensors share
        self._checked_at = 0.0
        self.killed: list[asyncio.Task[None]] = []  # the tasks of actors killed, ending
        self._ended: asyncio.Future[None] | None = None  # resolved when an actor's task ends

    # -- the sensors' traffic ---------------------------------------------------------------

    def _say(self, said: Said) -> None:
        """What sensors said, to go out at the end of this loop turn, each table written in the
        wire format at once; in lockstep each sensor's last control and frame are kept, to be
        said again (`Resender`)."""
        for said_table in said.tables:
            table = said_table
            gone = [k for k, i in enumerate(table.sender.tolist()) if i not in self.running]
            if gone:  # killed in the meantime: what it said goes with it
                table = table.take(np.setdiff1d(np.arange(len(table)), gone))
            if not len(table):
                continue
            data, sizes = write_frames(table)
            control = table.layout.kind == ControlMsg.LAYOUT.kind
            (self.out_controls if control else self.out_frames).append((table.sender, data, sizes))
            if self.realtime:
                continue
            for k, raw in enumerate(cut(data, sizes)):
                resender = self.running[int(table.sender[k])].resender
                said_one = Said1(int(table.tick[k]), int(table.round[k]), bytes(raw))
                (resender.note_control if control else resender.note_frame)(said_one)

    def _flush(self) -> None:
        frames, self.out_frames = self.out_frames, []
        controls, self.out_controls = self.out_controls, []
        with contextlib.suppress(Exception):  # a bus closing under us: the mission is over
            if frames:
                self.tx.put(batch_bytes(frames))
            if controls:
                self.control.put(batch_bytes(controls))

    def _live(self, sensor: int) -> _Running | None:
        """The sensor, if it runs here and is not paused."""
        running = self.running.get(sensor)
        if running is None or running.actor.paused:
            return None
        return running

    def _on_item(self, item: Received, now: float) -> None:
        if item.key == self.keys.fault:
            fault = accept(item.payload, Fault, self.ctx, self.rejects, key=item.key)
            if fault is not None and fault.kind == "kill":  # gone to all here, from its tick
                for j in fault.sensors:
                    self.nodes.killed(j, fault.at_tick)
            mine = [] if fault is None else [i for i in fault.sensors if i in self.incarnation]
            if fault is not None and mine:
                self._ack(fault, mine)
            return
        if item.key == self.keys.tick(self.name):
            self._on_ticks(item, now)
        else:
            self._on_delivery(item, now)

    def _rejoin(self, sensor: int, tick: int) -> None:
        """This process started while the mission was under way (after a crash, say): the
        sensor comes back as a newer incarnation, from its checkpoint if there is one."""
        at = self.nodes.rejoin(sensor, tick, self._load(sensor))
        self.incarnation[sensor] = self.nodes[sensor].incarnation
        restored = f"its checkpoint of tick {at} restored" if at is not None else "no checkpoint"
        log.warning(
            "sensor %d rejoins the mission at tick %d as incarnation %d (%s)",
            sensor, tick, self.incarnation[sensor], restored,
        )  # fmt: skip

    def _ack(self, fault: Fault, mine: list[int]) -> None:
        """Take a fault that names sensors of this batch, or refuse it, and say which."""
        running = [i for i in mine if i in self.running]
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

    def _on_ticks(self, item: Received, now: float) -> None:
        ticks = accept(item.payload, Batch, self.ctx, self.rejects, key=item.key)
        if ticks is None:
            return
        taken: list[TickMsg] = []
        for sensor, raw in ticks.messages():
            tick = accept(raw, TickMsg, self.ctx, self.rejects, key=item.key)
            if tick is None:
                continue
            if tick.sensor != sensor:
                self.rejects.reject("impersonation", f"tick of {tick.sensor} as {sensor}", item.key)
                continue
            running = self.running.get(sensor)
            if running is None:
                if sensor not in self.incarnation:
                    self.rejects.reject("not-mine", f"a tick for sensor {sensor}", item.key)
                continue
            if running.actor.paused:
                self.nodes[sensor].counts["dropped-while-paused"] += 1
                continue
            if sensor not in self.joined:
                self.joined.add(sensor)
                if tick.tick > 0 and self.incarnation[sensor] == 0:
                    self._rejoin(sensor, tick.tick)
            if news_to(self.nodes[sensor], tick.tick):
                running.since = now
            taken.append(tick)
            self.ticked = True
        if not taken:
            return
        self._apply_due()  # a kill at this tick comes before it
        taken = [m for m in taken if self._live(m.sensor) is not None]
        if self.realtime:
            self._start_on_clocks(taken, now)
            return
        again = [m for m in taken if self._has(m)]
        self._say(self.nodes.on_ticks(taken))
        for m in again:
            running = self.running[m.sensor]
            controls, frames = running.resender.on_tick_again(self.nodes[m.sensor], m.tick)
            self._resend(m.sensor, controls, control=True)
            self._resend(m.sensor, frames)

    def _has(self, msg: TickMsg) -> bool:
        """Whether the sensor has this tick already: done, or in hand (the world sent it again)."""
        st = self.nodes[msg.sensor]
        return msg.tick <= st.completed_tick or (st.phase is not Phase.IDLE and msg.tick == st.tick)

    def _resend(self, sensor: int, messages: list[bytes], *, control: bool = False) -> None:
        """Say these messages of a sensor's again, as they were sent."""
        if messages:
            self.nodes[sensor].counts["resent"] += len(messages)
            sizes = np.array([len(m) for m in messages], dtype=np.int64)
            part = (np.full(len(messages), sensor, dtype=np.int64), b"".join(messages), sizes)
            (self.out_controls if control else self.out_frames).append(part)

    def _on_delivery(self, item: Received, now: float) -> None:
        got = accept(item.payload, Delivery, self.ctx, self.rejects, key=item.key)
        if got is None:
            return
        bundles = []
        for receiver, heard in frames_heard(got, self.ctx, self._rejects_of, item.key):
            if self.realtime:
                self.clocks[receiver].hold(Heard(got.tick, got.round, heard))
            else:
                if news_to(self.nodes[receiver], got.tick, got.round):
                    self.running[receiver].since = now
                bundles.append((receiver, got.tick, got.round, heard))
        if bundles:
            self._say(self.nodes.on_bundles(bundles))
            self._apply_due()  # a kill at the next tick comes as soon as this one is done

    def _rejects_of(self, receiver: int) -> RejectLog | None:
        """Where a frame refused for this receiver is counted; None: it takes nothing now
        (not here: counted as not mine; paused: counted as dropped)."""
        running = self.running.get(receiver)
        if running is None:
            if receiver not in self.incarnation:
                self.rejects.reject(
                    "not-mine", f"frames for sensor {receiver}", self.keys.rx(self.name)
                )
            return None
        if running.actor.paused:
            self.nodes[receiver].counts["dropped-while-paused"] += 1
            return None
        return running.actor.rejects

    # -- real time: the phase clocks ----------------------------------------------------------

    def _start_on_clocks(self, ticks: list[TickMsg], now: float) -> None:
        """Real time: these ticks came now. A sensor that fell behind sheds load: of its
        ticks waiting, only the newest runs, the older ones give their readings and nothing
        else; a tick overtaken ends with what came."""
        newest: dict[int, TickMsg] = {}
        older: list[TickMsg] = []
        for msg in ticks:
            had = newest.get(msg.sensor)
            if had is not None:
                older.append(had)
            newest[msg.sensor] = msg
        if older:
            self.nodes.skip_ticks(older)
        overtaken = [i for i in newest if self.nodes[i].phase is not Phase.IDLE]
        while overtaken:  # end each phase with what came, every sensor's at once
            for i in overtaken:
                self.nodes[i].counts["overtaken-phases"] += 1
            self._end_phases(overtaken, now)
            overtaken = [i for i in overtaken if self.nodes[i].phase is not Phase.IDLE]
        self._say(self.nodes.on_ticks(newest.values()))
        for i, msg in newest.items():
            st = self.nodes[i]
            if st.tick == msg.tick and st.phase is not Phase.IDLE:
                self.clocks[i].start(now)

    def _end_phases(self, sensors: list[int], now: float) -> None:
        """End these sensors' current phases with the frames their clocks hold for them (and
        every late one)."""
        bundles = []
        for i in sensors:
            st = self.nodes[i]
            slot = (st.tick, st.round)
            frames = [f for heard in self.clocks[i].end_phase(now, slot) for f in heard.frames]
            bundles.append((i, st.tick, st.round, frames))
        self._say(self.nodes.on_bundles(bundles))
        for i in sensors:
            if self.nodes[i].phase is Phase.IDLE:
                self.clocks[i].idle()

    def _on_clocks(self, now: float) -> None:
        """Real time: end every phase whose deadline came; between ticks, hand over at once
        what came for the ticks done, so that what was sent in a mission's last rounds is not
        left in flight."""
        idle = [i for i in self._live_ids() if self.nodes[i].phase is Phase.IDLE]
        late = []
        for i in idle:
            for slot, held in self.clocks[i].late(self.nodes[i].completed_tick):
                late.append((i, *slot, [f for heard in held for f in heard.frames]))
        if late:
            self._say(self.nodes.on_bundles(late))
        due = [
            i
            for i in self._live_ids()
            if self.nodes[i].phase is not Phase.IDLE and self.clocks[i].phase_over(now)
        ]
        if due:
            self._end_phases(due, now)

    def _live_ids(self) -> list[int]:
        return [i for i, r in self.running.items() if not r.actor.paused]

    # -- lockstep: what is said again, and when to go on without -------------------------------

    def _gives_up_at(self, since: float) -> float:
        """When the phase waited for since `since` goes on without its bundle: `round_timeout`
        after that or after the link last came back, whichever is later; not while it is
        down."""
        if self.link.since is None:
            return time.monotonic() + self.round_timeout
        return max(since, self.link.since) + self.round_timeout

    def _on_silence(self, now: float) -> None:
        """Lockstep: a phase that heard nothing for `_RESEND` s says its frame again; one that
        heard nothing for `round_timeout`, goes on without its bundle."""
        late = []
        for i, running in self.running.items():
            st = self.nodes[i]
            if running.actor.paused or st.phase is Phase.IDLE:
                continue
            if now >= self._gives_up_at(running.since):
                late.append(i)
                running.since = now
            elif now - max(running.since, running.resent_at) >= _RESEND:
                running.resent_at = now
                self._resend(i, running.resender.on_silence(st))
        if late:
            self._say(self.nodes.on_timeouts(late))

    def _next_wait(self, now: float) -> float:
        """Seconds until the loop must look again (a phase deadline, a resend, a check)."""
        wait = max(self._checked_at + _CHECK_EVERY - now, 0.0)
        if self.realtime:
            for i in self._live_ids():
                wait = min(wait, self.clocks[i].wait_for(now, wait))
            return wait
        states = self.nodes.states
        busy = [r for i, r in self.running.items() if states[i].phase is not Phase.IDLE]
        if busy:  # the earliest resend, and the earliest give-up (it grows with `since`)
            wait = min(wait, min(max(r.since, r.resent_at) for r in busy) + _RESEND - now)
            wait = min(wait, self._gives_up_at(min(r.since for r in busy)) - now)
        return max(wait, 0.0)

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
        done = min((self.nodes[i].tick for i in self.running), default=self.last_tick)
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

    def _start(self, i: int) -> None:
        actor = SensorActor(self.bus, self.swarm, i, self.nodes, self.clocks[i], self._resumed)
        task = asyncio.create_task(actor.run(), name=f"sensor-{i}")
        task.add_done_callback(self._actor_ended)
        self.running[i] = _Running(actor, task, time.monotonic(), Resender())

    def _actor_ended(self, _: asyncio.Task[None]) -> None:
        """An actor's task ended (failed, or stopped): the loop looks at once."""
        if self._ended is not None and not self._ended.done():
            self._ended.set_result(None)

    def _resumed(self, sensor: int) -> None:
        """A pause is over: drop what waited in its clock and the tick in hand, and wait for
        the next tick."""
        self.nodes[sensor].counts["dropped-while-paused"] += self.clocks[sensor].clear()
        self.incarnation[sensor] += 1
        self.nodes.resync(sensor, self.incarnation[sensor])

    async def run(self) -> None:
        alive = self.keys.alive("host", self.name)
        async with presence(self.bus, alive, self._serve_stats()):
            for i in self.ids:
                self._start(i)
            await self._loop()

    async def _loop(self) -> None:
        wait = asyncio.create_task(self.inbox.get_batch())
        loop = asyncio.get_running_loop()
        self._ended = loop.create_future()
        for running in self.running.values():
            if running.task.done():
                self._actor_ended(running.task)
        try:
            while not self.stopping:
                now = time.monotonic()
                # two futures to wait on, whatever the sensors: an actor's end resolves one
                ended: asyncio.Future[Any] = self._ended
                done, _ = await asyncio.wait(
                    [wait, ended],
                    timeout=self._next_wait(now),
                    return_when=asyncio.FIRST_COMPLETED,
                )
                if ended in done:
                    self._ended = loop.create_future()
                    self._raise_if_failed()
                now = time.monotonic()
                self._apply_due()
                if wait in done:
                    if isinstance(wait.exception(), InboxClosed):
                        return  # we are stopping
                    for item in wait.result():
                        self._on_item(item, now)
                    wait = asyncio.create_task(self.inbox.get_batch())
                if self.realtime:
                    self._on_clocks(time.monotonic())
                else:
                    self._on_silence(now)
                self._flush()
                if now - self._checked_at >= _CHECK_EVERY:
                    self._checked_at = now
                    self._on_sensor_tokens()
                    self._checkpoint_due()
                    self._say_if_waiting()
                    self._flush()
                    if self._world_went():
                        return
        finally:
            wait.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await wait
            for running in self.running.values():
                running.actor.stop()
            ending = [*(r.task for r in self.running.values()), *self.killed]
            await asyncio.gather(*ending, return_exceptions=True)

    def _raise_if_failed(self) -> None:
        for i, running in list(self.running.items()):
            task = running.task
            if task.done() and not task.cancelled() and task.exception() is not None:
                raise RuntimeError(f"sensor {i} failed") from task.exception()

    def stop(self) -> None:
        self.stopping = True
        self.inbox.close()
        self.stats_queries.close()
        self.world.close()
        self.sensor_tokens.close()

    def _on_sensor_tokens(self) -> None:
        """Tell the sensors here of each sensor whose token went, once its going is settled
        (`Departures`: not while this process's own link to the router is down)."""
        events = self.sensor_tokens.get_nowait_all()
        prefix = self.keys.alive("sensor", "")
        for who, alive in self.departures.changes(events, prefix, self.link, time.monotonic()):
            if alive or not who.isdigit():
                continue
            self.nodes.neighbour_gone(int(who))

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
        return {i: self.nodes[i].completed_tick + 1 for i in self.running}

    def _apply_due(self) -> None:
        """Apply the faults that are due (`FaultSchedule.due_at_sensors`: a kill or pause
        `at_tick` T waits until the sensor has done tick T - 1, so a lockstep run with a kill is
        reproducible; a restart applies at once), each seeing what the one before did."""
        for fault in self.pending.due_at_sensors(self._sensor_ticks):
            self._apply(fault)

    def _apply(self, fault: Fault) -> None:
        mine = [i for i in fault.sensors if i in self.incarnation]
        for i in mine:
            if fault.kind == "kill" and i in self.running:
                self._write_checkpoint(i)  # its last, taken at a tick's end, not lost with it
                running = self.running.pop(i)
                running.actor.stop()  # its task ends by itself, its token with it
                self.killed.append(running.task)
                self.clocks[i].clear()
                self.crashed.append(self.nodes.kill(i))
                log.warning("sensor %d killed", i)
            elif fault.kind == "restart" and i not in self.running:
                self.incarnation[i] += 1
                self.nodes.set_incarnation(i, self.incarnation[i])
                checkpoint = self._load(i)
                if checkpoint is not None:
                    try:
                        self.nodes.restore(i, checkpoint)
                    except ValueError as err:  # damaged: start afresh rather than not at all
                        log.error("sensor %d: checkpoint not restored: %s", i, err)
                self._start(i)
                log.warning("sensor %d restarted as incarnation %d", i, self.incarnation[i])
            elif fault.kind == "pause" and i in self.running:
                self.running[i].actor.pause(fault.seconds)
                log.warning("sensor %d paused for %g s", i, fault.seconds)

    def _path(self, i: int) -> Path:
        return self.dir / f"sensor-{i}.npz"

    def _checkpoint_due(self) -> None:
        """Write each sensor's newest checkpoint (`SensorNodes`: taken as it completed a tick
        every `checkpoint_every`) not written yet."""
        for i in self.running:
            self._write_checkpoint(i)

    def _write_checkpoint(self, i: int) -> None:
        taken = self.nodes[i].checkpointed
        if taken is not None and taken[0] > self.saved_tick[i]:
            self._save(i, taken[1])
            self.saved_tick[i] = taken[0]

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
