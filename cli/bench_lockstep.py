"""Benchmark of the lockstep emulator over real Zenoh against the reference, in one run.

Runs the same scenario (the paper's, for `ticks` ticks) in the reference simulation and over
Zenoh (embedded router, world/radio/fusion in one worker, sensors over `procs` workers) and
reports both rates and their ratio. Frames and bytes per tick come from the sans-IO twin of the
emulator on the same scenario, which sends exactly the emulator's messages through the same
codec (counting them on the wire would load the machine being measured).
"""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from typing import Any

from agents.node import SensorNode
from broker_sim.radio_model import RadioModel, bundle
from broker_sim.reference import run_reference
from broker_sim.world_model import WorldModel
from cli.orchestrate import run_emulated
from protocol.codec import decode, encode
from protocol.messages import Beacon, ControlMsg, Message, RoundFrame
from protocol.scenario import Scenario


def traffic_per_tick(scenario: Scenario, ticks: int) -> dict[str, float]:
    """Messages and bytes per tick by kind, from a sans-IO lockstep run."""
    world, radio = WorldModel(scenario), RadioModel(scenario)
    nodes = [SensorNode(scenario, i) for i in range(scenario.sensors.count)]
    count: Counter[str] = Counter()
    size: Counter[str] = Counter()

    def tally(kind: str, data: bytes) -> bytes:
        count[kind] += 1
        size[kind] += len(data)
        return data

    for tick in range(ticks):
        tick_msgs, state, readings = world.begin_tick()
        tally("world/state", encode(state))
        tally("fusion/readings", encode(readings))
        radio.on_state(state)
        out: list[Message] = []
        for m in tick_msgs:
            tally("world/tick", encode(m))
            out += nodes[m.sensor].on_tick(m)
        for round_ in range(scenario.consensus.iterations + 1):
            for msg in out:
                if isinstance(msg, ControlMsg):
                    world.on_control(decode(tally("world/control", encode(msg)), ControlMsg))
                elif isinstance(msg, (Beacon, RoundFrame)):
                    radio.on_frame(msg.sender, msg.tick, round_, tally("radio/tx", encode(msg)))
            out = []
            for receiver, frames in sorted(radio.deliver(tick, round_).to.items()):
                tally("radio/rx", encode(bundle(receiver, tick, round_, frames)))
                got: list[Message] = [decode(raw, (Beacon, RoundFrame)) for _, raw in frames]
                out += nodes[receiver].on_bundle(tick, round_, got)
        world.end_tick()
    row: dict[str, float] = {}
    for kind in sorted(count):
        row[f"{kind} msgs"] = count[kind] / ticks
        row[f"{kind} bytes"] = size[kind] / ticks
    row["all msgs"] = sum(count.values()) / ticks
    row["all bytes"] = sum(size.values()) / ticks
    return row


def bench_lockstep(ticks: int = 200, procs: int = 2) -> dict[str, Any]:
    scenario = Scenario(ticks=ticks)
    start = time.perf_counter()
    run_reference(scenario, metrics_every=0)
    reference_tps = ticks / (time.perf_counter() - start)
    result = asyncio.run(run_emulated(scenario, procs=procs, swarm="bench"))
    return {
        "sensors": scenario.sensors.count,
        "ticks": ticks,
        "sensor_processes": procs,
        "emulator_ticks_per_s": result.ticks_per_second,
        "reference_ticks_per_s": reference_tps,
        "emulator_over_reference": result.ticks_per_second / reference_tps,
        "target_ticks_per_s": 20.0,
        "traffic_per_tick": traffic_per_tick(scenario, min(ticks, 50)),
    }
