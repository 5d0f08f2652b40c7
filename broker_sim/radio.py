"""The radio's shell: hosts' frames in on radio/tx/<host>, deliveries out on radio/rx/<host>.

Frames come in per host (a `Batch` of its sensors' frames); each frame is checked in full
(`protocol.frames`) before it takes its sender's slot, and one whose sender is not a sensor of
the host it came from is dropped as impersonation. What is delivered goes out per host too: a
`Delivery` holds the frames a host's sensors hear, each once, and which of its sensors hears
which; the bytes are the ones checked, never decoded into objects or encoded again. The radio
learns the hosts from their liveliness tokens (alive/host/<host>), and the sensors gone from
theirs.

Lockstep: a (tick, round) is delivered as soon as every sensor alive at that tick has sent its
frame, or `round_timeout` after its first frame if someone never does (counted as
"late-round"). Every live receiver gets its share, empty or not, so no one waits for a round
that will not come.

Real time: each frame is routed as it comes and reaches each receiver after its own delay
(`RadioModel.route`); the frames due together for one host and (tick, round) travel as one
Delivery. Nothing waits for anyone; a frame that comes before the world's state of its tick is
held until that state comes (or its tick leaves the window).
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from coopsense.broker_sim.radio_model import Delivery as Decided
from coopsense.broker_sim.radio_model import RadioModel, Routed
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
from coopsense.protocol.fault_schedule import FaultSchedule, when
from coopsense.protocol.frame_batch import delivery_bytes
from coopsense.protocol.frames import DELIVERY_BUDGET, Batch, deliveries
from coopsense.protocol.inbound import RejectLog, accept, frames_sent
from coopsense.protocol.keys import KeyError_, Keys, ids_of
from coopsense.protocol.lifecycle import Departures, Link, acknowledge, presence
from coopsense.protocol.messages import Fault, FaultAck, RadioStats, WorldState
from coopsense.protocol.scenario import Scenario

_POLL = 0.05
_NETWORK_FAULTS = ("loss", "latency", "partition", "heal")  # the radio's to apply
# (at, order, tick, round, what goes out then, the frames by sender)
Due = tuple[float, int, int, int, "Routed", dict[int, bytes]]
IntArray = NDArray[np.int64]


class RadioActor:
    def __init__(self, bus: Bus, scenario: Scenario, swarm: str) -> None:
        self.bus, self.scenario = bus, scenario
        self.keys = Keys(swarm)
        self.model = RadioModel(scenario)
        self.n = scenario.sensors.count
        users = len(scenario.consensus.user_filters)
        self.ctx = Context(self.n, scenario.grid.n_cells, scenario.sensors.dims, users)
        self.rejects = RejectLog("radio")
        self.inbox = bus.subscribe(self.keys.tx("*"))
        bus.subscribe(self.keys.world_state, into=self.inbox)
        bus.subscribe(self.keys.fault, into=self.inbox)
        self.stats_queries = bus.queryable(self.keys.radio_stats)
        self.alive = bus.watch_liveliness(self.keys.alive("*", "*"))
        self.hosts: dict[str, list[int]] = {}  # live hosts, by name
        self.rx_pubs: dict[str, Publisher] = {}
        self._owners_key: list[tuple[str, int]] = []
        self._owners_of: tuple[list[str], IntArray] = ([], np.zeros(0, dtype=np.int64))
        self.first_seen: dict[tuple[int, int], float] = {}
        self.round_timeout = scenario.emulator.round_timeout
        self.realtime = scenario.emulator.timing == "realtime"
        # real time: deliveries waiting out their delay, and frames whose tick's state has not
        # come yet (sender, tick, round, frame)
        self.due: list[Due] = []
        self.order = itertools.count()
        self.held: list[tuple[int, int, dict[int, bytes]]] = []
        self.faults = FaultSchedule()  # network faults heard, not due yet
        self.ended_at: int | None = None  # the tick of the world's final state, once it came
        self.link = Link()  # this session's link to the router
        self.departures = Departures()  # tokens gone, not yet taken for their parts' going
        # told each delivery decision (tick, round, receiver -> its (sender, frame)s): a
        # recorder of the same process (`cli.mission.recording`); None: nobody
        self.decided: (
            Callable[[int, int, Mapping[int, Sequence[tuple[int, bytes]]]], None] | None
        ) = None
        # told each sample it takes in (key, payload), as it came: the same recorder, which
        # then needs no subscription of its own to the frames (a second copy of each)
        self.heard: Callable[[str, bytes], None] | None = None

    async def run(self) -> None:
        async with presence(self.bus, self.keys.alive("radio", 0), self._serve_stats()):
            while True:
                wait = _POLL
                if self.due:
                    wait = min(wait, max(self.due[0][0] - time.monotonic(), 0.0))
                try:
                    async with asyncio.timeout(wait):  # no task per batch, unlike wait_for
                        items = await self.inbox.get_batch()
                except TimeoutError:
                    items = []
                except InboxClosed:
                    return
                self._on_liveliness(self.alive.get_nowait_all())
                for item in items:
                    if self.heard is not None:
                        self.heard(item.key, item.payload)
                    self._on_item(item)
                if self.realtime:
                    self._send_due()
                else:
                    self._deliver_ready()

    def stop(self) -> None:
        self.inbox.close()
        self.stats_queries.close()
        self.alive.close()

    def _on_liveliness(self, events: list[LivelinessEvent]) -> None:
        """Hosts come and go; a sensor whose token went (crashed, paused) is not waited for in
        lockstep. A token that went is taken for its part's going only once `Link.settled`
        says so: with the router lost, every token goes, and comes back with it."""
        now = time.monotonic()
        self.link.observe(self.bus.routers(), now)
        prefix = self.keys.alive("", "").rstrip("/") + "/"
        for who, alive in self.departures.changes(events, prefix, self.link, now):
            self._on_token(who, alive=alive)

    def _on_token(self, who: str, *, alive: bool) -> None:
        role, _, ident = who.partition("/")
        if role == "sensor" and ident.isdigit():
            self.model.on_presence(int(ident), alive=alive)
        elif role == "host":
            try:
                ids = ids_of(ident)
            except KeyError_:
                return
            if alive:
                self.hosts[ident] = ids
                self._rx_pub(ident)  # declared now, not at the first round's delivery
            else:
                self.hosts.pop(ident, None)

    def _on_item(self, item: Received) -> None:
        if item.key == self.keys.fault:
            fault = accept(item.payload, Fault, self.ctx, self.rejects, key=item.key)
            if fault is not None and fault.kind in _NETWORK_FAULTS:
                acknowledge(self.bus, self.keys, self._take(fault))
                self._apply_due()
            return
        if item.key == self.keys.world_state:
            state = accept(item.payload, WorldState, self.ctx, self.rejects, key=item.key)
            if state is not None:
                if state.final:
                    self.ended_at = state.tick
                self.model.on_state(state)
                self._apply_due()
                if self.realtime:
                    held, self.held = self.held, []
                    for tick, round_, sent in held:
                        self._route(tick, round_, sent)
            return
        try:
            _, _, ids = self.keys.host_of(item.key)  # radio/tx/* only: kind is tx
        except KeyError_ as err:
            self.rejects.reject("bad-key", str(err), item.key)
            return
        frames = accept(item.payload, Batch, self.ctx, self.rejects, key=item.key)
        if frames is not None:
            self._on_frames(frames, set(ids), item.key)

    def _on_frames(self, frames: Batch, mine: set[int], key: str) -> None:
        """A host's frames, read and checked at once (`inbound.frames_sent`): each takes its
        slot (lockstep) or is routed with the others of its (tick, round) (real time)."""
        taken = frames_sent(frames, mine, self.ctx, self.rejects, key)
        for (tick, round_), sent in taken.items():
            if self.realtime:
                self._route(tick, round_, dict(sent))
                continue
            for sender, raw in sent:
                again = self.model.on_frame(sender, tick, round_, raw)
                if again is not None:
                    # its sender sent it again: it never heard the round, which went nowhere
                    # (a router away): it gets its share again
                    self._publish(again.tick, again.round, again.only(sender))
                else:
                    self.first_seen.setdefault((tick, round_), time.monotonic())

    def _take(self, fault: Fault) -> FaultAck:
        """A network fault heard: pending until its tick, or refused after the mission."""
        if self.ended_at is not None:
            said = f"the mission ended at tick {self.ended_at}"
            return FaultAck.of(fault, "radio", said, taken=False)
        self.faults.add(fault)
        said = f"applies it {when(fault, max(self.model.positions, default=0))}"
        if fault.kind == "latency" and not self.realtime:
            said += " (lockstep delivers each round whole: a latency changes nothing)"
        return FaultAck.of(fault, "radio", said)

    def _apply_due(self) -> None:
        """Apply the faults whose tick has come (the world's latest state says where we are)."""
        for fault in self.faults.due(max(self.model.positions, default=-1)):
            self.model.apply(fault)

    def _route(self, tick: int, round_: int, sent: dict[int, bytes]) -> None:
        """Real time: these senders' frames of (tick, round) go out after their delays (held
        until the world's state of their tick has come)."""
        senders = sorted(sent)
        sizes = np.array([len(sent[s]) for s in senders], dtype=np.int64)
        routed = self.model.route(tick, round_, np.array(senders, dtype=np.int64), sizes)
        if routed is None:
            self.held.append((tick, round_, sent))
            return
        if not len(routed.dst):
            return
        now = time.monotonic()
        if not routed.delay.any() or (routed.delay == routed.delay[0]).all():
            entry = (now + float(routed.delay[0]), next(self.order), tick, round_, routed, sent)
            heapq.heappush(self.due, entry)
            return
        for k in range(len(routed.dst)):
            one = Routed(routed.src[k : k + 1], routed.dst[k : k + 1], routed.delay[k : k + 1])
            heapq.heappush(
                self.due, (now + float(one.delay[0]), next(self.order), tick, round_, one, sent)
            )

    def _send_due(self) -> None:
        """Real time: what is due goes out, one Delivery per host and (tick, round)."""
        now = time.monotonic()
        ready: defaultdict[tuple[int, int], list[tuple[Routed, dict[int, bytes]]]] = defaultdict(
            list
        )
        while self.due and self.due[0][0] <= now:
            _, _, tick, round_, routed, sent = heapq.heappop(self.due)
            ready[(tick, round_)].append((routed, sent))
        for (tick, round_), parts in ready.items():
            src = np.concatenate([r.src for r, _ in parts])
            dst = np.concatenate([r.dst for r, _ in parts])
            order = np.lexsort((src, dst))
            frames: dict[int, bytes] = {}
            for _, sent in parts:
                frames |= sent
            dst, src = dst[order], src[order]
            decided = Decided(tick, round_, np.unique(dst), frames, dst, src)
            self._publish(tick, round_, decided)

    def _deliver_ready(self) -> None:
        now = time.monotonic()
        # the round timeout counts from the link's coming back too: what the others sent
        # while the router was away is sent again, and is waited for
        since = self.link.since
        for slot in sorted(self.model.frames):
            tick, round_ = slot
            if tick not in self.model.positions:
                continue
            first = max(self.first_seen.get(slot, now), now if since is None else since)
            late = now - first > self.round_timeout
            if not (self.model.complete(tick, round_) or late):
                continue
            if late and not self.model.complete(tick, round_):
                self.model.counts["late-round"] += 1
            self.first_seen.pop(slot, None)
            self._publish(tick, round_, self.model.deliver(tick, round_))

    def _publish(self, tick: int, round_: int, decided: Decided) -> None:
        """One Delivery per live host with a receiver in `decided`: its receivers, and the
        frames they heard, each once."""
        if self.decided is not None:
            self.decided(tick, round_, decided.to)
        names, owner = self._owners()
        to_host, dst_host = owner[decided.receivers], owner[decided.dst]
        for h, name in enumerate(names):
            receivers = decided.receivers[to_host == h]
            if not len(receivers):
                continue
            mine = dst_host == h
            dst, src = decided.dst[mine], decided.src[mine]
            pub = self._rx_pub(name)
            heard = np.unique(src)
            if sum(len(decided.frames[s]) for s in heard.tolist()) <= DELIVERY_BUDGET:
                pub.put(delivery_bytes(tick, round_, receivers, dst, src, decided.frames))
                continue
            to: dict[int, list[tuple[int, bytes]]] = {int(r): [] for r in receivers.tolist()}
            for d, s_ in zip(dst.tolist(), src.tolist(), strict=True):
                to[d].append((s_, decided.frames[s_]))
            for raw in deliveries(tick, round_, to):  # too big for one: several
                pub.put(raw)

    def _rx_pub(self, name: str) -> Publisher:
        pub = self.rx_pubs.get(name)
        if pub is None:
            pub = self.rx_pubs[name] = self.bus.publisher(self.keys.rx(name), block=True)
        return pub

    def _owners(self) -> tuple[list[str], IntArray]:
        """The live hosts' names, and by sensor the index of the host that runs it (-1: none),
        worked out again only when the hosts change. (Two live hosts never claim one sensor:
        `protocol.claims` lets the older claim stand.)"""
        key = [(name, len(ids)) for name, ids in self.hosts.items()]
        if key != self._owners_key:
            owner = np.full(self.scenario.sensors.count, -1, dtype=np.int64)
            n = len(owner)
            for h, ids in enumerate(self.hosts.values()):
                owner[[i for i in ids if 0 <= i < n]] = h
            self._owners_key, self._owners_of = key, (list(self.hosts), owner)
        return self._owners_of

    def stats(self) -> RadioStats:
        model = self.model
        return RadioStats(
            sent=model.sent.astype("<i8"),
            sent_bytes=model.sent_bytes.astype("<i8"),
            delivered=model.delivered.astype("<i8"),
            dropped=model.dropped.astype("<i8"),
            channel=model.channel.astype("<i8"),
            rejected=dict(self.rejects.counts + self.model.counts),
            published_bytes=sum(pub.bytes for pub in self.rx_pubs.values()),
        )

    async def _serve_stats(self) -> None:
        query: IncomingQuery
        async for query in self.stats_queries:
            query.reply(encode(self.stats()))
