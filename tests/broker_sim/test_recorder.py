"""The recorder, without a swarm: what goes in comes out of the MCAP file, as documented."""

import io
import json

import numpy as np
from mcap.reader import make_reader

from coopsense.broker_sim.foxglove_view import SwarmScene
from coopsense.broker_sim.recorder import METADATA, WIRE_ENCODING, Recorder, snapshot_topic
from coopsense.protocol.codec import encode
from coopsense.protocol.jsonform import from_doc
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import HistoryReply, MapReply, WorldState, f64, i32, i64
from coopsense.protocol.scenario import Scenario

SC = Scenario.model_validate(
    {"sensors": {"count": 3}, "grid": {"cells_x": 4, "cells_y": 3}, "ticks": 2}
)
KEYS = Keys("rec")
COUNTER_SCHEMA = {"title": "coopsense.WatchSnapshot", "type": "object"}
T0 = 1_700_000_000_000_000_000


def state(tick: int, final: bool = False) -> WorldState:
    q = f64(np.arange(6, dtype=float).reshape(3, 2) + tick)
    return WorldState(tick=tick, ids=i32([0, 1, 2]), q=q, final=final)


def map_reply(source: str) -> MapReply:
    est = f64(np.arange(12, dtype=float).reshape(1, 12))
    known = f64((np.arange(12) % 2).reshape(1, 12).astype(float))
    return MapReply(
        source=source, tick=1, variants=["stream"], estimate=est, confidence=est, known=known
    )


def history() -> HistoryReply:
    return HistoryReply(
        ticks=2,
        n=3,
        dims=2,
        trajectory=f64(np.zeros((3, 6))),
        leader=f64(np.ones((2, 2))),
        late=i64([0, 0, 0]),
        alive=np.ones((2, 3), dtype="<u1"),
        wall_seconds=1.0,
    )


def recorded() -> tuple[bytes, Recorder]:
    out = io.BytesIO()
    rec = Recorder(out, SC, "rec", T0)
    tick_batch = b"CS\x02\x06" + bytes(range(60))  # the recorder never parses the hot path
    assert rec.sample(KEYS.tick("0-1"), tick_batch, T0 + 1)
    assert rec.sample(KEYS.tx("2"), b"CS\x02\x06frames", T0 + 2)
    assert rec.sample(KEYS.world_state, encode(state(0)), T0 + 3)
    assert rec.sample(KEYS.world_state, encode(state(1, final=True)), T0 + 4)
    rec.decision(1, 2, {2: [0, 1], 0: [1]}, T0 + 5)
    assert not rec.sample("coopsense/other/world/state", encode(state(0)), T0 + 6)
    assert not rec.sample(KEYS.fault, b"CS\x01\x0cgarbage", T0 + 7)  # does not decode
    rec.message(KEYS.agent_map(1), map_reply("sensor/1"), T0 + 8)
    rec.message(KEYS.fusion_map, map_reply("fusion"), T0 + 8)
    rec.message(KEYS.world_history, history(), T0 + 9)
    rec.message(snapshot_topic(KEYS, 0), map_reply("sensor/0"), T0 + 10)
    rec.foxglove_json("foxglove/counters", COUNTER_SCHEMA, {"n": 3}, T0 + 11)
    rec.finish()
    return out.getvalue(), rec


def messages(data: bytes) -> dict[str, list[tuple[str, str, str, int, bytes]]]:
    """topic -> [(family, encoding, schema name, log time, data)]"""
    got: dict[str, list[tuple[str, str, str, int, bytes]]] = {}
    for schema, channel, msg in make_reader(io.BytesIO(data)).iter_messages():
        name = schema.name if schema is not None else ""
        row = (channel.metadata["family"], channel.message_encoding, name, msg.log_time, msg.data)
        got.setdefault(channel.topic, []).append(row)
    return got


def test_the_hot_path_is_recorded_as_the_very_bytes_on_a_channel_per_key() -> None:
    data, _ = recorded()
    got = messages(data)
    family, encoding, schema, at, raw = got[KEYS.tick("0-1")][0]
    assert (family, encoding, schema, at) == ("world/tick/*", WIRE_ENCODING, "", T0 + 1)
    assert raw == b"CS\x02\x06" + bytes(range(60))
    assert got[KEYS.tx("2")][0][0] == "radio/tx/*"
    assert got[KEYS.tx("2")][0][4] == b"CS\x02\x06frames"


def test_control_messages_are_json_documents_of_their_schema() -> None:
    data, rec = recorded()
    got = messages(data)
    docs = [json.loads(row[4]) for row in got[KEYS.world_state]]
    back = [encode(from_doc(d, WorldState)) for d in docs]
    assert back == [encode(state(0)), encode(state(1, final=True))]
    assert got[KEYS.world_state][0][1:3] == ("json", "coopsense.WorldState")
    reply = got[KEYS.agent_map(1)][0]
    assert reply[:3] == ("agent/*/map", "json", "coopsense.MapReply")
    assert encode(from_doc(json.loads(reply[4]), MapReply)) == encode(map_reply("sensor/1"))
    assert rec.skipped == 1  # the garbage fault; the other swarm's key is not counted
    assert "coopsense/other/world/state" not in got


def test_the_scenario_comes_first_and_the_metadata_names_the_swarm() -> None:
    data, _ = recorded()
    reader = make_reader(io.BytesIO(data))
    first = next(iter(reader.iter_messages(log_time_order=True)))
    assert first[1].topic == f"{KEYS.prefix}/scenario"
    assert Scenario.model_validate(json.loads(first[2].data)) == SC
    meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta[METADATA]["swarm"] == "rec"


def test_a_decision_lists_each_receiver_with_the_senders_it_heard() -> None:
    data, _ = recorded()
    (row,) = messages(data)[f"{KEYS.prefix}/radio/decisions"]
    assert json.loads(row[4]) == {
        "tick": 1,
        "round": 2,
        "receivers": [0, 2],
        "senders": [[1], [0, 1]],
    }


def test_foxglove_gets_scenes_and_grids_with_its_own_schemas() -> None:
    data, _ = recorded()
    got = messages(data)
    for topic in ("foxglove/sensors", "foxglove/links", "foxglove/leader"):
        scenes = got[f"{KEYS.prefix}/{topic}"]
        assert [(r[1], r[2]) for r in scenes] == [("protobuf", "foxglove.SceneUpdate")] * 2
        assert [r[3] for r in scenes] == [T0 + 3, T0 + 4]  # at each tick's world state
    for topic in (
        "foxglove/maps/stream/sensor/1",
        "foxglove/maps/centralized",
        "foxglove/maps/truth",
        "foxglove/maps/shown",  # the snapshot's answer map
    ):
        (row,) = got[f"{KEYS.prefix}/{topic}"]
        assert (row[1], row[2]) == ("protobuf", "foxglove.Grid")
    # the grid carries the map's float64s as they are, NaN where the sensor knows nothing
    (grid,) = got[f"{KEYS.prefix}/foxglove/maps/stream/sensor/1"]
    assert grid[0] == "foxglove/maps/stream/sensor/*"
    expected = np.where(np.arange(12) % 2 > 0, np.arange(12.0), np.nan).tobytes()
    assert expected in grid[4]


def test_the_scenes_are_the_live_views_own() -> None:
    """What a recording shows of a world state is what the live view serves of it: the same
    bytes, made by the same SwarmScene."""
    got = messages(recorded()[0])
    scene = SwarmScene(SC)
    for k, (topic, build) in enumerate(
        [
            ("foxglove/sensors", scene.sensors),
            ("foxglove/links", scene.links),
        ]
    ):
        rows = got[f"{KEYS.prefix}/{topic}"]
        assert rows[0][4] == build(state(0), T0 + 3).data, k
    (shown,) = got[f"{KEYS.prefix}/foxglove/maps/shown"]
    assert shown[4] == scene.shown(map_reply("sensor/0"), "stream", T0 + 10).data
    (counters,) = got[f"{KEYS.prefix}/foxglove/counters"]
    assert counters[1:4] == ("json", "coopsense.WatchSnapshot", T0 + 11)
    assert json.loads(counters[4]) == {"n": 3}


def test_the_count_is_of_every_message_written() -> None:
    data, rec = recorded()
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    assert summary.statistics is not None
    assert summary.statistics.message_count == rec.messages
