"""The asyncio shell around `WorldModel`: publishes ticks, gathers controls, steps physics.

Lockstep: the world waits until every sensor, the radio and the fusion centre hold a
liveliness token, and every sensor's host too (at most `start_timeout`), then for each tick
publishes the true positions (world/state), every reading (fusion/readings) and, in one `Batch`
per host (world/tick/<host>), each of its sensors' own tick; it steps once every live
sensor's control has come (in its host's Batch on world/control/<host>) or `control_timeout`
has passed (the laggards are counted in `model.late` and keep their last control). A sensor
whose token disappears is no longer waited for.

Real time: the same start, then a tick every `emulator.tick_seconds` of wall clock, whoever has
answered: the controls that came in the tick's time are applied, the others hold their last
value (counted in `model.late`). A world that falls behind starts the next tick at once and
counts the overrun; the achieved rate is in the history's `wall_seconds`.

When the mission ends it publishes a final state and answers history queries until stopped.
From its start to its stop it answers the scenario it runs on world/scenario (`ScenarioReply`),
so that whoever attaches to the swarm learns it from the swarm.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time

import numpy as np

from coopsense.broker_sim.world_model import WorldModel
from coopsense.protocol.bus import (
    Bus,
    InboxClosed,
    IncomingQuery,
    LivelinessEvent,
    Publisher,
    Received,
)
from coopsense.protocol.checks import Context
from coopsense.protocol.codec import encode
from coopsense.protocol.frames import Batch, ControlMsg, batch
from coopsense.protocol.inbound import RejectLog, accept
from coopsense.protocol.keys import KeyError_, Keys, ids_of, spec_of
from coopsense.protocol.lifecycle import (
    Departures,
    Link,
    StatedFailure,
    Waiting,
    acknowledge,
    presence,
)
from coopsense.protocol.messages import (
    Fault,
    FaultAck,
    HistoryReply,
    ScenarioReply,
    WorldState,
    f64,
    i32,
)
from coopsense.protocol.scenario import Scenario

log = logging.getLogger("coopsense.world")
_RESEND = 1.0  # seconds before a silent sensor's tick is sent again
_LIVELINESS_POLL = 0.1


class StartTimeoutError(StatedFailure):
    """Not every part of the swarm came alive in time."""


class WorldActor:
    def __init__(self, bus: Bus, scenario: Scenario, swarm: str) -> None:
        self.bus, self.scenario = bus, scenario
        self.keys = Keys(swarm)
        self.model = WorldModel(scenario)
        self.ctx = Context(scenario.sensors.count, scenario.grid.n_cells, scenario.sensors.dims)
        self.rejects = RejectLog("world")
        self.controls = bus.subscribe(self.keys.control("*"))
        self.alive = bus.watch_liveliness(self.keys.alive("*", "*"))
        self.history_queries = bus.queryable(self.keys.world_history)
        self.scenario_queries = bus.queryable(self.keys.world_scenario)
        self.faults_in = bus.subscribe(self.keys.fault)
        self.started = time.monotonic()
        self.hosts: dict[str, list[int]] = {}  # live hosts, by name
        self.tick_pubs: dict[str, Publisher] = {}
        self.state_pub = bus.publisher(self.keys.world_state, block=True)
        self.readings_pub = bus.publisher(self.keys.fusion_readings, block=True)
        self.wall_seconds = 0.0
        self.published_bytes = 0  # by the world during the mission (ticks, states, readings)
        self.under_way = asyncio.Event()  # the whole swarm came: the first tick begins
        self.done = asyncio.Event()
        self.stopped = asyncio.Event()
        self.counts_resent = 0
        self._last_state = b""  # the current tick's WorldState, encoded
        self.link = Link()  # this session's link to the router
        self.departures = Departures()  # tokens gone, not yet taken for their parts' going

    async def run(self) -> None:
        served = (self._serve_history(), self._serve_scenario())
        async with presence(self.bus, self.keys.alive("world", 0), *served):
            await self._wait_for_swarm()
            started = self.started = time.monotonic()
            self.under_way.set()
            realtime = self.scenario.emulator.timing == "realtime"
            while not self.model.finished and not self.stopped.is_set():
                if realtime:
                    await self._tick_on_clock(started)
                else:
                    await self._tick()
                self.wall_seconds = time.monotonic() - started
                self.published_bytes = self._published()
            if self.stopped.is_set():
                return
            m = self.model
            live = m.live_ids
            final = WorldState(tick=m.tick, ids=i32(live), q=f64(m.q[live]), final=True)
            self.state_pub.put(encode(final))
            self.done.set()
            await self._refuse_faults()  # answering history queries meanwhile

    async def _refuse_faults(self) -> None:
        """After the mission: every fault heard is refused, and says why, until stopped."""
        with contextlib.suppress(InboxClosed):
            async for item in self.faults_in:
                fault = accept(item.payload, Fault, self.ctx, self.rejects, key=item.key)
                if fault is not None:
                    said = f"the mission ended at tick {self.model.tick}"
                    acknowledge(self.bus, self.keys, FaultAck.of(fault, "world", said, taken=False))

    def _published(self) -> int:
        pubs = [*self.tick_pubs.values(), self.state_pub, self.readings_pub]
        return sum(pub.bytes for pub in pubs)

    def stop(self) -> None:
        self.stopped.set()
        queries = (self.history_queries, self.scenario_queries)
        for inbox in (self.controls, self.alive, *queries, self.faults_in):
            inbox.close()

    def _hosted(self) -> set[int]:
        return {i for ids in self.hosts.values() for i in ids}

    def _wall(self) -> float:
        """Seconds since the start, for the fault log."""
        return time.monotonic() - self.started

    def _on_liveliness(self, events: list[LivelinessEvent]) -> None:
        """Tokens that came are taken at once; one that went is taken for its part's going
        only once `Link.settled` says so: with the router lost, every token goes at once,
        and comes back with it (DESIGN.md §7.3)."""
        self._hear_faults()  # a restart heard before its sensor's token: back at its tick
        now = time.monotonic()
        if self.link.observe(self.bus.routers(), now):
            log.warning("swarm %s: back on the router after losing it", self.keys.swarm)
        prefix = self.keys.alive("", "").rstrip("/") + "/"
        for who, alive in self.departures.changes(events, prefix, self.link, now):
            self._on_token(who, alive=alive)

    def _on_token(self, who: str, *, alive: bool) -> None:
        role, _, ident = who.partition("/")
        if role == "host":
            self._on_host(ident, alive=alive)
        gone = self.model.on_token(who, alive=alive, wall=self._wall())
        if gone is not None:
            log.warning("sensor %d is gone; no longer waiting for it", gone)

    def _on_host(self, name: str, *, alive: bool) -> None:
        try:
            ids = ids_of(name)
        except KeyError_:
            return
        if alive:
            self.hosts[name] = [i for i in ids if i < self.model.n]
        else:
            self.hosts.pop(name, None)

    async def _wait_for_swarm(self) -> None:
        timeout = self.scenario.emulator.start_timeout
        started = time.monotonic()
        deadline, waiting = started + timeout, Waiting(started)
        everyone = set(range(self.model.n))
        while self.model.absent() or not everyone <= self._hosted():
            now = time.monotonic()
            missing = self._missing(everyone)
            if now >= deadline:
                raise StartTimeoutError(
                    f"swarm {self.keys.swarm} on {self.bus.config.where}: not alive after the "
                    f"{timeout:g} s start timeout (emulator.start_timeout): {missing}"
                )
            if waiting.due(now):
                log.warning(
                    "swarm %s on %s: waiting for %s (%.0f s of the %g s start timeout)",
                    self.keys.swarm, self.bus.config.where, missing, now - started, timeout,
                )  # fmt: skip
            with contextlib.suppress(TimeoutError):
                wait = min(deadline, waiting.next) - now
                self._on_liveliness(await asyncio.wait_for(self.alive.get_batch(), wait))

    def _missing(self, everyone: set[int]) -> str:
        """The parts not alive yet, for a message: radio, fusion centre, sensors by id."""
        absent = self.model.absent()
        names = {"radio/0": "the radio", "fusion/0": "the fusion centre"}
        parts = [names.get(p, p) for p in absent if not p.startswith("sensor/")]
        sensors = sorted(int(p.removeprefix("sensor/")) for p in absent if p.startswith("sensor/"))
        unhosted = sorted(everyone - self._hosted())
        said = [*parts]
        if sensors:
            said.append(f"sensors {spec_of(sensors)}")
        if unhosted:
            said.append(f"a batch running sensors {spec_of(unhosted)}")
        return ", ".join(said) or "nothing"

    def _hear_faults(self) -> None:
        """Faults heard so far, each answered and kept until its tick (`WorldModel.take`)."""
        for item in self.faults_in.get_nowait_all():
            fault = accept(item.payload, Fault, self.ctx, self.rejects, key=item.key)
            if fault is not None:
                acknowledge(self.bus, self.keys, self.model.take(fault))

    def _take_faults(self) -> None:
        """Faults heard so far, each answered; those due at this tick take effect (kill,
        restart) and are logged with the tick and the wall time (`WorldModel.apply_due`)."""
        self._hear_faults()
        for fault in self.model.apply_due(self._wall()):
            log.warning("fault at tick %d: %s", self.model.tick, fault.kind)

    def _open_tick(self) -> dict[int, bytes]:
        """Publish the current tick: the state, the readings, each host's sensors' ticks."""
        self._take_faults()
        self._on_liveliness(self.alive.get_nowait_all())
        for i in self.model.rejoin(self._wall()):
            log.warning("sensor %d is back", i)
        ticks, state, readings = self.model.begin_tick()
        self._last_state = encode(state)
        self.state_pub.put(self._last_state)
        self.readings_pub.put(encode(readings))
        sent = {msg.sensor: msg.encode() for msg in ticks}
        self._send_ticks(sent)
        return sent

    def _send_ticks(self, ticks: dict[int, bytes]) -> None:
        """Each host gets one Batch with the ticks of its sensors among `ticks`."""
        for name, ids in self.hosts.items():
            mine = [(i, ticks[i]) for i in ids if i in ticks]
            if not mine:
                continue
            pub = self.tick_pubs.get(name)
            if pub is None:
                pub = self.tick_pubs[name] = self.bus.publisher(self.keys.tick(name), block=True)
            pub.put(batch(mine))

    async def _tick_on_clock(self, started: float) -> None:
        m = self.model
        self._open_tick()
        end = started + (m.tick + 1) * self.scenario.emulator.tick_seconds
        while (now := time.monotonic()) < end:
            try:
                async with asyncio.timeout(end - now):
                    items = await self.controls.get_batch()
            except TimeoutError:
                break
            except InboxClosed:
                return
            for item in items:
                self._on_control(item)
        for item in self.controls.get_nowait_all():
            self._on_control(item)
        if time.monotonic() > end + self.scenario.emulator.tick_seconds:
            m.counts["overrun"] += 1
        m.end_tick()

    def _control_deadline(self, opened: float) -> float:
        """When the laggards stop being waited for: `control_timeout` after the tick opened
        or the link last came back, whichever is later; never while the link is down (what
        was sent meanwhile went nowhere, and is sent again)."""
        since = self.link.since
        if since is None:
            return time.monotonic() + _LIVELINESS_POLL
        return max(opened, since) + self.scenario.emulator.control_timeout

    async def _tick(self) -> None:
        m = self.model
        sent = self._open_tick()
        opened = time.monotonic()
        resend_at = opened + _RESEND
        state = self.state_pub
        while not m.ready():
            now = time.monotonic()
            deadline = self._control_deadline(opened)
            if now >= deadline:
                log.warning("tick %d: no control from sensors %s", m.tick, m.missing()[:10])
                break
            if now >= resend_at:
                # a tick lost on the way (a first put can be, under load; every put while the
                # router is away) would cost the whole timeout; a sensor that has it already
                # answers the copy with its control again, the one that may have been lost
                self._send_ticks({i: sent[i] for i in m.missing() if i in sent})
                if self.link.up:
                    state.put(self._last_state)
                self.counts_resent += len(m.missing())
                resend_at = now + _RESEND
            try:
                # woken at least every _LIVELINESS_POLL: a sensor that is gone (crashed,
                # paused) must stop being waited for even when no control comes at all
                async with asyncio.timeout(min(deadline, resend_at, now + _LIVELINESS_POLL) - now):
                    items = await self.controls.get_batch()
            except TimeoutError:
                items = []
            except InboxClosed:
                return
            for item in items:
                self._on_control(item)
            self._on_liveliness(self.alive.get_nowait_all())
        m.end_tick()

    def _on_control(self, item: Received) -> None:
        try:
            _, _, ids = self.keys.host_of(item.key)  # world/control/* only: kind is control
        except KeyError_ as err:
            self.rejects.reject("bad-key", str(err), item.key)
            return
        controls = accept(item.payload, Batch, self.ctx, self.rejects, key=item.key)
        if controls is None:
            return
        mine = set(ids)
        for sender, raw in controls.messages():
            if sender not in mine:
                self.rejects.reject("impersonation", f"a control of {sender}", item.key)
                continue
            msg = accept(raw, ControlMsg, self.ctx, self.rejects, key=item.key, sender=sender)
            if msg is not None:
                self.model.on_control(msg)

    def history(self) -> HistoryReply:
        m = self.model
        return HistoryReply(
            ticks=m.tick,
            n=m.n,
            dims=self.scenario.sensors.dims,
            trajectory=f64([q.ravel() for q in m.trajectory]),
            leader=f64(m.leader).reshape(m.tick, self.scenario.sensors.dims),
            late=np.array([m.late[i] for i in range(m.n)], dtype="<i8"),
            alive=np.array(m.alive, dtype="<u1").reshape(m.tick, m.n),
            wall_seconds=self.wall_seconds,
            faults=self.model.faults,
            published_bytes=self.published_bytes,
        )

    async def _serve_history(self) -> None:
        query: IncomingQuery
        async for query in self.history_queries:
            query.reply(encode(self.history()))

    async def _serve_scenario(self) -> None:
        said = encode(
            ScenarioReply(swarm=self.keys.swarm, scenario=self.scenario.model_dump(mode="json"))
        )
        query: IncomingQuery
        async for query in self.scenario_queries:
            query.reply(said)
