"""A lockstep swarm in one thread, with no transport: world, radio and nodes, sans-IO.

This is the pure-logic twin of the Zenoh emulator. Messages still travel as bytes in the wire
format: every tick, control and frame is encoded and checked where the emulator checks it, the
radio bundles the frames' bytes as it does over Zenoh, and every bundle is parsed and checked
by its receiver. Tests use it to prove the node logic equals the reference simulation; `tally`
sees every message's key kind and bytes, for the traffic benchmark.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from coopsense.agents.node import Frame, SensorNode
from coopsense.broker_sim.radio_model import RadioModel
from coopsense.broker_sim.world_model import WorldModel
from coopsense.protocol.checks import Context
from coopsense.protocol.codec import encode
from coopsense.protocol.frames import (
    Batch,
    Beacon,
    ControlMsg,
    Delivery,
    RoundFrame,
    TickMsg,
    WireMessage,
    batch,
    deliveries,
    read,
    read_frame,
)
from coopsense.protocol.scenario import Scenario

Tally = Callable[[str, bytes], None]


def _quiet(_kind: str, _data: bytes) -> None:
    """A tally that counts nothing."""


def run_lockstep_inprocess(
    scenario: Scenario,
    ticks: int,
    tally: Tally = _quiet,
    hosts: int = 1,
    between_ticks: Callable[[int, list[SensorNode]], None] | None = None,
) -> tuple[list[SensorNode], WorldModel, RadioModel]:
    """Run `ticks` ticks of the mission with the sensors in `hosts` hosts (as evenly as
    possible); returns the nodes, the world and the radio. `between_ticks(tick, nodes)` is
    called before each tick: it may replace a node (a sensor started again, say)."""
    world, radio = WorldModel(scenario), RadioModel(scenario)
    n = scenario.sensors.count
    ctx = Context(
        n, scenario.grid.n_cells, scenario.sensors.dims, len(scenario.consensus.user_filters)
    )
    nodes = [SensorNode(scenario, i) for i in range(n)]
    groups = [list(g) for g in np.array_split(np.arange(n), max(1, min(hosts, n))) if len(g)]
    for tick in range(ticks):
        if between_ticks is not None:
            between_ticks(tick, nodes)
        tick_msgs, state, readings = world.begin_tick()
        tally("world/state", encode(state))
        tally("fusion/readings", encode(readings))
        radio.on_state(state)
        by_sensor = {m.sensor: m.encode() for m in tick_msgs}
        outbox: list[WireMessage] = []
        for ids in groups:
            raw = batch([(i, by_sensor[i]) for i in ids if i in by_sensor])
            tally("world/tick", raw)
            for sensor, data in read(raw, (Batch,), ctx).messages():
                outbox += nodes[sensor].on_tick(read(data, (TickMsg,), ctx))
        for round_ in range(scenario.consensus.iterations + 1):
            for ids in groups:
                mine = [m for m in outbox if m.ident in ids]
                _send(mine, ControlMsg, "world/control", tally, ctx, world=world)
                _send(mine, (Beacon, RoundFrame), "radio/tx", tally, ctx, radio=radio)
            assert radio.complete(tick, round_)
            to = radio.deliver(tick, round_).to
            outbox = []
            for ids in groups:
                for raw in deliveries(tick, round_, {r: to[r] for r in ids if r in to}):
                    tally("radio/rx", raw)
                    for receiver, got in read(raw, (Delivery,), ctx).bundles():
                        taken: list[Frame] = [read_frame(f, ctx) for _, f in got]
                        outbox += nodes[receiver].on_bundle(tick, round_, taken)
        assert not outbox
        assert world.ready()
        world.end_tick()
    return nodes, world, radio


def _send(
    out: list[WireMessage],
    kinds: type[WireMessage] | tuple[type[WireMessage], ...],
    key: str,
    tally: Tally,
    ctx: Context,
    *,
    world: WorldModel | None = None,
    radio: RadioModel | None = None,
) -> None:
    """One host's messages of these kinds, in one Batch, taken by the world or the radio as
    their shells take them."""
    mine = [m for m in out if isinstance(m, kinds)]
    if not mine:
        return
    raw = batch([(m.ident, m.encode()) for m in mine])
    tally(key, raw)
    for sender, data in read(raw, (Batch,), ctx).messages():
        if world is not None:
            world.on_control(read(data, (ControlMsg,), ctx))
        elif radio is not None:
            frame = read_frame(data, ctx)
            radio.on_frame(sender, frame.tick, frame.round, bytes(data))
