"""`coopsense view` (and `coopsense run --view`): a running swarm served live to Foxglove, over
the Foxglove SDK's WebSocket server.

It reads what `coopsense watch` reads and nothing else: the world's states as they are
published (world/state, which the world sends every tick whoever listens), and, every
`interval` seconds, the maps and counts that `watch` queries. Each Foxglove channel is fed only
while a client is subscribed to it (`Channel.has_sinks`), and a query is made only for the
channels that need it: a viewer with no client, or whose client subscribes to nothing, asks the
swarm nothing at all, and one that shows only the centralized map asks only the fusion centre.

The channels are a recording's (`broker_sim.foxglove_view`, whose `SwarmScene` makes the
messages for both; the server and its channels are `cli.mission.view_server`):
`foxglove/sensors`, `foxglove/links`, `foxglove/leader` at every world state;
`foxglove/maps/truth`, `foxglove/maps/centralized`, `foxglove/maps/shown` (the chosen sensor's
map) and `foxglove/counters` (watch's snapshot, `cli.mission.snapshot`) every interval; with
`every_sensor`, each sensor's maps on `foxglove/maps/<map>/sensor/<i>` too. The shown sensor and
map are chosen by `ViewOptions` and can be changed from Foxglove's Parameters panel (parameters
`agent` and `variant`).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from coopsense.broker_sim import foxglove_view as fv
from coopsense.broker_sim.foxglove_view import SwarmScene
from coopsense.cli.mission.processes import command_beside
from coopsense.cli.mission.snapshot import (
    Presence,
    Replies,
    ShownMap,
    build_snapshot,
    parse_map,
    pick_variant,
    query_swarm,
)
from coopsense.cli.mission.view_server import Channels, Choice, Served, ViewOptions
from coopsense.protocol.bus import Bus, InboxClosed, QueryError
from coopsense.protocol.checks import Context as SwarmContext
from coopsense.protocol.inbound import RejectLog, accept
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import MapReply, WorldState
from coopsense.protocol.scenario import Scenario


async def serve(
    bus: Bus,
    keys: Keys,
    scenario: Scenario,
    served: Served,
    options: ViewOptions,
    stop: asyncio.Event,
) -> None:
    """Serve the swarm on `served` until `stop` is set (or the task is cancelled)."""
    channels = served.show(keys, scenario, every=options.every_sensor)
    await LiveView(bus, keys, scenario, channels, served.choice, options).run(stop)


VIEW_NICE = 10  # a viewer's priority below the swarm's: on a busy machine the swarm goes first


async def viewer_beside(
    reach: str, swarm: str, host: str, port: int, log: Path, more: Sequence[str] = ()
) -> None:
    """`coopsense view` in a process of its own, attached to the router at `reach`, until
    cancelled (then stopped as Ctrl-C stops it), its output in `log` (`coopsense run --view`
    and `coopsense bench view`: the viewer runs as a user would run it from a second terminal,
    niced below the swarm, and nothing of it shares the mission's processes); `more` are more
    of its options."""
    args = ["view", "-e", reach, "--swarm", swarm, "--host", host, "--port", str(port), *more]
    await command_beside(args, log, "viewer")


async def _one_map(bus: Bus, selector: str, n_cells: int, timeout: float) -> MapReply | None:  # noqa: ASYNC109
    """The first reply on `selector` that is a map of `n_cells` cells (None: none in time)."""
    try:
        items = await bus.get(selector, timeout=timeout)
    except QueryError as err:
        items = err.replies
    for item in items:
        reply = parse_map(item.payload, n_cells)
        if not isinstance(reply, str):
            return reply
    return None


class LiveView:
    """Serves the swarm `keys` names, of `scenario`, read through `bus`, on `channels`."""

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        scenario: Scenario,
        channels: Channels,
        choice: Choice,
        options: ViewOptions,
    ) -> None:
        self.bus, self.keys, self.scenario = bus, keys, scenario
        self.channels, self.choice, self.options = channels, choice, options
        self.scene = SwarmScene(scenario)
        self.swarm_ctx = SwarmContext(
            scenario.sensors.count, scenario.grid.n_cells, scenario.sensors.dims
        )
        self.rejects = RejectLog("view")
        self.states = bus.subscribe(keys.world_state, maxlen=64)
        self.presence = Presence(bus, keys)
        self.queries = 0  # rounds of queries made

    async def run(self, stop: asyncio.Event) -> None:
        """Serve until `stop` is set."""
        tasks = [asyncio.create_task(self._follow()), asyncio.create_task(self._fetch(stop))]
        try:
            await stop.wait()
        finally:
            self.states.close()
            self.presence.close()
            for task in tasks:
                task.cancel()
            for task in tasks:
                with contextlib.suppress(asyncio.CancelledError):
                    await task

    async def _follow(self) -> None:
        """Each batch of world states: the newest one drawn (a viewer behind skips ahead)."""
        with contextlib.suppress(InboxClosed):
            while True:
                items = await self.states.get_batch()
                now = time.time_ns()
                got = [
                    accept(i.payload, WorldState, self.swarm_ctx, self.rejects, key=i.key)
                    for i in items
                ]
                state = next((s for s in reversed(got) if s is not None), None)
                if state is None:
                    continue
                if self.channels.wanted(fv.SENSORS):
                    self.channels.log(self.scene.sensors(state, now), now)
                if self.channels.wanted(fv.LINKS):
                    self.channels.log(self.scene.links(state, now), now)
                if self.channels.wanted(fv.LEADER):
                    self.channels.log(self.scene.leader(state.tick, now), now)

    async def _fetch(self, stop: asyncio.Event) -> None:
        """Every `interval` seconds, the maps and counts the subscribed channels need."""
        while not stop.is_set():
            await self.refresh()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), self.options.interval)

    async def refresh(self) -> None:
        """One round: query what the subscribed channels need (nothing if none is), and
        publish it."""
        ch, now = self.channels, time.time_ns()
        if ch.wanted(fv.TRUTH):
            ch.log(self.scene.truth(now), now)
        counters, sensors = ch.counters.has_sinks(), ch.any_sensor_wanted()
        shown, centre = ch.wanted(fv.SHOWN), ch.wanted(fv.CENTRALIZED)
        if not (counters or sensors or shown or centre):
            return
        self.queries += 1
        agent, timeout = self.choice.agent, self.options.timeout
        if counters or sensors:  # every sensor's maps: what `watch` asks, all at once
            replies = await query_swarm(self.bus, self.keys, self.scenario, timeout)
        else:
            n_cells = self.scenario.grid.n_cells
            selectors = [self.keys.agent_map(agent) if shown else None]
            selectors.append(self.keys.fusion_map if centre else None)
            mine, fusion = await asyncio.gather(
                *(_maybe_map(self.bus, s, n_cells, timeout) for s in selectors)
            )
            replies = Replies(maps={} if mine is None else {agent: mine}, fusion=fusion)
        now = time.time_ns()
        chosen = self._publish_maps(replies, agent, now)
        if counters:
            snap = build_snapshot(self.scenario, self.keys.swarm, replies, self.presence.update())
            ch.counters.log(_json(snap.to_json(chosen)), log_time=now)

    def _publish_maps(self, replies: Replies, agent: int, now: int) -> ShownMap | None:
        """The grids of what came back; which map of which sensor is shown."""
        ch = self.channels
        if replies.fusion is not None and ch.wanted(fv.CENTRALIZED):
            ch.log(self.scene.centralized(replies.fusion, now), now)
        if ch.any_sensor_wanted():
            for one in replies.maps.values():
                for shown in self.scene.sensor_maps(one, now):
                    ch.log(shown, now)
        reply = replies.maps.get(agent)
        variant = self._variant(reply.variants if reply is not None else ())
        if reply is None or variant is None:
            return ShownMap(agent, variant or "", None)
        if ch.wanted(fv.SHOWN):
            ch.log(self.scene.shown(reply, variant, now), now)
        return ShownMap(agent, variant, reply.tick)

    def _variant(self, available: Sequence[str]) -> str | None:
        asked = self.choice.variant
        if asked is not None and asked in available:
            return asked
        return pick_variant(self.scenario, available)


async def _maybe_map(
    bus: Bus,
    selector: str | None,
    n_cells: int,
    timeout: float,  # noqa: ASYNC109
) -> MapReply | None:
    return None if selector is None else await _one_map(bus, selector, n_cells, timeout)


def _json(doc: dict[str, Any]) -> bytes:
    return json.dumps(doc, allow_nan=False, separators=(",", ":")).encode()
