"""The asyncio shell around one `SensorNode`: bytes from Zenoh in, bytes to Zenoh out.

The actor uses only its own keys (tick/<i>, rx/<i> in; tx/<i>, control/<i> out; agent/<i>/map
and alive/sensor/<i>), so it runs unchanged in any process on any machine. What it guarantees:
every inbound message is validated at the edge and a bad one is counted, never raised; a round
whose bundle does not come within `round_timeout` goes on without it (counted in
`node.counts["timeouts"]`); outbound frames use blocking publishers, so the local transmit
queue never sheds them (Zenoh may still lose them on a broken link).

Real time: the actor keeps the clock. A tick's L + 1 phases each last an equal share of 90% of
`emulator.tick_seconds` from the moment its TickMsg came (the rest is slack before the next
tick); a phase ends at its deadline, or sooner once every neighbour it expects has been heard.
The node then gets whatever arrived for that (tick, round), plus every frame that came too
late for its own round (the node counts those as stale and lets only the streaming filter
take them). A TickMsg that
comes while the previous tick is still running ends that tick at once with what it has: the
sensor never blocks on a neighbour, nor falls behind the world.
"""

from __future__ import annotations

import asyncio
import time
from collections import defaultdict

from agents.node import Phase, SensorNode
from protocol.bus import Bus, Inbox, InboxClosed, IncomingQuery, Received
from protocol.codec import encode
from protocol.inbound import RejectLog, accept
from protocol.keys import KeyError_, Keys
from protocol.lifecycle import Presence, presence
from protocol.messages import Beacon, Context, ControlMsg, Message, RoundFrame, RxBundle, TickMsg
from protocol.scenario import Scenario

_IDLE_POLL = 1.0
_PAUSE = "\0pause"  # not a key: the wake-up `pause` pushes into the inbox
_BUSY_SHARE = 0.9  # real time: the share of a tick its phases take


class SensorActor:
    """Sensor `sensor_id` of swarm `swarm`, on a shared bus."""

    def __init__(
        self,
        bus: Bus,
        scenario: Scenario,
        swarm: str,
        sensor_id: int,
        incarnation: int = 0,
        checkpoint: bytes | None = None,
    ) -> None:
        self.bus = bus
        self.keys = Keys(swarm)
        self.id = sensor_id
        self.node = SensorNode(scenario, sensor_id, incarnation)
        if checkpoint is not None:
            self.node.restore(checkpoint)
        self.ctx = Context(scenario.sensors.count, scenario.grid.n_cells, scenario.sensors.dims)
        self.rejects = RejectLog(f"sensor {sensor_id}")
        self.round_timeout = scenario.emulator.round_timeout
        self.tx = bus.publisher(self.keys.tx(sensor_id), block=True)
        self.control = bus.publisher(self.keys.control(sensor_id), block=True)
        self.inbox: Inbox[Received] = bus.subscribe(self.keys.tick(sensor_id))
        bus.subscribe(self.keys.rx(sensor_id), into=self.inbox)
        self.queries = bus.queryable(self.keys.agent_map(sensor_id))
        self.realtime = scenario.emulator.timing == "realtime"
        self.presence: Presence | None = None
        self.pause_for = 0.0
        self.stopping = False
        rounds = scenario.consensus.iterations
        self.phase_seconds = _BUSY_SHARE * scenario.emulator.tick_seconds / (rounds + 1)
        self.phase_end = 0.0
        # real time: frames by the (tick, round) they were sent for, until their phase ends
        self.waiting: defaultdict[tuple[int, int], list[RxBundle]] = defaultdict(list)

    async def run(self) -> None:
        """Serve until the inbox is closed (by `stop`) or the task is cancelled."""
        alive = self.keys.alive("sensor", self.id)
        async with presence(self.bus, alive, self._serve_queries()) as self.presence:
            await self._loop()

    def pause(self, seconds: float) -> None:
        """Freeze for `seconds`, as a stopped process would: no frames, no token (the swarm
        sees this sensor gone); then drop what came meanwhile and wait for the next tick."""
        self.pause_for = seconds
        self.inbox.push(Received(_PAUSE, b""))  # wakes the loop now

    async def _paused(self) -> None:
        seconds, self.pause_for = self.pause_for, 0.0
        if self.presence is not None:
            self.presence.withdraw()
        await asyncio.sleep(seconds)
        self.node.counts["dropped-while-paused"] += len(self.inbox.get_nowait_all())
        self.waiting.clear()
        self.node.resync()
        if self.presence is not None:
            self.presence.restore()

    def stop(self) -> None:
        """End the loop now: what is still queued is not worked through (under overload it
        could take longer than anyone waits for a stop)."""
        self.stopping = True
        self.inbox.close()
        self.queries.close()

    async def _loop(self) -> None:
        if self.realtime:
            await self._loop_on_clock()
            return
        while not self.stopping:
            waiting = self.node.phase is not Phase.IDLE
            try:
                # asyncio.timeout, not wait_for: no task per message (get_batch is cancel-safe)
                async with asyncio.timeout(self.round_timeout if waiting else _IDLE_POLL):
                    items = await self.inbox.get_batch()
            except TimeoutError:
                if waiting:
                    self._send(self.node.on_timeout())
                continue
            except InboxClosed:
                return
            if self.pause_for:
                await self._paused()
                continue
            for item in items:
                if self.stopping:
                    return
                self._send(self._handle(item))

    async def _loop_on_clock(self) -> None:
        while not self.stopping:
            busy = self.node.phase is not Phase.IDLE
            wait = max(self.phase_end - time.monotonic(), 0.0) if busy else _IDLE_POLL
            try:
                async with asyncio.timeout(wait):
                    items = await self.inbox.get_batch()
            except TimeoutError:
                items = []
            except InboxClosed:
                return
            if self.pause_for:
                await self._paused()
                continue
            # a process that fell behind sheds load: of the ticks waiting, only the newest
            # runs; the older ones give the node their readings and nothing else
            last_tick = max(
                (k for k, item in enumerate(items) if item.key.rsplit("/", 2)[-2] == "tick"),
                default=-1,
            )
            for k, item in enumerate(items):
                if self.stopping:
                    return
                self._send(self._handle(item, skip=k < last_tick))
            if self.node.phase is Phase.IDLE and self.waiting:
                self._take_late()
            now = time.monotonic()
            if self.node.phase is not Phase.IDLE and (now >= self.phase_end or self._all_heard()):
                if now > self.phase_end + self.phase_seconds / 2:
                    self.node.counts["phase-overrun"] += 1  # this process is too busy
                self._send(self._end_phase())
                self.phase_end += self.phase_seconds

    def _all_heard(self) -> bool:
        """Every neighbour the current phase expects has been heard (none expected: no)."""
        expected = self.node.expected()
        if not expected:
            return False
        heard = {
            s
            for bundle in self.waiting.get((self.node.tick, self.node.round), [])
            for s in bundle.senders.tolist()
        }
        return expected <= heard

    def _frames(self, slots: list[tuple[int, int]]) -> list[Message]:
        """The frames of these waiting slots, decoded and checked now (not when they came:
        a bundle that is shed is never decoded)."""
        frames: list[Message] = []
        for slot in slots:
            for bundle in self.waiting.pop(slot):
                frames += self._open(bundle)
        return frames

    def _end_phase(self) -> list[Message]:
        """Hand the node the current phase's frames and every late one."""
        now = (self.node.tick, self.node.round)
        for old in [k for k in self.waiting if k[0] < now[0] - 1]:
            self.node.counts["shed-bundles"] += len(self.waiting.pop(old))
        frames = self._frames(sorted(k for k in self.waiting if k <= now))
        return self.node.on_bundle(now[0], now[1], frames)

    def _take_late(self) -> None:
        """Between ticks: frames of ticks done go to the node at once (the streaming filter
        credits them), so what was sent in a mission's last rounds is not left in flight."""
        done = self.node.completed_tick
        for slot in sorted(k for k in self.waiting if k[0] <= done):
            self.node.on_bundle(*slot, self._frames([slot]))

    def _start_on_clock(self, tick: TickMsg) -> list[Message]:
        out: list[Message] = []
        while self.node.phase is not Phase.IDLE:  # a tick overtaken: end it with what came
            self.node.counts["overtaken-phases"] += 1
            out += self._end_phase()
        out += self.node.on_tick(tick)
        if self.node.tick == tick.tick and self.node.phase is not Phase.IDLE:
            self.phase_end = time.monotonic() + self.phase_seconds
        return out

    def _handle(self, item: Received, *, skip: bool = False) -> list[Message]:
        if item.key == _PAUSE:
            return []
        try:
            kind, ident = self.keys.sensor_of(item.key)
        except KeyError_ as err:
            self.rejects.reject("bad-key", str(err), item.key)
            return []
        if ident != self.id:
            self.rejects.reject("not-mine", f"key of sensor {ident}", item.key)
            return []
        return self._on_tick(item, skip) if kind == "tick" else self._on_bundle(item)

    def _on_tick(self, item: Received, skip: bool = False) -> list[Message]:
        tick = accept(item.payload, TickMsg, self.ctx, self.rejects, key=item.key)
        if tick is None:
            return []
        if tick.sensor != self.id:
            self.rejects.reject("impersonation", f"tick for sensor {tick.sensor}", item.key)
            return []
        if self.realtime:
            if skip:
                self.node.skip_tick(tick)
                return []
            return self._start_on_clock(tick)
        return self.node.on_tick(tick)

    def _on_bundle(self, item: Received) -> list[Message]:
        bundle = accept(item.payload, RxBundle, self.ctx, self.rejects, key=item.key)
        if bundle is None:
            return []
        if bundle.receiver != self.id:
            self.rejects.reject("impersonation", f"bundle for {bundle.receiver}", item.key)
            return []
        if self.realtime:
            self.waiting[(bundle.tick, bundle.round)].append(bundle)
            return []
        return self.node.on_bundle(bundle.tick, bundle.round, self._open(bundle))

    def _open(self, bundle: RxBundle) -> list[Message]:
        """The bundle's frames, each checked against the sender the radio names for it."""
        frames: list[Message] = []
        key = self.keys.rx(self.id)
        for sender, raw in bundle.split():
            frame = accept(
                raw, (Beacon, RoundFrame), self.ctx, self.rejects, key=key, sender=sender
            )
            if frame is not None:
                frames.append(frame)
        return frames

    def _send(self, messages: list[Message]) -> None:
        for msg in messages:
            (self.control if isinstance(msg, ControlMsg) else self.tx).put(encode(msg))

    async def _serve_queries(self) -> None:
        query: IncomingQuery
        async for query in self.queries:
            reply = self.node.map_reply()
            counts = {
                **reply.counts,
                **{f"rejected-{k}": v for k, v in self.rejects.counts.items()},
            }
            query.reply(encode(reply.model_copy(update={"counts": counts})))
