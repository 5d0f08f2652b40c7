import numpy as np
import pytest

from agents.fusion import STREAM, VARIANTS
from agents.node import Phase, SensorNode
from agents.streaming import swarm_mass_error
from broker_sim.reference import run_reference
from protocol.messages import Beacon, ControlMsg, RoundFrame, TickMsg, f64, i32
from protocol.scenario import Scenario
from tests.lockstep_inprocess import run_lockstep_inprocess


def small(**extra: object) -> Scenario:
    return Scenario.model_validate({"seed": 3, "ticks": 60, "sensors": {"count": 9}, **extra})


@pytest.mark.parametrize(
    "loss",
    [{"model": "none"}, {"model": "bernoulli", "p": 0.3}, {"model": "gilbert_elliott"}],
)
def test_nodes_in_lockstep_equal_the_reference_bit_for_bit(loss: dict[str, object]) -> None:
    sc = small(radio={"loss": loss}, consensus={"quiet_ticks": 10})
    nodes, world, radio = run_lockstep_inprocess(sc, sc.ticks or 0)
    ref = run_reference(sc, with_loss=True, metrics_every=0)
    assert sum(radio.delivered.values()) > 0
    if loss["model"] != "none":
        assert sum(radio.dropped.values()) == ref.frames_lost > 0
    assert np.array_equal(np.array(world.trajectory), ref.trajectory)
    assert sum(n.counts["receivers"] for n in nodes) > 0  # the streaming filter had links
    for v in (*VARIANTS, STREAM):
        mine = np.array([n.maps()[v][0] for n in nodes])
        assert np.array_equal(mine, ref.maps[v], equal_nan=True), v
        conf = np.array([n.maps()[v][1] for n in nodes])
        assert np.array_equal(conf, ref.confidence[v]), v


@pytest.mark.parametrize(
    "loss", [{"model": "bernoulli", "p": 0.3}, {"model": "gilbert_elliott"}], ids=["30%", "ge"]
)
def test_mass_held_plus_in_flight_equals_mass_injected_across_the_swarm(
    loss: dict[str, object],
) -> None:
    sc = small(radio={"loss": loss})
    nodes, _, radio = run_lockstep_inprocess(sc, sc.ticks or 0)
    assert sum(radio.dropped.values()) > 0
    books = {n.id: n.stream.books() for n in nodes}
    assert sum(b["links_died"] for b in books.values()) > 0  # links came and went
    assert sum(b["reclaimed_z"] for b in books.values()) > 0  # and their rest came back
    error = swarm_mass_error(books, {n.id: n.stream.link_books() for n in nodes})
    assert error < 1e-9


def test_the_swarm_books_catch_a_credit_counted_twice_which_local_books_cannot() -> None:
    sc = small()
    nodes, _, _ = run_lockstep_inprocess(sc, 20)

    def errors() -> tuple[float, float]:
        books = {n.id: n.stream.books() for n in nodes}
        swarm = swarm_mass_error(books, {n.id: n.stream.link_books() for n in nodes})
        local = sum(b["held_z"] + b["sent_z"] - b["credited_z"] for b in books.values())
        return swarm, abs(local - sum(b["injected_z"] for b in books.values()))

    assert max(errors()) < 1e-6
    # a buggy receiver credits again what it already took on one of its links
    receiver = next(n for n in nodes if n.stream.into)
    link = next(iter(receiver.stream.into.values()))
    again = link.rho.copy()
    receiver.stream.mass += again
    receiver.stream.credited += again.sum(axis=0)
    swarm, local = errors()
    assert local < 1e-6  # the local books still balance ...
    assert swarm > 1e-3  # ... the swarm's do not


def tick_msg(tick: int, sensor: int = 0) -> TickMsg:
    return TickMsg(
        sensor=sensor,
        tick=tick,
        q=f64([0, 0]),
        p=f64([0, 0]),
        cells=i32([5, 6]),
        values=f64([1.0, 2.0]),
        variances=f64([0.5, 0.25]),
    )


def test_a_lone_node_runs_a_tick_through_its_phases() -> None:
    node = SensorNode(small(), 0)
    out = node.on_tick(tick_msg(0))
    phase: Phase = node.phase
    assert [type(m) for m in out] == [Beacon]
    assert phase is Phase.BEACON
    out = node.on_bundle(0, 0, [])
    assert [type(m) for m in out] == [ControlMsg, RoundFrame]
    for round_ in range(1, node.rounds):
        assert [type(m) for m in node.on_bundle(0, round_, [])] == [RoundFrame]
    assert node.on_bundle(0, node.rounds, []) == []
    assert node.phase is Phase.IDLE
    assert node.completed_tick == 0
    # alone, every filter's map is its own reading
    for v in VARIANTS:
        assert np.allclose(node.maps()[v][0][[5, 6]], [1.0, 2.0])


def test_stale_frames_and_bundles_are_counted_not_mixed_in() -> None:
    node = SensorNode(small(), 0)
    node.on_tick(tick_msg(4))
    node.on_bundle(4, 0, [])
    old = RoundFrame(
        sender=1,
        tick=3,
        round=1,
        degree=1,
        paper_cells=i32([5]),
        paper_degree=f64([1]),
        paper_state=f64([[100.0, 1, 100, 1]]),
        ratio_cells=i32([5]),
        ratio_state=f64([[1e6, 1.0]]),
    )
    assert node.on_bundle(3, 1, [old]) == []  # a bundle of the past
    node.on_bundle(4, 1, [old])  # the current bundle holding a frame of the past
    assert node.counts["stale-bundle"] == 1
    assert node.counts["stale-frame"] == 1
    for round_ in range(2, node.rounds + 1):
        node.on_bundle(4, round_, [])
    assert np.allclose(node.maps()["ratio-weighted"][0][[5, 6]], [1.0, 2.0])


def test_a_tick_that_arrives_early_waits_its_turn() -> None:
    node = SensorNode(small(), 0)
    node.on_tick(tick_msg(0))
    assert node.on_tick(tick_msg(1)) == []  # queued behind tick 0
    node.on_bundle(0, 0, [])
    out = []
    for round_ in range(1, node.rounds + 1):
        out = node.on_bundle(0, round_, [])
    assert [type(m) for m in out] == [Beacon]
    assert isinstance(out[0], Beacon)
    assert out[0].tick == 1
    assert node.on_tick(tick_msg(0)) == []  # a tick already done is stale
    assert node.counts["stale-tick"] == 1


def test_timeouts_move_the_tick_on() -> None:
    node = SensorNode(small(), 0)
    node.on_tick(tick_msg(0))
    for _ in range(node.rounds + 1):
        node.on_timeout()
    assert node.phase is Phase.IDLE
    assert node.counts["timeouts"] == node.rounds + 1


def beacon_from(sender: int, tick: int, incarnation: int) -> Beacon:
    return Beacon(
        sender=sender,
        incarnation=incarnation,
        tick=tick,
        q=f64([0.1, 0]),
        p=f64([0, 0]),
        cells=i32([5]),
        variances=f64([0.5]),
    )


def test_frames_of_an_old_incarnation_are_dropped_once_a_newer_one_is_heard() -> None:
    node = SensorNode(small(), 0)
    node.on_tick(tick_msg(0))
    node.on_bundle(0, 0, [beacon_from(1, 0, incarnation=1)])
    assert node.neighbours == [1]
    for round_ in range(1, node.rounds + 1):
        node.on_bundle(0, round_, [])
    node.on_tick(tick_msg(1))
    node.on_bundle(1, 0, [beacon_from(1, 1, incarnation=0)])  # the one before the restart
    assert node.neighbours == []
    assert node.counts["old-incarnation"] == 1


def test_a_checkpoint_restores_every_filters_map_and_refuses_a_foreign_one() -> None:
    node = SensorNode(small(), 0)
    node.on_tick(tick_msg(0))
    for round_ in range(node.rounds + 1):
        node.on_bundle(0, round_, [])
    saved = node.checkpoint()
    reborn = SensorNode(small(), 0, incarnation=1)
    assert reborn.restore(saved) == 0
    for variant in VARIANTS:
        assert np.array_equal(reborn.maps()[variant][0], node.maps()[variant][0], equal_nan=True)
    other_grid = SensorNode(small(grid={"cells_x": 10, "cells_y": 10}), 0)
    with pytest.raises(ValueError, match="does not fit"):
        other_grid.restore(saved)
    with pytest.raises(ValueError, match="not a checkpoint"):
        reborn.restore(b"not an npz")
