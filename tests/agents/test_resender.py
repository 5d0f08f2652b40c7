"""agents/resender.py: what a sensor says again in lockstep, and what breaks its phase's
silence (DESIGN.md §7.3): only what is news to the phase in hand."""

from coopsense.agents.resender import news_to
from tests.agents.test_nodes import Node, small, tick_msg


def test_only_a_tick_that_starts_an_idle_sensor_is_news() -> None:
    node = Node(small(), 0)
    assert news_to(node.state, 0)  # idle: the tick starts it
    node.on_tick(tick_msg(0))
    assert not news_to(node.state, 0)  # in hand: the world's copy, sent while it waits
    assert not news_to(node.state, 1)  # waits behind the running one: its round hears nothing
    for round_ in range(node.rounds + 1):
        node.on_bundle(0, round_, [])
    assert node.completed_tick == 0
    assert not news_to(node.state, 0)  # done
    assert news_to(node.state, 1)


def test_only_the_delivery_of_the_phase_in_hand_is_news() -> None:
    node = Node(small(), 0)
    assert not news_to(node.state, 0, 0)  # idle: no phase to hear anything
    node.on_tick(tick_msg(3))
    node.on_bundle(3, 0, [])
    node.on_bundle(3, 1, [])
    assert (node.state.tick, node.state.round) == (3, 2)
    assert news_to(node.state, 3, 2)
    for stale in ((3, 1), (3, 0), (3, 3), (2, 2), (4, 2)):
        assert not news_to(node.state, *stale), stale
