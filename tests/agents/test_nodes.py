"""agents/nodes.py: a host's sensors, sans-IO; and a swarm of hosts in lockstep, which equals
the reference bit for bit. A lone sensor here is a host of one (`Node`)."""

import io
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from coopsense.agents import interface_stream
from coopsense.agents.fusion import STREAM, VARIANTS
from coopsense.agents.nodes import Phase, Said, SensorNodes, SensorState
from coopsense.agents.stream_books import swarm_mass_error
from coopsense.agents.stream_rows import StreamRows
from coopsense.broker_sim.lockstep import run_lockstep_inprocess, swarm_maps
from coopsense.broker_sim.reference import run_reference
from coopsense.protocol.frame_table import refs_to
from coopsense.protocol.frames import Beacon, ControlMsg, RoundFrame, TickMsg, WireMessage
from coopsense.protocol.messages import Fault
from coopsense.protocol.scenario import Scenario


def small(**extra: Any) -> Scenario:
    return Scenario.model_validate({"seed": 3, "ticks": 60, "sensors": {"count": 9}, **extra})


class Node:
    """Sensor `sensor` alone in a host of its own, driven as one state machine."""

    def __init__(self, sc: Scenario, sensor: int, incarnation: int = 0) -> None:
        self.nodes = SensorNodes(sc, [sensor])
        self.id = sensor
        self.rounds = sc.consensus.iterations
        if incarnation:
            self.nodes.set_incarnation(sensor, incarnation)

    @property
    def state(self) -> SensorState:
        return self.nodes[self.id]

    @property
    def phase(self) -> Phase:
        return self.state.phase

    @property
    def counts(self) -> Counter[str]:
        return self.state.counts

    @property
    def completed_tick(self) -> int:
        return self.state.completed_tick

    @property
    def neighbours(self) -> list[int]:
        return self.state.neighbours

    @property
    def stream(self) -> StreamRows | None:
        return self.nodes.rows.stream

    def _said(self, said: Said) -> list[WireMessage]:
        return [m for i, m in said.messages() if i == self.id]

    def on_tick(self, msg: TickMsg) -> list[WireMessage]:
        return self._said(self.nodes.on_ticks([msg]))

    def skip_tick(self, msg: TickMsg) -> None:
        self.nodes.skip_ticks([msg])

    def on_bundle(
        self, tick: int, round_: int, frames: list[Beacon | RoundFrame]
    ) -> list[WireMessage]:
        bundle = (self.id, tick, round_, refs_to(frames))
        return self._said(self.nodes.on_bundles([bundle]))

    def on_timeout(self) -> list[WireMessage]:
        return self._said(self.nodes.on_timeouts([self.id]))

    def maps(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        return self.nodes.maps(self.id)

    def checkpoint(self) -> bytes:
        return self.nodes.checkpoint(self.id)

    def restore(self, data: bytes) -> int:
        return self.nodes.restore(self.id, data)

    def neighbour_gone(self, j: int) -> None:
        self.nodes.neighbour_gone(j)


def stream_of(node: Node) -> StreamRows:
    assert node.stream is not None
    return node.stream


def sensors_of(swarm: list[SensorNodes]) -> list[tuple[SensorNodes, int]]:
    return [(nodes, i) for nodes in swarm for i in nodes.ids]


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
    swarm, world, radio = run_lockstep_inprocess(sc, sc.ticks or 0, hosts=hosts)
    ref = run_reference(sc, with_loss=True, metrics_every=0)
    assert len(swarm) == hosts
    assert int(radio.delivered.sum()) > 0
    if loss["model"] != "none":
        assert int(radio.dropped.sum()) == ref.frames_lost > 0
    assert np.array_equal(np.array(world.trajectory), ref.trajectory)
    assert sum(nodes[i].counts["receivers"] for nodes, i in sensors_of(swarm)) > 0  # links
    emulated = swarm_maps(swarm, sc.sensors.count)
    assert set(emulated) == set(ref.maps)
    for v in ref.maps:
        assert np.array_equal(emulated[v][0], ref.maps[v], equal_nan=True), v
        assert np.array_equal(emulated[v][1], ref.confidence[v]), v


@pytest.mark.slow
@pytest.mark.parametrize(
    ("loss", "frame_bytes"),
    [({"model": "none"}, None), ({"model": "bernoulli", "p": 0.3}, None),
     ({"model": "none"}, 900), ({"model": "bernoulli", "p": 0.3}, 900)],
)  # fmt: skip
def test_nodes_in_lockstep_with_a_bounded_channel_equal_the_reference_bit_for_bit(
    loss: dict[str, object], frame_bytes: int | None
) -> None:
    """A channel of 150 kB/s (2.5 kB a phase; 9 sensors' frames of a few kB each) loses
    frames by their sizes: the reference, which sizes its frames by the same writer, loses
    the same ones; with a frame budget, the hosts cut the frames the reference cuts."""
    channel = {"capacity": 150_000.0}
    sc = small(
        radio={"loss": loss, "channel": channel},
        consensus={"quiet_ticks": 10, "maps": "all", "frame_bytes": frame_bytes},
    )
    swarm, world, radio = run_lockstep_inprocess(sc, sc.ticks or 0, hosts=3)
    ref = run_reference(sc, with_loss=True, metrics_every=0)
    assert int(radio.channel.sum()) == ref.frames_lost_to_channel > 0
    cut = sum(int(nodes.rows.stream.counts["cut"].sum()) for nodes in swarm if nodes.rows.stream)
    assert cut == ref.frames_cut
    assert (cut > 0) == (frame_bytes is not None)
    assert int(radio.dropped.sum()) == ref.frames_lost
    assert int(radio.delivered.sum()) > 0
    assert np.array_equal(np.array(world.trajectory), ref.trajectory)
    emulated = swarm_maps(swarm, sc.sensors.count)
    for v in ref.maps:
        assert np.array_equal(emulated[v][0], ref.maps[v], equal_nan=True), v
        assert np.array_equal(emulated[v][1], ref.confidence[v]), v


@pytest.mark.slow
def test_with_a_push_tolerance_frames_carry_fewer_cells_and_stay_exact() -> None:
    """Frames carry what changed: a tolerance pushes fewer cells than none, and lockstep
    still equals the reference (which pushes by the same rule)."""
    carried = {}
    for tolerance in (0.0, 1e-3):
        sc = small(consensus={"push_tolerance": tolerance})
        swarm, _, _ = run_lockstep_inprocess(sc, 40)
        stream = swarm[0].rows.stream
        assert stream is not None
        carried[tolerance] = int(stream.counts["carried"].sum())
        ref = run_reference(sc, metrics_every=0, ticks=40)
        mine = swarm_maps(swarm, sc.sensors.count)[STREAM][0]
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
    swarm, _, radio = run_lockstep_inprocess(sc, sc.ticks or 0, hosts=2)
    assert int(radio.dropped.sum()) > 0
    books, links = swarm_books(swarm)
    assert sum(b["links_died"] for b in books.values()) > 0  # links came and went
    assert sum(b["reclaimed_z"] for b in books.values()) > 0  # and their rest came back
    assert swarm_mass_error(books, links) < 1e-9


def swarm_books(
    swarm: list[SensorNodes],
) -> tuple[dict[int, dict[str, float]], dict[int, dict[str, Any]]]:
    """Every sensor's books and link books, as its map reply carries them."""
    books, links = {}, {}
    for nodes, i in sensors_of(swarm):
        reply = nodes.map_reply(i)
        books[i], links[i] = reply.books, reply.links
    return books, links


def test_the_swarm_books_catch_a_credit_counted_twice_which_local_books_cannot() -> None:
    swarm_, _, _ = run_lockstep_inprocess(small(), 20)

    def errors() -> tuple[float, float]:
        books, links = swarm_books(swarm_)
        swarm = swarm_mass_error(books, links)
        local = sum(b["held_z"] + b["sent_z"] - b["credited_z"] for b in books.values())
        return swarm, abs(local - sum(b["injected_z"] for b in books.values()))

    assert max(errors()) < 1e-6
    # a buggy receiver credits again what it already took on one of its links
    stream = swarm_[0].rows.stream
    assert stream is not None
    slot = int(np.flatnonzero(stream.ins.live)[0])
    row = int(stream.ins.row[slot])
    ins = stream.ins.cells
    again = np.where(ins["known"][slot][:, None], ins["rho"][slot] - ins["start"][slot], 0.0)
    stream.mass[row] += again
    stream.credited[row] += again.sum(axis=0)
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
    node = Node(small(consensus=EVERY), 0)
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
    node = Node(small(), 0)
    assert list(node.maps()) == [STREAM]
    out = node.on_tick(tick_msg(0))
    assert set(out[0].blocks) == {"q", "p"}  # no paper cells in a beacon
    frame = node.on_bundle(0, 0, [])[1]
    assert isinstance(frame, RoundFrame)
    assert all(name.startswith("stream.") for name in frame.blocks)
    paper = Node(small(consensus={"maps": ["design2"]}), 0)
    assert list(paper.maps()) == ["design2-weighted", "design2-normal"]
    assert paper.stream is None


def test_stale_frames_and_bundles_are_counted_not_mixed_in() -> None:
    node = Node(small(consensus=EVERY), 0)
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
    node = Node(small(), 0)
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
    node = Node(small(), 0)
    node.skip_tick(tick_msg(7))  # an incarnation's first tick: nothing before it was its own
    node.on_tick(tick_msg(8))
    assert node.counts["missed-ticks"] == 0
    node.on_tick(tick_msg(12))  # queued behind 8; 9, 10 and 11 never came
    node.skip_tick(tick_msg(14))
    assert node.counts["missed-ticks"] == 3 + 1
    node.on_tick(tick_msg(13))  # late, not missed twice
    assert node.counts["missed-ticks"] == 4


def test_timeouts_move_the_tick_on() -> None:
    node = Node(small(), 0)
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
    node = Node(small(consensus=EVERY), 0)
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
    node = Node(small(consensus=EVERY), 0)
    node.on_tick(tick_msg(0))
    for round_ in range(node.rounds + 1):
        node.on_bundle(0, round_, [])
    saved = node.checkpoint()
    reborn = Node(small(consensus=EVERY), 0, incarnation=1)
    assert reborn.restore(saved) == 0
    for variant in (*VARIANTS, STREAM):
        assert np.array_equal(reborn.maps()[variant][0], node.maps()[variant][0], equal_nan=True)
    assert node.stream is not None
    assert reborn.stream is not None
    assert node.stream.own[0, :, 1].sum() > 0  # the tick's readings: its own to restore
    assert reborn.stream.books(0)["restored_z"] == node.stream.own[0, :, 1].sum()
    for bad, match in ((-1.0, "negative information"), (np.nan, "NaN")):
        with np.load(io.BytesIO(saved)) as arrays:
            damaged = dict(arrays)
        damaged["stream.own"][0, 1] = bad
        buffer = io.BytesIO()
        np.savez(buffer, **damaged)
        with pytest.raises(ValueError, match=match):
            Node(small(consensus=EVERY), 0, incarnation=2).restore(buffer.getvalue())
    other_grid = Node(small(consensus=EVERY, grid={"cells_x": 10, "cells_y": 10}), 0)
    with pytest.raises(ValueError, match="does not fit"):
        other_grid.restore(saved)
    with pytest.raises(ValueError, match="not a checkpoint"):
        reborn.restore(b"not an npz")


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
    swarm, _, _ = run_lockstep_inprocess(sc, 4)
    ref = run_reference(sc)
    for nodes, i in sensors_of(swarm):
        node = nodes[i]
        assert node.completed_tick == 3
        assert np.array_equal(nodes.maps(i)[STREAM][0], ref.maps[STREAM][i], equal_nan=True)
        assert np.isnan(nodes.maps(i)["Raises"][0]).all()
        heard = node.counts["frames-in"] > 0
        # ticks 0-1: 5 rounds of frames received (each raised), 4 end_ticks, 2 senses,
        # 3 estimates (2 maps() here, 1 above); ticks 2-3: 10 frames not sent
        assert node.counts["user-frame-invalid/Raises"] == 10
        assert node.counts["user-filter-error/Raises"] >= 4 + 2 + 2 + (10 if heard else 0)


def test_a_neighbour_whose_token_went_is_forgotten_and_no_id_can_crash_the_node() -> None:
    node = Node(small(), 0)
    node.on_tick(tick_msg(0))
    node.on_bundle(0, 0, [beacon_from(1, 0, incarnation=0)])
    memory = node.nodes.rows.memory
    assert memory.last_heard[0, 1] == 0
    for odd in (0, -1, 10**6):  # itself, and ids no sensor has: nothing to do
        node.neighbour_gone(odd)
    assert node.counts["neighbours-gone"] == 0
    node.neighbour_gone(1)
    assert memory.last_heard[0, 1] < 0
    assert node.counts["neighbours-gone"] == 1


def test_in_real_time_a_skipped_tick_and_a_late_frame_reach_a_user_filter_too() -> None:
    """The streaming filter through the interface beside the built-in: a tick skipped, and a
    frame that comes a tick late, change both the same way."""
    spec = f"{Path(interface_stream.__file__).resolve()}:StreamFilter"
    sc = small(emulator={"timing": "realtime"}, consensus={"user_filters": [spec]})
    a, b = Node(sc, 0), Node(sc, 1)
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
    late, twin, b = Node(sc, 0), Node(sc, 0), Node(sc, 1)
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
    node = Node(sc, 0)
    node.on_tick(tick_msg(0))
    for round_ in range(node.rounds + 1):
        node.on_bundle(0, round_, [])
    saved = node.checkpoint()
    with np.load(io.BytesIO(saved)) as arrays:
        assert arrays["user.StreamFilter.own"].tolist() == stream_of(node).own[0].tolist()
        damaged = dict(arrays)
    reborn = Node(sc, 0, incarnation=1)
    assert reborn.restore(saved) == 0
    restored, kept = reborn.maps()["StreamFilter"][0], node.maps()["StreamFilter"][0]
    assert np.array_equal(restored, kept, equal_nan=True)
    damaged["user.StreamFilter.own"] = np.zeros(2, dtype=[("x", "f8"), ("y", "i4")])
    buffer = io.BytesIO()
    np.savez(buffer, **damaged)
    untouched = Node(sc, 0, incarnation=2)
    with pytest.raises(ValueError, match="not a checkpoint"):
        untouched.restore(buffer.getvalue())
    assert stream_of(untouched).books(0)["restored_z"] == 0  # nothing half restored
    assert np.isnan(untouched.maps()["StreamFilter"][0]).all()


def test_a_map_reply_names_the_incarnation_from_the_start_and_after_a_restart() -> None:
    nodes = SensorNodes(small(), [2, 5])
    assert nodes.map_reply(2).counts["incarnation"] == 0  # a gauge, there before any restart
    nodes.kill(5)
    nodes.set_incarnation(5, 3)
    assert nodes.map_reply(5).counts["incarnation"] == 3
    assert nodes.map_reply(2).counts["incarnation"] == 0


@pytest.mark.parametrize("maps", ["all", "stream"])
def test_sensors_that_began_a_tick_together_may_end_its_rounds_apart(maps: str) -> None:
    """A host's sensors step their tick's maths together, but a round may end for one of
    them alone (the radio delivers it again to one sensor, or real time's clocks): given its
    bundles one receiver at a time, each sensor runs every round once and ends as it would
    have with its host's bundles given all at once."""
    sc = small(consensus={"maps": maps})
    ticks = 12
    whole, _, _ = run_lockstep_inprocess(sc, ticks, hosts=2)
    apart, _, radio = run_lockstep_inprocess(sc, ticks, hosts=2, one_by_one=True)
    frames_each = ticks * (sc.consensus.iterations + 1)
    for (a, i), (w, _) in zip(sensors_of(apart), sensors_of(whole), strict=True):
        assert int(radio.sent[i]) == frames_each  # every round's frame said, none skipped
        assert a[i].counts["frames-out"] == frames_each
        assert a[i].counts["ticks"] == ticks
        mine, theirs = a.maps(i), w.maps(i)
        assert mine.keys() == theirs.keys()
        for v in mine:
            for got, want in zip(mine[v], theirs[v], strict=True):
                assert np.array_equal(got, want, equal_nan=True), (i, v)


@pytest.mark.parametrize(
    ("loss", "maps"), [({"model": "none"}, ["stream"]), ({"model": "bernoulli", "p": 0.3}, "all")]
)
def test_nodes_in_lockstep_with_kills_and_restarts_equal_the_reference_bit_for_bit(
    loss: dict[str, object], maps: str | list[str]
) -> None:
    """Kills at ticks every part knows, restarts from checkpoints: the survivors undo the
    killed at the tick it is out from, in the nodes as in the reference."""
    sc = small(radio={"loss": loss}, consensus={"quiet_ticks": 10, "maps": maps})
    faults = [
        Fault(kind="kill", sensors=[2], at_tick=13),
        Fault(kind="kill", sensors=[5, 7], at_tick=24),
        Fault(kind="restart", sensors=[2], at_tick=30),
        Fault(kind="restart", sensors=[5], at_tick=41),
    ]
    swarm, world, _ = run_lockstep_inprocess(sc, sc.ticks or 0, hosts=2, faults=faults)
    ref = run_reference(sc, with_loss=True, metrics_every=0, faults=faults)
    alive = np.array(world.alive)
    assert not alive[20, 2]  # it happened
    assert not alive[35, 7]
    assert alive[35, 2]
    assert alive[-1, 5]
    assert sum(nodes[i].counts["undone"] for nodes, i in sensors_of(swarm)) >= 3 * 6
    assert np.array_equal(np.array(world.trajectory), ref.trajectory)
    emulated = swarm_maps(swarm, sc.sensors.count)
    for v in ref.maps:
        assert np.array_equal(emulated[v][0], ref.maps[v], equal_nan=True), v
        assert np.array_equal(emulated[v][1], ref.confidence[v]), v
    restarted = next(nodes for nodes in swarm if 2 in nodes.ids)
    assert restarted.rows.stream is not None
    assert restarted.rows.stream.restored[restarted[2].row, 1] > 0  # from its checkpoint
