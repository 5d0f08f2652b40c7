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
from numpy.typing import NDArray

from coopsense.agents.nodes import Frame, SensorNodes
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
    between_ticks: Callable[[int, list[SensorNodes]], None] | None = None,
) -> tuple[list[SensorNodes], WorldModel, RadioModel]:
    """Run `ticks` ticks of the mission with the sensors in `hosts` hosts (as evenly as
    possible); returns the hosts' sensors, the world and the radio. `between_ticks(tick,
    hosts)` is called before each tick: it may restart a sensor, say."""
    world, radio = WorldModel(scenario), RadioModel(scenario)
    n = scenario.sensors.count
    ctx = Context(
        n, scenario.grid.n_cells, scenario.sensors.dims, len(scenario.consensus.user_filters)
    )
    groups = [g.tolist() for g in np.array_split(np.arange(n), max(1, min(hosts, n))) if len(g)]
    swarm = [SensorNodes(scenario, ids) for ids in groups]
    for tick in range(ticks):
        if between_ticks is not None:
            between_ticks(tick, swarm)
        tick_msgs, state, readings = world.begin_tick()
        tally("world/state", encode(state))
        tally("fusion/readings", encode(readings))
        radio.on_state(state)
        by_sensor = {m.sensor: m.encode() for m in tick_msgs}
        outbox: list[tuple[int, WireMessage]] = []
        for ids, nodes in zip(groups, swarm, strict=True):
            raw = batch([(i, by_sensor[i]) for i in ids if i in by_sensor])
            tally("world/tick", raw)
            msgs = [read(data, (TickMsg,), ctx) for _, data in read(raw, (Batch,), ctx).messages()]
            outbox += [(i, m) for i, said in nodes.on_ticks(msgs) for m in said]
        for round_ in range(scenario.consensus.iterations + 1):
            for ids in groups:
                mine = [m for i, m in outbox if i in ids]
                _send(mine, ControlMsg, "world/control", tally, ctx, world=world)
                _send(mine, (Beacon, RoundFrame), "radio/tx", tally, ctx, radio=radio)
            assert radio.complete(tick, round_)
            to = radio.deliver(tick, round_).to
            outbox = []
            for ids, nodes in zip(groups, swarm, strict=True):
                for raw in deliveries(tick, round_, {r: to[r] for r in ids if r in to}):
                    tally("radio/rx", raw)
                    bundles = [
                        (receiver, tick, round_, [read_frame(f, ctx) for _, f in got])
                        for receiver, got in read(raw, (Delivery,), ctx).bundles()
                    ]
                    taken: list[tuple[int, list[Frame]]] = [(r, fs) for r, _, _, fs in bundles]
                    said = nodes.on_bundles((r, tick, round_, fs) for r, fs in taken)
                    outbox += [(i, m) for i, s in said for m in s]
        assert not outbox
        assert world.ready()
        world.end_tick()
    return swarm, world, radio


def swarm_maps(
    swarm: list[SensorNodes], n: int
) -> dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Every map of every sensor of `swarm`'s hosts: map -> ((n, C) estimates, confidences)."""
    every = {i: nodes.maps(i) for nodes in swarm for i in nodes.ids}
    names = swarm[0].map_names
    return {
        v: (
            np.vstack([every[i][v][0] for i in range(n)]),
            np.vstack([every[i][v][1] for i in range(n)]),
        )
        for v in names
    }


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
