"""A recording read back: its contents, and the parts' replies as the live run had them."""

import io

import numpy as np
import pytest
from mcap.writer import Writer

from coopsense.broker_sim.recorder import Recorder, snapshot_topic
from coopsense.cli.mission.orchestrate import Ending, result_of
from coopsense.cli.mission.replay import (
    RecordingError,
    ending_of,
    read_recording,
    result_of_recording,
)
from coopsense.protocol.codec import encode
from coopsense.protocol.messages import HostStats, MapReply, RadioStats, i64
from tests.broker_sim.test_recorder import KEYS, SC, T0, history, map_reply, state


def ending() -> Ending:
    maps = {i: map_reply(f"sensor/{i}") for i in range(3)}
    radio = RadioStats(
        sent=i64([1, 2, 3]),
        sent_bytes=i64([10, 20, 30]),
        delivered=i64([2, 2, 2]),
        dropped=i64([0, 1, 0]),
        channel=i64([0, 0, 2]),
        rejected={"late-round": 1},
        published_bytes=99,
    )
    hosts = [HostStats(host="0-1", published=3), HostStats(host="2", published_bytes=7)]
    return Ending(maps, map_reply("fusion"), history(), radio, hosts)


def recording(*, with_end: bool = True, snapshots: tuple[MapReply, ...] = ()) -> bytes:
    out = io.BytesIO()
    rec = Recorder(out, SC, "rec", T0)
    rec.sample(KEYS.tick("0-1"), b"CS\x02\x06" + bytes(16), T0 + 10)
    rec.sample(KEYS.world_state, encode(state(0)), T0 + 20)
    for snap in snapshots:
        rec.message(snapshot_topic(KEYS, 0), snap, T0 + 25)
    rec.sample(KEYS.world_state, encode(state(1, final=True)), T0 + 30)
    if with_end:
        for key, msg in ending().messages(KEYS):
            rec.message(key, msg, T0 + 40)
    rec.finish()
    return out.getvalue()


def test_the_contents_say_swarm_scenario_channels_span_and_ticks() -> None:
    got = read_recording(io.BytesIO(recording()))
    assert got.swarm == "rec"
    assert got.scenario == SC
    assert (got.start_ns, got.end_ns) == (T0, T0 + 40)
    assert got.last_tick == 1
    assert got.final_ids == [0, 1, 2]
    counts = {c.topic: c.messages for c in got.channels}
    assert counts[KEYS.world_state] == 2
    assert counts[KEYS.tick("0-1")] == 1
    assert {c.family for c in got.channels} >= {"world/tick/*", "agent/*/map", "host/*/stats"}
    assert got.messages == sum(counts.values())


def test_the_result_is_the_one_the_live_replies_make() -> None:
    got = result_of_recording(read_recording(io.BytesIO(recording())))
    live = result_of(SC, ending())
    for name, values in live.maps.items():
        np.testing.assert_array_equal(got.maps[name], values)
    np.testing.assert_array_equal(got.centralized, live.centralized)
    np.testing.assert_array_equal(got.trajectory, live.trajectory)
    assert encode(got.radio) == encode(live.radio)
    assert [encode(h) for h in got.hosts] == [encode(h) for h in live.hosts]
    assert (got.ticks, got.procs, got.wall_seconds) == (live.ticks, live.procs, live.wall_seconds)
    assert got.alive_at_end == live.alive_at_end == [0, 1, 2]
    replayed = ending_of(read_recording(io.BytesIO(recording())))
    assert sorted(replayed.maps) == [0, 1, 2]


def test_maps_taken_as_the_mission_went_come_back_as_its_snapshots() -> None:
    taken = map_reply("sensor/0").model_copy(update={"tick": 0})
    contents = read_recording(io.BytesIO(recording(snapshots=(taken,))))
    assert {c.family for c in contents.channels} >= {"snapshot/agent/*/map"}
    got = result_of_recording(contents)
    assert list(got.snapshots) == [1]  # taken when the sensor had finished tick 0
    (reply,) = got.snapshots[1]
    assert reply.source == "sensor/0"
    np.testing.assert_array_equal(reply.estimate, taken.estimate)
    assert result_of_recording(read_recording(io.BytesIO(recording()))).snapshots == {}


def test_a_recording_without_its_end_says_so() -> None:
    contents = read_recording(io.BytesIO(recording(with_end=False)))
    with pytest.raises(RecordingError, match="no end"):
        result_of_recording(contents)


def test_a_file_that_is_not_mcap_is_refused() -> None:
    with pytest.raises(RecordingError, match="not an MCAP file"):
        read_recording(io.BytesIO(b'{"not": "mcap"}' * 10))


def test_a_cut_recording_is_refused() -> None:
    whole = recording()
    with pytest.raises(RecordingError, match="MCAP"):
        read_recording(io.BytesIO(whole[: len(whole) // 2]))


def test_an_mcap_file_of_someone_else_is_refused() -> None:
    out = io.BytesIO()
    writer = Writer(out)
    writer.start()
    writer.finish()  # type: ignore[no-untyped-call]
    with pytest.raises(RecordingError, match="not a coopsense recording"):
        read_recording(io.BytesIO(out.getvalue()))


def test_a_history_of_an_older_coopsense_is_refused_in_one_line() -> None:
    contents = read_recording(io.BytesIO(recording()))
    del contents.replies[KEYS.world_history]["alive"]  # recorded before the history had it
    with pytest.raises(RecordingError) as err:
        ending_of(contents)
    said = str(err.value)
    assert said == "a reply at the end does not validate: HistoryReply.alive: Field required"
