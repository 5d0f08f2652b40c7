"""The built-in streaming filter written against the filter interface equals the built-in one
to the last bit: in the reference (vectorised over links against per-sensor Python) and in the
emulator's nodes, under loss (one maths, `StreamRows`, fed through two ways: these tests check
the interface's plumbing; the maths itself answers to tests/agents/oracle.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

import coopsense
from coopsense.agents import interface_stream
from coopsense.agents.filter_loader import load_filter
from coopsense.agents.interface_stream import StreamFilter
from coopsense.agents.nodes import SensorNodes
from coopsense.broker_sim.lockstep import run_lockstep_inprocess
from tests.agents import interface_support

FILE = Path(interface_stream.__file__).resolve()
AS_USER = {"StreamFilter": "stream"}


def scenario(ticks: int, loss: float, seed: int = 3) -> coopsense.Scenario:
    return interface_support.scenario(seed, ticks, loss, ["stream"], FILE, list(AS_USER))


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_the_interface_plumbing_in_the_reference_gives_it_the_built_ins_map(loss: float) -> None:
    interface_support.equal_in_the_reference(scenario(30, loss), AS_USER)


def test_the_interface_plumbing_in_the_nodes_gives_it_the_built_ins_map_under_loss() -> None:
    interface_support.equal_in_the_nodes(scenario(15, 0.3), AS_USER)


def test_our_entry_point_names_it_as_a_user_would() -> None:
    assert load_filter("stream_via_interface") is StreamFilter


def test_the_plumbing_of_a_checkpoint_gives_a_restarted_sensor_the_built_ins_map() -> None:
    # seed 4: a frame on a link with the old incarnation reaches the new one (start's case)
    sc = scenario(16, 0.3, seed=4)
    restarted = 3

    def restart(tick: int, swarm: list[SensorNodes]) -> None:
        if tick == 8:  # sensor 3 comes back from its checkpoint as a new incarnation
            host = next(h for h in swarm if restarted in h.ids)
            saved = host.checkpoint(restarted)
            host.kill(restarted)
            assert host.rejoin(restarted, tick, saved) == 7

    swarm, _, _ = run_lockstep_inprocess(sc, sc.ticks or 0, hosts=2, between_ticks=restart)
    host = next(h for h in swarm if restarted in h.ids)
    assert host[restarted].incarnation == 8
    stream = host.rows.stream
    assert stream is not None
    assert stream.restored[host[restarted].row, 1] > 0  # its own readings came back
    # its neighbours undid the old incarnation
    undone = [
        int(h.rows.stream.counts["undone"][h[i].row])
        for h in swarm
        for i in h.ids
        if h.rows.stream is not None and i != restarted
    ]
    assert sum(undone) > 0
    for nodes in swarm:
        for i in nodes.ids:
            interface_support.check_sensor(nodes, i, AS_USER)
