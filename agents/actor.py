"""The asyncio shell around one `SensorNode`: its ticks and bundles in, its messages out.

An actor is one sensor: its own task, its own liveliness token (alive/sensor/<i>) and map
queryable (agent/<i>/map), its own timeouts and phase clock. Its traffic goes through the host
that runs it (`agents.host`), which takes the host's messages off Zenoh, checks them, hands each
actor its own (`take_tick`, `take_bundle`), and sends what the actors say (`post`) in one
message per kind a loop turn. What it guarantees: every frame is checked before the node sees
it and a bad one is counted, never raised; a round whose bundle does not come within
`round_timeout` goes on without it (counted in `node.counts["timeouts"]`).

Real time: a `PhaseClock` keeps the schedule of each tick's phases and holds the bundles until
their phase ends (the host puts them there); the actor only sleeps until the clock's deadline
or the next tick. A
TickMsg that comes while the previous tick is still running ends that tick at once with what
it has: the sensor never blocks on a neighbour, nor falls behind the world.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from coopsense.agents.node import Frame, Phase, SensorNode
from coopsense.agents.phase_clock import PhaseClock
from coopsense.agents.resender import Resender
from coopsense.protocol.bus import Bus, Inbox, InboxClosed, IncomingQuery
from coopsense.protocol.codec import encode
from coopsense.protocol.frames import TickMsg, WireMessage
from coopsense.protocol.inbound import RejectLog
from coopsense.protocol.keys import Keys
from coopsense.protocol.lifecycle import Link, Presence, presence
from coopsense.protocol.scenario import Scenario

_IDLE_POLL = 1.0
_RESEND = 1.0  # lockstep: seconds in a phase with nothing heard before its frame goes again
_BUSY_SHARE = 0.9  # real time: the share of a tick its phases take
Post = Callable[[int, list[WireMessage]], None]


@dataclass
class Heard:
    """What the radio delivered to one sensor for one (tick, round), checked by its host."""

    tick: int
    round: int
    frames: list[Frame] = field(default_factory=list)


@dataclass
class Ticked:
    """A tick for this sensor, and when its host took it: every sensor of a host starts the
    tick's phases at that same moment, so they end them together and their frames leave in
    one message."""

    msg: TickMsg
    at: float


@dataclass
class _Pause:
    seconds: float


Item = Ticked | Heard | _Pause


class SensorActor:
    """Sensor `sensor_id` of swarm `swarm`: its messages come from its host through
    `take_tick` / `take_bundle`, and go back through `post(sensor_id, messages)`; its
    `rejects` count what its host refused of this sensor's traffic."""

    def __init__(
        self,
        bus: Bus,
        scenario: Scenario,
        swarm: str,
        sensor_id: int,
        post: Post,
        incarnation: int = 0,
        checkpoint: bytes | None = None,
        link: Link | None = None,
    ) -> None:
        self.bus = bus
        self.keys = Keys(swarm)
        self.id = sensor_id
        self.node = SensorNode(scenario, sensor_id, incarnation)
        if checkpoint is not None:
            self.node.restore(checkpoint)
        self.post = post
        self.rejects = RejectLog(f"sensor {sensor_id}")
        self.round_timeout = scenario.emulator.round_timeout
        self.inbox: Inbox[Item] = Inbox()
        self.queries = bus.queryable(self.keys.agent_map(sensor_id))
        self.realtime = scenario.emulator.timing == "realtime"
        self.presence: Presence | None = None
        self.stopping = False
        rounds = scenario.consensus.iterations
        phase = _BUSY_SHARE * scenario.emulator.tick_seconds / (rounds + 1)
        self.clock: PhaseClock[Heard] = PhaseClock(phase)
        # its host's link to the router (None: taken as always up); a round is not given up
        # on while the link is down, nor before `round_timeout` after it came back
        self.link = link
        self.resender = Resender()

    # -- what the host hands over ------------------------------------------------------------

    def take_tick(self, tick: TickMsg, at: float) -> None:
        self.inbox.push(Ticked(tick, at))

    def take_bundle(self, heard: Heard) -> None:
        """Lockstep: the bundle ends the phase it is for, so it wakes the actor. Real time: it
        waits in the clock for its phase to end, which only the clock's deadline does: no
        wake-up per bundle."""
        if self.realtime:
            self.clock.hold(heard)
        else:
            self.inbox.push(heard)

    def pause(self, seconds: float) -> None:
        """Freeze for `seconds`, as a stopped process would: no frames, no token (the swarm
        sees this sensor gone); then drop what came meanwhile and wait for the next tick."""
        self.inbox.push(_Pause(seconds))

    def stop(self) -> None:
        """End the loop now: what is still queued is not worked through (under overload it
        could take longer than anyone waits for a stop)."""
        self.stopping = True
        self.inbox.close()
        self.queries.close()

    # -- the loop -----------------------------------------------------------------------------

    async def run(self) -> None:
        """Serve until stopped or the task is cancelled."""
        alive = self.keys.alive("sensor", self.id)
        async with presence(self.bus, alive, self._serve_queries()) as self.presence:
            await (self._loop_on_clock() if self.realtime else self._loop())

    def _gives_up_at(self, since: float) -> float:
        """When the phase waited for since `since` goes on without its bundle: `round_timeout`
        after that or after the link last came back, whichever is later; not while it is
        down."""
        link = self.link
        if link is None:
            return since + self.round_timeout
        if link.since is None:
            return time.monotonic() + self.round_timeout
        return max(since, link.since) + self.round_timeout

    async def _loop(self) -> None:
        since = time.monotonic()  # when something last came
        while not self.stopping:
            waiting = self.node.phase is not Phase.IDLE
            now = time.monotonic()
            give_up = self._gives_up_at(since)
            wait = min(give_up - now, _RESEND) if waiting else _IDLE_POLL
            try:
                # asyncio.timeout, not wait_for: no task per message (get_batch is cancel-safe)
                async with asyncio.timeout(max(wait, 0.0)):
                    items = await self.inbox.get_batch()
            except TimeoutError:
                if waiting and time.monotonic() >= self._gives_up_at(since):
                    self._send(self.node.on_timeout())
                    since = time.monotonic()
                elif waiting:
                    self._send(self.resender.on_silence(self.node), note=False)
                continue
            except InboxClosed:
                return
            since = time.monotonic()
            for item in items:
                if self.stopping:
                    return
                if isinstance(item, _Pause):
                    await self._paused(item.seconds)
                    break
                if isinstance(item, Ticked):
                    self._on_tick(item.msg)
                else:
                    self._send(self.node.on_bundle(item.tick, item.round, item.frames))

    def _on_tick(self, msg: TickMsg) -> None:
        node = self.node
        again = msg.tick <= node.completed_tick or (
            node.phase is not Phase.IDLE and msg.tick == node.tick
        )
        self._send(node.on_tick(msg))
        if again:
            self._send(self.resender.on_tick_again(node, msg.tick), note=False)

    async def _loop_on_clock(self) -> None:
        clock, node = self.clock, self.node
        while not self.stopping:
            try:
                async with asyncio.timeout(clock.wait_for(time.monotonic(), _IDLE_POLL)):
                    items = await self.inbox.get_batch()
            except TimeoutError:
                items = []
            except InboxClosed:
                return
            # a process that fell behind sheds load: of the ticks waiting, only the newest
            # runs; the older ones give the node their readings and nothing else
            ticks = [k for k, item in enumerate(items) if isinstance(item, Ticked)]
            for k, item in enumerate(items):
                if self.stopping:
                    return
                if isinstance(item, _Pause):
                    await self._paused(item.seconds)
                    break
                if not isinstance(item, Ticked):  # bundles go to the clock, not through here
                    continue
                if k < ticks[-1]:
                    node.skip_tick(item.msg)
                else:
                    self._send(self._start_on_clock(item))
            if node.phase is Phase.IDLE:
                for slot, bundles in clock.late(node.completed_tick):
                    node.on_bundle(*slot, self._open_all(bundles))
            if node.phase is not Phase.IDLE and clock.phase_over(time.monotonic()):
                self._send(self._end_phase())

    async def _paused(self, seconds: float) -> None:
        if self.presence is not None:
            self.presence.withdraw()
        await asyncio.sleep(seconds)
        dropped = len(self.inbox.get_nowait_all()) + self.clock.clear()
        self.node.counts["dropped-while-paused"] += dropped
        self.node.resync()
        if self.presence is not None:
            self.presence.restore()

    def _end_phase(self) -> list[WireMessage]:
        """Hand the node the current phase's frames and every late one."""
        node = self.node
        slot = (node.tick, node.round)
        frames = self._open_all(self.clock.end_phase(time.monotonic(), slot))
        out = node.on_bundle(*slot, frames)
        if node.phase is Phase.IDLE:
            self.clock.idle()
        return out

    def _start_on_clock(self, tick: Ticked) -> list[WireMessage]:
        out: list[WireMessage] = []
        while self.node.phase is not Phase.IDLE:  # a tick overtaken: end it with what came
            self.node.counts["overtaken-phases"] += 1
            out += self._end_phase()
        out += self.node.on_tick(tick.msg)
        if self.node.tick == tick.msg.tick and self.node.phase is not Phase.IDLE:
            self.clock.start(tick.at)
        return out

    @staticmethod
    def _open_all(bundles: list[Heard]) -> list[Frame]:
        return [f for heard in bundles for f in heard.frames]

    def _send(self, messages: list[WireMessage], *, note: bool = True) -> None:
        if messages:
            if note:
                self.resender.note(messages)
            else:  # said again
                self.node.counts["resent"] += len(messages)
            self.post(self.id, messages)

    async def _serve_queries(self) -> None:
        query: IncomingQuery
        async for query in self.queries:
            reply = self.node.map_reply()
            counts = {
                **reply.counts,
                **self.clock.counts,
                **{f"rejected-{k}": v for k, v in self.rejects.counts.items()},
            }
            query.reply(encode(reply.model_copy(update={"counts": counts})))
