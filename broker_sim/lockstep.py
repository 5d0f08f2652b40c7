"""A lockstep swarm in one thread, with no transport: world, radio and nodes, sans-IO.

This is the pure-logic twin of the Zenoh emulator. Messages still travel as bytes in the wire
format: every tick, control and frame is encoded and checked where the emulator checks it, the
radio bundles the frames' bytes as it does over Zenoh, and every bundle is parsed and checked
by its receiver. Tests use it to prove the node logic equals the reference simulation; `tally`
sees every message's key kind and bytes, for the traffic benchmark.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.nodes import Said, SensorNodes
from coopsense.broker_sim.radio_model import RadioModel
from coopsense.broker_sim.world_model import WorldModel
from coopsense.protocol.checks import Context
from coopsense.protocol.codec import encode
from coopsense.protocol.frame_batch import batch_bytes, write_frames
from coopsense.protocol.frames import (
    Batch,
    ControlMsg,
    Delivery,
    TickMsg,
    batch,
    deliveries,
    read,
)
from coopsense.protocol.inbound import RejectLog, frames_heard, frames_sent
from coopsense.protocol.messages import Fault
from coopsense.protocol.scenario import Scenario

Tally = Callable[[str, bytes], None]
Part = tuple[NDArray[np.int64], bytes, NDArray[np.int64]]  # (senders, messages, sizes)


def _quiet(_kind: str, _data: bytes) -> None:
    """A tally that counts nothing."""


def run_lockstep_inprocess(
    scenario: Scenario,
    ticks: int,
    tally: Tally = _quiet,
    hosts: int = 1,
    between_ticks: Callable[[int, list[SensorNodes]], None] | None = None,
    *,
    one_by_one: bool = False,
    faults: Sequence[Fault] = (),
) -> tuple[list[SensorNodes], WorldModel, RadioModel]:
    """Run `ticks` ticks of the mission with the sensors in `hosts` hosts (as evenly as
    possible); returns the hosts' sensors, the world and the radio. `between_ticks(tick,
    hosts)` is called before each tick: it may restart a sensor, say. `one_by_one`: each
    receiver's bundle is given its host in a call of its own, the highest id first (as when
    a round is delivered again to one sensor alone), not the host's all at once. `faults`:
    kills and restarts, each at its `at_tick`, done as the parts of a lockstep mission do them
    (`_at_tick`)."""
    world, radio = WorldModel(scenario), RadioModel(scenario)
    n = scenario.sensors.count
    ctx = Context(
        n, scenario.grid.n_cells, scenario.sensors.dims, len(scenario.consensus.user_filters)
    )
    groups = [g.tolist() for g in np.array_split(np.arange(n), max(1, min(hosts, n))) if len(g)]
    swarm = [SensorNodes(scenario, ids) for ids in groups]
    log = RejectLog("twin")
    saved: dict[int, bytes] = {}
    for tick in range(ticks):
        _at_tick([f for f in faults if f.at_tick == tick], world, swarm, saved)
        if between_ticks is not None:
            between_ticks(tick, swarm)
        tick_msgs, state, readings = world.begin_tick()
        tally("world/state", encode(state))
        tally("fusion/readings", encode(readings))
        radio.on_state(state)
        by_sensor = {m.sensor: m.encode() for m in tick_msgs}
        said = []
        for ids, nodes in zip(groups, swarm, strict=True):
            raw = batch([(i, by_sensor[i]) for i in ids if i in by_sensor])
            tally("world/tick", raw)
            msgs = [read(data, (TickMsg,), ctx) for _, data in read(raw, (Batch,), ctx).messages()]
            said.append(nodes.on_ticks(msgs))
        for round_ in range(scenario.consensus.iterations + 1):
            for out in said:
                frames, controls = written(out)
                if controls:
                    raw = batch_bytes(controls)
                    tally("world/control", raw)
                    for _, data in read(raw, (Batch,), ctx).messages():
                        world.on_control(read(data, (ControlMsg,), ctx))
                if frames:
                    raw = batch_bytes(frames)
                    tally("radio/tx", raw)
                    mine = set(np.concatenate([ids for ids, _, _ in frames]).tolist())
                    sent = frames_sent(read(raw, (Batch,), ctx), mine, ctx, log, "radio/tx")
                    for (t, r), taken in sent.items():
                        for sender, frame in taken:
                            radio.on_frame(sender, t, r, frame)
            assert radio.complete(tick, round_)
            to = radio.deliver(tick, round_).to
            said = []
            for ids, nodes in zip(groups, swarm, strict=True):
                host_said = Said()
                for raw in deliveries(tick, round_, {r: to[r] for r in ids if r in to}):
                    tally("radio/rx", raw)
                    host_said += _heard(nodes, read(raw, (Delivery,), ctx), ctx, log, one_by_one)
                said.append(host_said)
        assert not any(out.tables for out in said)
        assert world.ready()
        world.end_tick()
    return swarm, world, radio


def _at_tick(
    faults: list[Fault], world: WorldModel, swarm: list[SensorNodes], saved: dict[int, bytes]
) -> None:
    """Kills and restarts as their tick opens, as the parts do them (DESIGN.md §7.1): every
    host hears a kill (its sensors undo the killed as they begin the tick); the killed one's
    host writes its last checkpoint and drops it, the world takes it out. A restart: its host
    starts it as a newer incarnation from that checkpoint, its token comes, the world takes it
    back."""
    if not faults:
        return
    for fault, j in [(f, j) for f in faults for j in f.sensors]:
        owner = next(nodes for nodes in swarm if j in nodes.ids)
        if fault.kind == "kill":
            for nodes in swarm:
                nodes.killed(j, fault.at_tick)
            taken = owner[j].checkpointed
            if taken is not None:
                saved[j] = taken[1]
            owner.kill(j)
            world.take(fault)
        elif fault.kind == "restart":
            owner.set_incarnation(j, owner[j].incarnation + 1)
            if j in saved:
                owner.restore(j, saved[j])
            world.on_token(f"sensor/{j}", alive=True, wall=0.0)
    world.apply_due(0.0)
    world.rejoin(0.0)


def _heard(
    nodes: SensorNodes, got: Delivery, ctx: Context, log: RejectLog, one_by_one: bool
) -> Said:
    """A host's sensors take a delivery: at once, or each receiver's bundle on its own."""
    heard = frames_heard(got, ctx, lambda _: log, "radio/rx")
    if not one_by_one:
        return nodes.on_bundles((r, got.tick, got.round, fs) for r, fs in heard)
    said = Said()
    for r, fs in sorted(heard, key=lambda rf: -rf[0]):
        said += nodes.on_bundles([(r, got.tick, got.round, fs)])
    return said


def written(said: Said) -> tuple[list[Part], list[Part]]:
    """What sensors said, in the wire format: (frames, controls), as `batch_bytes` parts."""
    frames: list[Part] = []
    controls: list[Part] = []
    for table in said.tables:
        if len(table):
            data, sizes = write_frames(table)
            part = (table.sender, data, sizes)
            (controls if table.layout.kind == ControlMsg.LAYOUT.kind else frames).append(part)
    return frames, controls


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


WARM_UP_SENSORS = 3
WARM_UP_TICKS = 3


def warm_up(scenario: Scenario) -> None:
    """A few ticks of a small copy of `scenario` (its grid, filters and radio; 3 sensors),
    in process and lockstep, thrown away. Real time calls it before a part goes live: the
    first call of each compiled loop loads it from its cache, and other first calls cost
    too, about 0.1 s in all, which in the mission's first tick overran every phase (15 ms
    each at 10 ticks/s) and made its frames late. The copy shares no state with the mission."""
    data = scenario.model_dump()
    data["sensors"]["count"] = min(WARM_UP_SENSORS, scenario.sensors.count)
    data["ticks"] = WARM_UP_TICKS
    data["consensus"]["quiet_ticks"] = 0
    data["emulator"]["timing"] = "lockstep"
    run_lockstep_inprocess(Scenario.model_validate(data), WARM_UP_TICKS, hosts=2)
