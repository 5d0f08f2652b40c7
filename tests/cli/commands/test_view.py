"""`coopsense view` against a live swarm over real Zenoh on loopback, through a real WebSocket
client speaking Foxglove's protocol (subprotocol `foxglove.sdk.v1`), as the Foxglove app does.

The slow tests share one recorded session (`session`, about 15 s): a router, `coopsense view`
started before the swarm (it waits for the world to say its scenario; no `--scenario` is given
to it), a client that subscribes first only to the channels that need no query, then to the
maps and counters, then disconnects; the swarm (the world and two batches, 4 sensors, a
80-tick lockstep mission) runs meanwhile; after the mission a second client connects late,
chooses sensor 2 from the Parameters panel's parameters and takes its map. A spy queryable on
the keys the viewer may query counts every query the swarm gets; a witness client subscribed
to the truth alone (which needs no query) counts the viewer's rounds, one grid a round.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import math
import re
import signal
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
import pytest
import websockets
from jsonschema import Draft202012Validator
from typer.testing import CliRunner
from websockets.asyncio.client import ClientConnection
from websockets.typing import Subprotocol

import coopsense
from coopsense.cli.app import app
from coopsense.cli.mission.view import viewer_beside
from coopsense.cli.mission.view_server import Channels, Choice
from coopsense.protocol.bus import Bus, BusConfig, IncomingQuery, Router, free_tcp_endpoint
from coopsense.protocol.codec import decode, encode
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import HistoryReply, MapReply, Stop, WorldState
from coopsense.protocol.scenario import Scenario
from tests.foxglove_support import MessageData, metadata
from tests.foxglove_support import decode as decode_pb
from tests.processes import log_line, spawn
from tests.swarms import SMALL, WAIT

SWARM = "viewed"
VIEWED: dict[str, Any] = {k: v for k, v in SMALL.items() if k != "consensus"} | {"ticks": 80}
SC = Scenario.model_validate(VIEWED)
LAST = 79
FIRST_PHASE, DISCONNECT = 20, 45  # ticks: only query-free channels until; the client leaves
ROUNDS = 4  # the viewer's rounds (every --interval) a phase lasts at least
FREE = ("sensors", "links", "leader", "maps/truth")  # channels that need no query
QUERIED = ("maps/shown", "maps/centralized", "counters")
SHOWN_AGENT = 2


def topic(rest: str) -> str:
    return f"coopsense/{SWARM}/foxglove/{rest}"


@dataclass
class Heard:
    """What one WebSocket client heard: the channels advertised, and each message (channel
    topic, log time, bytes) in order of arrival."""

    ws: ClientConnection
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    messages: list[tuple[str, int, bytes]] = field(default_factory=list)
    texts: list[dict[str, Any]] = field(default_factory=list)
    subscriptions: dict[int, str] = field(default_factory=dict)
    changed: asyncio.Event = field(default_factory=asyncio.Event)
    task: asyncio.Task[None] | None = None

    async def listen(self) -> None:
        with contextlib.suppress(websockets.ConnectionClosed):
            async for frame in self.ws:
                if isinstance(frame, bytes):
                    m = MessageData.parse(frame)
                    self.messages.append((self.subscriptions[m.subscription], m.log_time, m.data))
                else:
                    doc = json.loads(frame)
                    self.texts.append(doc)
                    if doc["op"] == "advertise":
                        self.channels |= {c["topic"]: c for c in doc["channels"]}
                self.changed.set()

    async def until(self, check: Any) -> None:
        """Wait (bounded by the caller) until `check()` holds."""
        while not check():
            self.changed.clear()
            await self.changed.wait()

    async def subscribe(self, *rests: str) -> None:
        subs = []
        for rest in rests:
            cid = self.channels[topic(rest)]["id"]
            self.subscriptions[cid] = topic(rest)  # the channel id doubles as subscription id
            subs.append({"id": cid, "channelId": cid})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def of(self, rest: str) -> list[tuple[int, bytes]]:
        return [(t, d) for name, t, d in self.messages if name == topic(rest)]


@dataclass
class Session:
    """What the session recorded (see the module docstring)."""

    states: dict[int, WorldState]
    first: Heard
    late: Heard
    queries: dict[str, int]  # the spy's counts at each phase's end
    rounds: dict[str, int]  # the witness's truth grids at each phase's end
    old_protocol_status: int
    map_file: dict[str, Any]
    history: HistoryReply
    final_maps: dict[int, MapReply]
    view_log: str


class Spy:
    """A queryable on every key the viewer may query: counts the queries, answers none."""

    def __init__(self, bus: Bus, keys: Keys) -> None:
        self.count = 0
        self.inboxes = [
            bus.queryable(k) for k in (keys.agent_map("*"), keys.fusion_map, keys.radio_stats)
        ]
        self.tasks = [asyncio.create_task(self._count(i)) for i in self.inboxes]

    async def _count(self, inbox: Any) -> None:
        query: IncomingQuery
        async for query in inbox:
            self.count += 1
            query.drop()

    def close(self) -> None:
        for inbox in self.inboxes:
            inbox.close()


async def _tick_reached(states: Any, got: dict[int, WorldState], tick: int) -> None:
    while max(got, default=-1) < tick:
        for item in await states.get_batch():
            s = decode(item.payload, WorldState)
            got.setdefault(s.tick, s)


async def _final_maps(bus: Bus, keys: Keys) -> dict[int, MapReply]:
    """Every sensor's maps once each has fused the last tick."""
    while True:
        maps = {
            keys.sensor_of(r.key): decode(r.payload, MapReply)
            for r in await bus.get(keys.agent_map("*"), timeout=2.0)
        }
        if len(maps) == SC.sensors.count and min(m.tick for m in maps.values()) >= LAST:
            return maps
        await asyncio.sleep(0.1)


async def _connect(port: int) -> Heard:
    ws = await websockets.connect(
        f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol("foxglove.sdk.v1")], max_size=None
    )
    heard = Heard(ws)
    heard.task = asyncio.create_task(heard.listen())
    return heard


async def _record(folder: Path) -> Session:
    scenario_file = folder / "viewed.json"
    scenario_file.write_text(json.dumps(VIEWED))
    keys = Keys(SWARM)
    procs: list[subprocess.Popen[bytes]] = []
    with Router() as router:
        ep = router.endpoint
        common = ["-e", ep, "--swarm", SWARM]
        view_log = folder / "view.log"
        # as `run --view` runs it: `coopsense view` in a process of its own, stopped by Ctrl-C
        beside = viewer_beside(ep, SWARM, "127.0.0.1", 0, view_log, ["--interval", "0.1"])
        viewer = asyncio.create_task(beside)
        try:
            async with (
                asyncio.timeout(4 * WAIT),
                await Bus.open(BusConfig(mode="client", connect=[ep])) as bus,
            ):
                line = await asyncio.to_thread(log_line, view_log, "listening on ws://", WAIT)
                match = re.search(r"ws://127\.0\.0\.1:(\d+)", line)
                assert match is not None, line
                port = int(match[1])
                spy = Spy(bus, keys)
                states = bus.subscribe(keys.world_state, maxlen=100_000)
                got: dict[int, WorldState] = {}
                with pytest.raises(websockets.InvalidStatus) as refused:
                    await websockets.connect(
                        f"ws://127.0.0.1:{port}",
                        subprotocols=[Subprotocol("foxglove.websocket.v1")],
                    )
                first, witness = await _connect(port), await _connect(port)
                await first.until(lambda: any(t["op"] == "serverInfo" for t in first.texts))
                swarm_args = [*common, "--scenario", str(scenario_file)]
                procs.append(spawn(["world", *swarm_args], folder / "world.log"))
                procs.append(spawn(["agents", "--ids", "0-1", *swarm_args], folder / "a.log"))
                procs.append(spawn(["agents", "--ids", "2-3", *swarm_args], folder / "b.log"))
                await first.until(lambda: all(topic(r) in first.channels for r in FREE + QUERIED))
                await witness.until(lambda: topic("maps/truth") in witness.channels)
                await witness.subscribe("maps/truth")
                await first.subscribe(*FREE)

                def rounds() -> int:
                    return len(witness.of("maps/truth"))

                await _tick_reached(states, got, FIRST_PHASE)
                await witness.until(lambda: rounds() >= ROUNDS)
                queries, seen = {"free": spy.count}, {"free": rounds()}
                await first.subscribe(*QUERIED)
                await first.until(lambda: len(first.of("counters")) >= 2)
                await _tick_reached(states, got, DISCONNECT)
                await first.ws.close()  # the close handshake done: the server knows
                queries["at-disconnect"], seen["at-disconnect"] = spy.count, rounds()
                await witness.until(lambda: rounds() >= seen["at-disconnect"] + ROUNDS)
                queries["after"], seen["after"] = spy.count, rounds()
                await _tick_reached(states, got, SC.ticks or 0)  # the final state
                spy.close()
                await witness.ws.close()
                final_maps = await _final_maps(bus, keys)
                late = await _connect(port)
                await late.until(lambda: topic("counters") in late.channels)
                param = {"name": "agent", "value": SHOWN_AGENT}
                await late.ws.send(json.dumps({"op": "setParameters", "parameters": [param]}))
                await late.subscribe("maps/shown", "counters")

                def shown_final() -> bool:
                    docs = [json.loads(d) for _, d in late.of("counters")]
                    return any(
                        d["shown"]["sensor"] == SHOWN_AGENT and d["shown"]["tick"] == LAST
                        for d in docs
                    )

                await late.until(shown_final)
                out = folder / "m.json"
                args = ["map", *common, "--agent", str(SHOWN_AGENT), "--out", str(out)]
                mapped = await asyncio.to_thread(CliRunner().invoke, app, args)
                assert mapped.exit_code == 0, mapped.output
                history = decode(
                    (await bus.get(keys.world_history, timeout=5.0))[0].payload, HistoryReply
                )
                await late.ws.close()
                bus.put(keys.stop, encode(Stop(reason="test over")))
        finally:
            viewer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await viewer  # the viewer stopped and reaped
            for proc in procs:  # every part stops on Ctrl-C (the swarm's, after a Stop, anyway)
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT)
            for proc in procs:
                try:
                    proc.wait(timeout=WAIT)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    return Session(
        got,
        first,
        late,
        queries,
        seen,
        refused.value.response.status_code,
        json.loads(out.read_text()),
        history,
        final_maps,
        view_log.read_text(),
    )


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Session:
    return asyncio.run(_record(tmp_path_factory.mktemp("view")))


# -- against the live swarm -----------------------------------------------------------------


@pytest.mark.slow
def test_only_the_sdk_subprotocol_connects(session: Session) -> None:
    assert session.old_protocol_status == 400  # foxglove.websocket.v1: Foxglove Studio 1.x
    assert session.first.ws.subprotocol == "foxglove.sdk.v1"


@pytest.mark.slow
def test_the_viewer_learns_the_swarms_scenario_from_the_swarm(session: Session) -> None:
    assert "serving swarm viewed (4 sensors)" in session.view_log  # it was given none
    info = next(t for t in session.first.texts if t["op"] == "serverInfo")
    assert "parameters" in info["capabilities"]


@pytest.mark.slow
def test_channels_are_advertised_with_a_recordings_names_and_schemas(session: Session) -> None:
    chans = session.first.channels
    expected = {
        topic(r): ("protobuf", "foxglove.SceneUpdate", "protobuf")
        for r in ("sensors", "links", "leader")
    }
    expected |= {
        topic(f"maps/{r}"): ("protobuf", "foxglove.Grid", "protobuf")
        for r in ("truth", "centralized", "shown")
    }
    expected[topic("counters")] = ("json", "coopsense.WatchSnapshot", "jsonschema")
    got = {t: (c["encoding"], c["schemaName"], c["schemaEncoding"]) for t, c in chans.items()}
    assert got == expected


@pytest.mark.slow
def test_every_message_decodes_under_its_channels_schema(session: Session) -> None:
    chans = session.first.channels
    seen = set()
    for name, _, data in session.first.messages + session.late.messages:
        chan = chans[name]
        if chan["encoding"] == "json":
            Draft202012Validator(json.loads(chan["schema"])).validate(json.loads(data))
        else:
            msg = decode_pb(chan["schemaName"], base64.b64decode(chan["schema"]), data)
            assert msg.ByteSize() == len(data)  # every byte is a field of the schema's
        seen.add(name)
    assert seen == set(chans)  # every channel had messages


@pytest.mark.slow
def test_positions_links_and_leader_are_the_worlds(session: Session) -> None:
    chans, states = session.first.channels, session.states
    ds = base64.b64decode(chans[topic("sensors")]["schema"])
    scenes = [decode_pb("foxglove.SceneUpdate", ds, d) for _, d in session.first.of("sensors")]
    assert len(scenes) >= 20
    for scene in scenes:
        tick = int(metadata(scene.entities[0])["tick"])
        state = states[tick]
        drawn = {
            e.id: (e.spheres[0].pose.position.x, e.spheres[0].pose.position.y)
            for e in scene.entities
        }
        assert drawn == {
            f"sensor/{i}": (q[0], q[1]) for i, q in zip(state.ids, state.q, strict=True)
        }
    r = SC.sensors.comm_range
    for _, data in session.first.of("links"):
        (entity,) = decode_pb("foxglove.SceneUpdate", ds, data).entities
        q = [tuple(p) for p in states[int(metadata(entity)["tick"])].q]
        within = {
            frozenset((a, b)) for k, a in enumerate(q) for b in q[k + 1 :] if math.dist(a, b) <= r
        }
        pts = [(p.x, p.y) for p in entity.lines[0].points] if entity.lines else []
        assert {frozenset(pts[k : k + 2]) for k in range(0, len(pts), 2)} == within
    for _, data in session.first.of("leader"):
        (entity,) = decode_pb("foxglove.SceneUpdate", ds, data).entities
        tick = int(metadata(entity)["tick"])
        at = entity.spheres[0].pose.position
        assert (at.x, at.y) == tuple(session.history.leader[tick])  # as the world says


@pytest.mark.slow
def test_the_shown_map_equals_coopsense_map_for_the_same_sensor_and_tick(session: Session) -> None:
    late = session.late
    docs = {t: json.loads(d) for t, d in late.of("counters")}
    grids = dict(late.of("maps/shown"))
    when = next(
        t
        for t, d in docs.items()
        if d["shown"] == {"sensor": SHOWN_AGENT, "variant": "stream", "tick": LAST}
    )
    ds = base64.b64decode(late.channels[topic("maps/shown")]["schema"])
    grid = decode_pb("foxglove.Grid", ds, grids[when])  # logged with its counters
    shown = np.frombuffer(grid.data, dtype="<f8")
    mapped = session.map_file
    assert (mapped["tick"], mapped["variant"]) == (LAST, "stream")
    expected = np.array([np.nan if v is None else v for row in mapped["estimate"] for v in row])
    assert np.array_equal(shown, expected, equal_nan=True)
    assert np.isfinite(shown).sum() > 0


@pytest.mark.slow
def test_channels_that_need_no_query_ask_the_swarm_nothing(session: Session) -> None:
    # scenes and the truth flowed all the while (the viewer's rounds ran), yet not one query
    assert session.rounds["free"] >= ROUNDS
    assert len(session.first.of("sensors")) >= FIRST_PHASE // 2
    assert session.queries["free"] == 0


@pytest.mark.slow
def test_a_client_that_disconnects_stops_the_queries(session: Session) -> None:
    assert session.queries["at-disconnect"] >= 2  # subscribed to the maps, it asked
    assert session.rounds["after"] - session.rounds["at-disconnect"] >= ROUNDS
    # a round already under way when the client left may finish (3 queries: every sensor's
    # maps, the centre's, the radio's counts); none starts after it
    assert session.queries["after"] - session.queries["at-disconnect"] <= 3


@pytest.mark.slow
def test_the_mission_with_a_viewer_equals_the_reference(session: Session) -> None:
    ref = coopsense.simulate(SC)
    for i, reply in session.final_maps.items():
        est = np.where(reply.known[0] > 0, reply.estimate[0], np.nan)
        assert np.array_equal(est, ref.maps["stream"][i], equal_nan=True), i
    assert not session.history.late.any()


# -- without a swarm ----------------------------------------------------------------------


def test_every_sensor_gets_a_channel_per_map_on_request() -> None:
    sc = Scenario.model_validate({**VIEWED, "consensus": {"maps": "stream,ratio"}})
    context = foxglove.Context()
    few = Channels(context, Keys("c"), sc, every=False)
    many = Channels(foxglove.Context(), Keys("c"), sc, every=True)
    maps = ("stream", "ratio-weighted", "ratio-normal")
    per_sensor = {f"foxglove/maps/{m}/sensor/{i}" for m in maps for i in range(4)}
    assert set(many.by_topic) - set(few.by_topic) == per_sensor
    assert not many.any_sensor_wanted()  # nobody subscribed
    few.close()
    many.close()


def test_the_choice_takes_only_what_the_swarm_has() -> None:
    choice = Choice(0, None)
    choice.know(SC)
    Param = foxglove.Parameter
    client: Any = None
    said = choice.on_set_parameters(
        client, [Param("agent", value=3), Param("variant", value="stream")]
    )
    assert {p.name: p.get_value() for p in said} == {"agent": 3, "variant": "stream"}
    said = choice.on_set_parameters(
        client, [Param("agent", value=4), Param("variant", value="ratio-normal")]
    )
    assert {p.name: p.get_value() for p in said} == {"agent": 3, "variant": "stream"}  # kept
    assert (choice.agent, choice.variant) == (3, "stream")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--port", "70000"], "--port 70000: a port is 0 to 65535"),
        (["--interval", "0"], "--interval 0"),
        (["--agent", "-1"], "--agent -1"),
        (["--scenario", "/nonexistent.toml"], "cannot read"),
    ],
)
def test_bad_options_exit_2(args: list[str], message: str) -> None:
    result = CliRunner().invoke(app, ["view", *args])
    assert result.exit_code == 2
    assert message in result.stderr


def test_a_port_in_use_is_one_line_naming_it() -> None:
    other = foxglove.start_server(port=0)  # another viewer holds the port
    try:
        port = other.port
        result = CliRunner().invoke(app, ["view", "-e", free_tcp_endpoint(), "--port", str(port)])
        assert result.exit_code == 1
        said = f"--port {port}: 127.0.0.1:{port} is in use (another viewer, or a Foxglove bridge?)"
        assert result.stderr == f"coopsense: {said}; choose another port\n"
    finally:
        other.stop()


def test_run_view_on_a_port_in_use_starts_nothing(tmp_path: Path) -> None:
    other = foxglove.start_server(port=0)
    try:
        port = other.port
        args = ["run", "--view", "--view-port", str(port), "--out", str(tmp_path), "-q"]
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 1
        assert f"coopsense: --view-port {port}: 127.0.0.1:{port} is in use" in result.stderr
        assert list(tmp_path.iterdir()) == []  # no mission ran
    finally:
        other.stop()
