"""A lockstep swarm in one thread, with no transport: world, radio and nodes, sans-IO.

Frames still go through the codec, as on the wire. This is the pure-logic twin of the Zenoh
emulator; tests use it to prove the node logic equals the reference simulation.
"""

from __future__ import annotations

from agents.node import SensorNode
from broker_sim.radio_model import RadioModel
from broker_sim.world_model import WorldModel
from protocol.codec import decode, encode
from protocol.messages import Beacon, ControlMsg, Message, RoundFrame
from protocol.scenario import Scenario


def run_lockstep_inprocess(
    scenario: Scenario, ticks: int
) -> tuple[list[SensorNode], WorldModel, RadioModel]:
    world, radio = WorldModel(scenario), RadioModel(scenario)
    nodes = [SensorNode(scenario, i) for i in range(scenario.sensors.count)]
    for tick in range(ticks):
        tick_msgs, state, _ = world.begin_tick()
        radio.on_state(state)
        outbox: list[Message] = []
        for m in tick_msgs:
            outbox += nodes[m.sensor].on_tick(m)
        for round_ in range(scenario.consensus.iterations + 1):
            for out in outbox:
                if isinstance(out, ControlMsg):
                    world.on_control(decode(encode(out), ControlMsg))
                elif isinstance(out, (Beacon, RoundFrame)):
                    radio.on_frame(out.sender, out.tick, round_, encode(out))
            assert radio.complete(tick, round_)
            delivery = radio.deliver(tick, round_)
            outbox = []
            for receiver, frames in sorted(delivery.to.items()):
                decoded: list[Message] = [decode(raw, (Beacon, RoundFrame)) for _, raw in frames]
                outbox += nodes[receiver].on_bundle(tick, round_, decoded)
        assert not outbox
        assert world.ready()
        world.end_tick()
    return nodes, world, radio
