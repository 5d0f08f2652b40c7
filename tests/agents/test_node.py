import numpy as np
import pytest

from agents.fusion import STREAM, VARIANTS
from agents.node import Phase, SensorNode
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


def test_the_nodes_books_balance_injected_equals_held_plus_sent_minus_credited() -> None:
    sc = small(radio={"loss": {"model": "bernoulli", "p": 0.3}})
    nodes, _, radio = run_lockstep_inprocess(sc, sc.ticks or 0)
    assert sum(radio.dropped.values()) > 0
    books = [n.stream.books() for n in nodes]
    for part in ("y", "z"):
        injected = sum(b[f"injected_{part}"] for b in books)
        held = sum(b[f"held_{part}"] for b in books)
        sent = sum(b[f"sent_{part}"] for b in books)
        credited = sum(b[f"credited_{part}"] for b in books)
        assert part == "y" or credited > 0  # y is signed, as the field is
        scale = sum(abs(b[f"injected_{part}"]) for b in books)
        assert abs(held + sent - credited - injected) <= 1e-9 * scale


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
