"""The built-in streaming filter written against the filter interface equals the built-in one
to the last bit: in the reference (vectorised over links against per-sensor Python) and in the
emulator's nodes, under loss. Plumbing tests: it runs the built-in's own running sums, so what
is tested is that the interface feeds them the same inputs in the same order, checkpoints
included (tests/agents/interface_support.py); the math is tested in test_streaming.py."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import coopsense
from coopsense.agents import interface_stream
from coopsense.agents.filter_loader import load_filter
from coopsense.agents.interface_stream import StreamFilter
from coopsense.agents.node import SensorNode
from coopsense.broker_sim.lockstep import run_lockstep_inprocess
from tests.agents import interface_support

FILE = Path(interface_stream.__file__).resolve()
AS_USER = {"StreamFilter": "stream"}


def scenario(ticks: int, loss: float, seed: int = 3) -> coopsense.Scenario:
    return interface_support.scenario(seed, ticks, loss, ["stream"], FILE, list(AS_USER))


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_the_interface_plumbing_in_the_reference_gives_it_the_built_ins_map(loss: float) -> None:
    interface_support.equal_in_the_reference(scenario(60, loss), AS_USER)


def test_the_interface_plumbing_in_the_nodes_gives_it_the_built_ins_map_under_loss() -> None:
    interface_support.equal_in_the_nodes(scenario(15, 0.3), AS_USER)


def test_our_entry_point_names_it_as_a_user_would() -> None:
    assert load_filter("stream_via_interface") is StreamFilter


def test_the_plumbing_of_a_checkpoint_gives_a_restarted_sensor_the_built_ins_map() -> None:
    # seed 4: a frame on a link with the old incarnation reaches the new one (start's case)
    sc = scenario(16, 0.3, seed=4)
    restarted = 3

    def restart(tick: int, nodes: list[SensorNode]) -> None:
        if tick == 8:  # sensor 3 comes back from its checkpoint as a new incarnation
            saved = nodes[restarted].checkpoint()
            nodes[restarted] = SensorNode(sc, restarted)
            assert nodes[restarted].rejoin(tick, saved) == 7

    nodes, _, _ = run_lockstep_inprocess(sc, sc.ticks or 0, hosts=2, between_ticks=restart)
    again = nodes[restarted]
    assert again.incarnation == 8
    assert again.stream is not None
    assert again.stream.restored[1] > 0  # its mass came back
    # its neighbours forgot their links with the old incarnation
    assert sum(len(n.stream.forgot_out) for n in nodes if n.stream and n is not again) > 0
    for node in nodes:
        maps = node.maps()
        assert not [k for k in node.counts if k.startswith("user-")]
        assert np.array_equal(maps["StreamFilter"][0], maps["stream"][0], equal_nan=True)
