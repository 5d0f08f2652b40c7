"""One sensor node, sans-IO; and a swarm of them in lockstep, which equals the reference."""

import io
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsense.agents import interface_stream
from coopsense.agents.cellgraph import build_cell_graph, local_cell_graph
from coopsense.agents.fusion import STREAM, VARIANTS
from coopsense.agents.node import Phase, SensorNode, _PaperTick, _TickState
from coopsense.agents.streaming import RunningSumSensor, swarm_mass_error
from coopsense.broker_sim.lockstep import run_lockstep_inprocess
from coopsense.broker_sim.reference import run_reference
from coopsense.protocol.frames import Beacon, ControlMsg, RoundFrame, TickMsg
from coopsense.protocol.scenario import Scenario


def small(**extra: Any) -> Scenario:
    return Scenario.model_validate({"seed": 3, "ticks": 60, "sensors": {"count": 9}, **extra})


def stream_of(node: SensorNode) -> RunningSumSensor:
    assert node.stream is not None
    return node.stream


@pytest.mark.slow
@pytest.mark.parametrize(
    "loss",
    [{"model": "none"}, {"model": "bernoulli", "p": 0.3}, {"model": "gilbert_elliott"}],
)
@pytest.mark.parametrize(("maps", "hosts"), [(["stream"], 1), ("all", 3)])
def test_nodes_in_lockstep_equal_the_reference_bit_for_bit(
    loss: dict[str, object], maps: str | list[str], hosts: int
) -> None:
    sc = small(radio={"loss": loss}, consensus={"quiet_ticks": 10, "maps": maps})
    nodes, world, radio = run_lockstep_inprocess(sc, sc.ticks or 0, hosts=hosts)
    ref = run_reference(sc, with_loss=True, metrics_every=0)
    assert sum(radio.delivered.values()) > 0
    if loss["model"] != "none":
        assert sum(radio.dropped.values()) == ref.frames_lost > 0
    assert np.array_equal(np.array(world.trajectory), ref.trajectory)
    assert sum(n.counts["receivers"] for n in nodes) > 0  # the streaming filter had links
    assert set(nodes[0].maps()) == set(ref.maps)
    for v in ref.maps:
        mine = np.array([n.maps()[v][0] for n in nodes])
        assert np.array_equal(mine, ref.maps[v], equal_nan=True), v
        conf = np.array([n.maps()[v][1] for n in nodes])
        assert np.array_equal(conf, ref.confidence[v]), v


@pytest.mark.slow
def test_with_a_push_tolerance_frames_carry_fewer_cells_and_stay_exact() -> None:
    """Frames carry what changed: a tolerance pushes fewer cells than none, and lockstep
    still equals the reference (which pushes by the same rule)."""
    carried = {}
    for tolerance in (0.0, 1e-3):
        sc = small(consensus={"push_tolerance": tolerance})
        nodes, _, _ = run_lockstep_inprocess(sc, 40)
        carried[tolerance] = sum(stream_of(n).carried for n in nodes)
        ref = run_reference(sc, metrics_every=0, ticks=40)
        mine = np.array([n.maps()[STREAM][0] for n in nodes])
        assert np.array_equal(mine, ref.maps[STREAM], equal_nan=True)
    assert carried[1e-3] < 0.9 * carried[0.0]  # early in the mission: few cells settled yet


@pytest.mark.slow
@pytest.mark.parametrize(
    "loss", [{"model": "bernoulli", "p": 0.3}, {"model": "gilbert_elliott"}], ids=["30%", "ge"]
)
def test_mass_held_plus_in_flight_equals_mass_injected_across_the_swarm(
    loss: dict[str, object],
) -> None:
    sc = small(radio={"loss": loss})
    nodes, _, radio = run_lockstep_inprocess(sc, sc.ticks or 0)
    assert sum(radio.dropped.values()) > 0
    books = {n.id: stream_of(n).books() for n in nodes}
    assert sum(b["links_died"] for b in books.values()) > 0  # links came and went
    assert sum(b["reclaimed_z"] for b in books.values()) > 0  # and their rest came back
    error = swarm_mass_error(books, {n.id: stream_of(n).link_books() for n in nodes})
    assert error < 1e-9


def test_the_swarm_books_catch_a_credit_counted_twice_which_local_books_cannot() -> None:
    nodes, _, _ = run_lockstep_inprocess(small(), 20)

    def errors() -> tuple[float, float]:
        books = {n.id: stream_of(n).books() for n in nodes}
        swarm = swarm_mass_error(books, {n.id: stream_of(n).link_books() for n in nodes})
        local = sum(b["held_z"] + b["sent_z"] - b["credited_z"] for b in books.values())
        return swarm, abs(local - sum(b["injected_z"] for b in books.values()))

    assert max(errors()) < 1e-6
    # a buggy receiver credits again what it already took on one of its links
    receiver = stream_of(next(n for n in nodes if stream_of(n).into))
    link = next(iter(receiver.into.values()))
    again = np.where(link.known[:, None], link.rho - link.start, 0.0)
    receiver.mass += again
    receiver.credited += again.sum(axis=0)
    swarm, local = errors()
    assert local < 1e-6  # the local books still balance ...
    assert swarm > 1e-3  # ... the swarm's do not


def tick_msg(tick: int, sensor: int = 0, values: tuple[float, float] = (1.0, 2.0)) -> TickMsg:
    blocks = {
        "q": np.zeros(2),
        "p": np.zeros(2),
        "cells": np.array([5, 6], "<i4"),
        "values": np.array(values),
        "variances": np.array([0.5, 0.25]),
    }
    return TickMsg(sensor, tick, blocks)


EVERY = {"maps": "all"}


def test_a_lone_node_runs_a_tick_through_its_phases() -> None:
    node = SensorNode(small(consensus=EVERY), 0)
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
    for v in (*VARIANTS, STREAM):
        assert np.allclose(node.maps()[v][0][[5, 6]], [1.0, 2.0])


def test_a_node_runs_only_the_maps_its_scenario_asks_for_and_frames_carry_only_theirs() -> None:
    node = SensorNode(small(), 0)
    assert list(node.maps()) == [STREAM]
    out = node.on_tick(tick_msg(0))
    assert set(out[0].blocks) == {"q", "p"}  # no paper cells in a beacon
    frame = node.on_bundle(0, 0, [])[1]
    assert isinstance(frame, RoundFrame)
    assert all(name.startswith("stream.") for name in frame.blocks)
    paper = SensorNode(small(consensus={"maps": ["design2"]}), 0)
    assert list(paper.maps()) == ["design2-weighted", "design2-normal"]
    assert paper.stream is None


def test_stale_frames_and_bundles_are_counted_not_mixed_in() -> None:
    node = SensorNode(small(consensus=EVERY), 0)
    node.on_tick(tick_msg(4))
    node.on_bundle(4, 0, [])
    blocks = {
        "paper.cells": np.array([5], "<i4"),
        "paper.degree": np.array([1.0]),
        "paper.state": np.array([[100.0, 1, 100, 1]]),
        "ratio.cells": np.array([5], "<i4"),
        "ratio.state": np.array([[1e6, 1.0]]),
    }
    old = RoundFrame(1, 3, blocks, round_=1, degree=1)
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
    assert out[0].tick == 1
    assert node.on_tick(tick_msg(0)) == []  # a tick already done is stale
    assert node.counts["stale-tick"] == 1


def test_ticks_never_heard_of_are_counted_missed_from_the_first_tick_heard() -> None:
    node = SensorNode(small(), 0)
    node.skip_tick(tick_msg(7))  # an incarnation's first tick: nothing before it was its own
    node.on_tick(tick_msg(8))
    assert node.counts["missed-ticks"] == 0
    node.on_tick(tick_msg(12))  # queued behind 8; 9, 10 and 11 never came
    node.skip_tick(tick_msg(14))
    assert node.counts["missed-ticks"] == 3 + 1
    node.on_tick(tick_msg(13))  # late, not missed twice
    assert node.counts["missed-ticks"] == 4


def test_timeouts_move_the_tick_on() -> None:
    node = SensorNode(small(), 0)
    node.on_tick(tick_msg(0))
    for _ in range(node.rounds + 1):
        node.on_timeout()
    assert node.phase is Phase.IDLE
    assert node.counts["timeouts"] == node.rounds + 1


def beacon_from(sender: int, tick: int, incarnation: int) -> Beacon:
    blocks = {
        "q": np.array([0.1, 0.0]),
        "p": np.zeros(2),
        "paper.cells": np.array([5], "<i4"),
        "paper.variances": np.array([0.5]),
    }
    return Beacon(sender, tick, blocks, incarnation=incarnation)


def test_frames_of_an_old_incarnation_are_dropped_once_a_newer_one_is_heard() -> None:
    node = SensorNode(small(consensus=EVERY), 0)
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
    node = SensorNode(small(consensus=EVERY), 0)
    node.on_tick(tick_msg(0))
    for round_ in range(node.rounds + 1):
        node.on_bundle(0, round_, [])
    saved = node.checkpoint()
    reborn = SensorNode(small(consensus=EVERY), 0, incarnation=1)
    assert reborn.restore(saved) == 0
    for variant in (*VARIANTS, STREAM):
        assert np.array_equal(reborn.maps()[variant][0], node.maps()[variant][0], equal_nan=True)
    assert node.stream is not None
    assert reborn.stream is not None
    assert node.stream.mass[:, 1].sum() > 0  # the tick's readings: there was a mass to restore
    assert reborn.stream.books()["restored_z"] == node.stream.mass[:, 1].sum()
    for bad, match in ((-1.0, "negative information"), (np.nan, "NaN")):
        with np.load(io.BytesIO(saved)) as arrays:
            damaged = dict(arrays)
        damaged["stream.mass"][0, 1] = bad
        buffer = io.BytesIO()
        np.savez(buffer, **damaged)
        with pytest.raises(ValueError, match=match):
            SensorNode(small(consensus=EVERY), 0, incarnation=2).restore(buffer.getvalue())
    other_grid = SensorNode(small(consensus=EVERY, grid={"cells_x": 10, "cells_y": 10}), 0)
    with pytest.raises(ValueError, match="does not fit"):
        other_grid.restore(saved)
    with pytest.raises(ValueError, match="not a checkpoint"):
        reborn.restore(b"not an npz")


@pytest.mark.parametrize("loss", [{"model": "none"}, {"model": "bernoulli", "p": 0.3}])
def test_the_paper_gather_by_beacon_positions_equals_the_search(
    loss: dict[str, object], monkeypatch: pytest.MonkeyPatch
) -> None:
    fast = SensorNode._paper_round
    calls = []

    def both(
        self: SensorNode, st: _TickState, pt: _PaperTick, frames: list[RoundFrame], rows: list[int]
    ) -> None:
        before = pt.consensus.state.copy()
        SensorNode._paper_round_by_search(self, pt, frames)
        by_search = pt.consensus.state
        pt.consensus.state = before
        fast(self, st, pt, frames, rows)
        assert np.array_equal(pt.consensus.state, by_search)
        calls.append(len(frames) < len(st.neighbours))

    monkeypatch.setattr(SensorNode, "_paper_round", both)
    sc = Scenario.model_validate(
        {"seed": 4, "sensors": {"count": 9}, "radio": {"loss": loss}, "consensus": EVERY}
    )
    run_lockstep_inprocess(sc, 12)
    assert calls
    assert any(calls) == (loss["model"] != "none")  # lost frames took the partial path


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 6),
    st.lists(st.sets(st.integers(0, 30), max_size=12), min_size=0, max_size=6),
    st.sets(st.integers(0, 30), max_size=12),
)
def test_a_nodes_own_cell_graph_is_the_general_one_seen_from_it(
    me: int, nbr_sets: list[set[int]], own: set[int]
) -> None:
    nbrs = [i for i in range(7) if i != me][: len(nbr_sets)]
    cells = {i: np.array(sorted(c), dtype=np.int64) for i, c in zip(nbrs, nbr_sets, strict=False)}
    cells[me] = np.array(sorted(own), dtype=np.int64)
    sensors = sorted(cells)
    entry_sensor = np.concatenate([np.full(len(cells[i]), i) for i in sensors]).astype(np.int64)
    entry_cell = np.concatenate([cells[i] for i in sensors]).astype(np.int64)
    link_src = np.array(nbrs, dtype=np.int64)
    g = build_cell_graph(link_src, np.full(len(nbrs), me, dtype=np.int64), entry_sensor, entry_cell)
    mine = int(np.searchsorted(entry_sensor, me))
    local = local_cell_graph(cells[me].astype(np.int32), [cells[i].astype(np.int32) for i in nbrs])
    assert np.array_equal(local.dst, g.dst - mine)
    assert np.array_equal(local.degree, g.degree[mine : mine + len(cells[me])])
    assert np.array_equal(link_src[local.row], entry_sensor[g.src])
    nbr_cells = np.concatenate([cells[i] for i in nbrs]) if nbrs else np.zeros(0, np.int64)
    assert np.array_equal(nbr_cells[local.pos], entry_cell[g.src])


RAISES = """
import numpy as np
from coopsense import SensorFilter

class Raises(SensorFilter):
    ARRAYS = {"v": 2}
    def sense(self, tick, cells, values, variances):
        if tick >= 2:
            raise RuntimeError("sense")
    def frame(self, tick, round_):
        if tick >= 2:
            return np.array([5, 1]), {"v": np.zeros((2, 2))}  # not sorted: never sent
        return np.array([1, 5]), {"v": np.ones((2, 2))}
    def receive(self, sender, cells, arrays):
        raise RuntimeError("receive")
    def end_tick(self, tick):
        raise RuntimeError("end_tick")
    def estimate(self):
        raise RuntimeError("estimate")
"""


def test_a_user_filter_that_fails_mid_mission_is_counted_and_the_sensor_goes_on(
    tmp_path: Any,
) -> None:
    path = tmp_path / "raises.py"
    path.write_text(RAISES)
    sc = small(ticks=4, consensus={"user_filters": [f"{path}:Raises"]})
    nodes, _, _ = run_lockstep_inprocess(sc, 4)
    ref = run_reference(sc)
    for node in nodes:
        assert node.completed_tick == 3
        assert np.array_equal(node.maps()[STREAM][0], ref.maps[STREAM][node.id], equal_nan=True)
        assert np.isnan(node.maps()["Raises"][0]).all()
        heard = node.counts["frames-in"] > 0
        # ticks 0-1: 5 rounds of frames received (each raised), 4 end_ticks, 2 senses,
        # 3 estimates (2 maps() here, 1 above); ticks 2-3: 10 frames not sent
        assert node.counts["user-frame-invalid/Raises"] == 10
        assert node.counts["user-filter-error/Raises"] >= 4 + 2 + 2 + (10 if heard else 0)


def test_a_neighbour_whose_token_went_is_forgotten_and_no_id_can_crash_the_node() -> None:
    node = SensorNode(small(), 0)
    node.on_tick(tick_msg(0))
    node.on_bundle(0, 0, [beacon_from(1, 0, incarnation=0)])
    assert node.memory.last_heard[0, 1] == 0
    for odd in (0, -1, 10**6):  # itself, and ids no sensor has: nothing to do
        node.neighbour_gone(odd)
    assert node.counts["neighbours-gone"] == 0
    node.neighbour_gone(1)
    assert node.memory.last_heard[0, 1] < 0
    assert node.counts["neighbours-gone"] == 1


def test_in_real_time_a_skipped_tick_and_a_late_frame_reach_a_user_filter_too() -> None:
    """The streaming filter through the interface beside the built-in: a tick skipped, and a
    frame that comes a tick late, change both the same way."""
    spec = f"{Path(interface_stream.__file__).resolve()}:StreamFilter"
    sc = small(emulator={"timing": "realtime"}, consensus={"user_filters": [spec]})
    a, b = SensorNode(sc, 0), SensorNode(sc, 1)
    a.skip_tick(tick_msg(0, 0))  # a fell behind: tick 0's readings, no rounds
    for name in (STREAM, "StreamFilter"):
        assert a.maps()[name][1][[5, 6]].tolist() == [1 / 0.5, 1 / 0.25]  # 1 / V each
    beacon_a, beacon_b = a.on_tick(tick_msg(1, 0))[0], b.on_tick(tick_msg(1, 1))[0]
    assert isinstance(beacon_a, Beacon)
    assert isinstance(beacon_b, Beacon)
    frame_b = b.on_bundle(1, 0, [beacon_a])[1]  # b heard a: its frame is for a
    assert isinstance(frame_b, RoundFrame)
    assert 0 in frame_b.get("stream.to").tolist()
    a.on_bundle(1, 0, [beacon_b])
    for round_ in range(1, a.rounds + 1):
        a.on_bundle(1, round_, [])  # b's frame did not come in time
    a.on_tick(tick_msg(2, 0))
    before = a.maps()[STREAM][1]
    a.on_bundle(2, 0, [frame_b])  # ... but a tick late
    assert a.counts["skipped-ticks"] == 1
    assert a.counts["late-credited"] == 1
    maps = a.maps()
    assert not [k for k in a.counts if k.startswith("user-")]
    assert np.array_equal(maps["StreamFilter"][0], maps[STREAM][0], equal_nan=True)
    assert np.array_equal(maps["StreamFilter"][1], maps[STREAM][1])
    assert (maps[STREAM][1][[5, 6]] > before[[5, 6]]).all()  # b's share came with it


def test_a_late_frame_is_credited_by_the_stream_and_left_out_of_every_per_tick_filter() -> None:
    """Two copies of sensor 0 hear the same frames in time; one of them also gets, in the same
    round of the next tick, a round frame it missed. Only its stream takes that in: every
    per-tick map of the two (the paper's filters, the ratio filter) stays equal to the bit."""
    sc = small(emulator={"timing": "realtime"}, consensus=EVERY)
    late, twin, b = SensorNode(sc, 0), SensorNode(sc, 0), SensorNode(sc, 1)
    beacon_a = late.on_tick(tick_msg(1, 0))[0]
    twin.on_tick(tick_msg(1, 0))
    beacon_b = b.on_tick(tick_msg(1, 1, (3.0, 5.0)))[0]  # b reads other values
    assert isinstance(beacon_a, Beacon)
    assert isinstance(beacon_b, Beacon)
    frame_b = b.on_bundle(1, 0, [beacon_a])[1]  # b heard sensor 0: its frame is for it
    assert isinstance(frame_b, RoundFrame)
    assert frame_b.round == 1
    for round_ in range(1, b.rounds + 1):
        b.on_bundle(1, round_, [])
    beacon_b2 = b.on_tick(tick_msg(2, 1, (3.0, 5.0)))[0]  # b is a neighbour in tick 2 too
    assert isinstance(beacon_b2, Beacon)
    for node in (late, twin):
        node.on_bundle(1, 0, [beacon_b])
        for round_ in range(1, node.rounds + 1):
            node.on_bundle(1, round_, [])  # b's frame did not come in time
        node.on_tick(tick_msg(2, 0))
        node.on_bundle(2, 0, [beacon_b2])
    late.on_bundle(2, 1, [frame_b])  # ... but to one of them in round 1 of the next tick
    twin.on_bundle(2, 1, [])
    for node in (late, twin):
        for round_ in range(2, node.rounds + 1):
            node.on_bundle(2, round_, [])
    assert (late.counts["stale-frame"], late.counts["late-credited"]) == (1, 1)
    assert (twin.counts["stale-frame"], twin.counts["late-credited"]) == (0, 0)
    mine, theirs = late.maps(), twin.maps()
    # b's share came to the one stream that took the frame: its map moved toward b's readings
    assert theirs[STREAM][0][[5, 6]].tolist() == [1.0, 2.0]
    assert (mine[STREAM][0][[5, 6]] > [1.0, 2.0]).all()
    assert (mine[STREAM][0][[5, 6]] < [3.0, 5.0]).all()
    per_tick = [v for v in mine if v != STREAM]
    assert sorted(per_tick) == sorted(VARIANTS)  # the paper's filters and the ratio filter
    for v in per_tick:
        assert np.isfinite(mine[v][0][[5, 6]]).all(), v  # the tick's maps were made
        assert np.array_equal(mine[v][0], theirs[v][0], equal_nan=True), v
        assert np.array_equal(mine[v][1], theirs[v][1]), v


def test_a_user_filters_state_rides_in_the_checkpoint_and_a_damaged_one_changes_nothing() -> None:
    spec = f"{Path(interface_stream.__file__).resolve()}:StreamFilter"
    sc = small(consensus={"user_filters": [spec]})
    node = SensorNode(sc, 0)
    node.on_tick(tick_msg(0))
    for round_ in range(node.rounds + 1):
        node.on_bundle(0, round_, [])
    saved = node.checkpoint()
    with np.load(io.BytesIO(saved)) as arrays:
        assert arrays["user.StreamFilter.mass"].tolist() == stream_of(node).mass.tolist()
        damaged = dict(arrays)
    reborn = SensorNode(sc, 0, incarnation=1)
    assert reborn.restore(saved) == 0
    restored, kept = reborn.maps()["StreamFilter"][0], node.maps()["StreamFilter"][0]
    assert np.array_equal(restored, kept, equal_nan=True)
    damaged["user.StreamFilter.mass"] = np.zeros(2, dtype=[("x", "f8"), ("y", "i4")])
    buffer = io.BytesIO()
    np.savez(buffer, **damaged)
    untouched = SensorNode(sc, 0, incarnation=2)
    with pytest.raises(ValueError, match="not a checkpoint"):
        untouched.restore(buffer.getvalue())
    assert stream_of(untouched).books()["restored_z"] == 0  # nothing half restored
    assert np.isnan(untouched.maps()["StreamFilter"][0]).all()
