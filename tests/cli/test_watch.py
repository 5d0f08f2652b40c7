"""`coopsense watch` against a real small swarm over Zenoh, and against one that misbehaves.

The swarm is started as a user would by hand: a router, then `coopsense world` and two
`coopsense agents` processes. It runs a short mission and keeps serving queries until it gets
a Stop; every process is stopped and reaped at the end of the module, failure or not.
`running_swarm` is shared with tests/cli/test_map_fetch.py.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import os
import select
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rich.console import Console
from typer.testing import CliRunner

from coopsense.cli.app import app
from coopsense.cli.snapshot import Replies, Snapshot, build_snapshot, pick_variant
from coopsense.cli.watch import render
from coopsense.protocol.bus import Bus, BusConfig, Inbox, IncomingQuery, Router, free_tcp_endpoint
from coopsense.protocol.codec import decode, encode
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import HistoryReply, MapReply, RadioStats, Stop, f64
from coopsense.protocol.scenario import Scenario
from tests.conftest import OpenClient
from tests.processes import spawn

# Small and quick: 4 sensors on a 9 x 7 grid, a 40-tick mission of a second or two; every map
# runs, so that the commands have variants to choose among.
SMALL: dict[str, Any] = {
    "seed": 3,
    "ticks": 40,
    "sensors": {"count": 4, "start_corner": [-3.0, -3.0]},
    "grid": {"x_min": -3, "x_max": 3, "y_min": -3, "y_max": 3, "cells_x": 9, "cells_y": 7},
    "consensus": {"maps": "all"},
}
START = 90.0  # seconds for the processes to start and the mission to finish
WAIT = 30.0  # bound on one command against a live swarm


@dataclass(frozen=True)
class LiveSwarm:
    endpoint: str
    scenario_file: Path
    scenario: Scenario
    swarm: str

    @property
    def last_tick(self) -> int:
        """The mission's last tick, the one every part has finished."""
        assert self.scenario.ticks is not None
        return self.scenario.ticks - 1

    @property
    def args(self) -> list[str]:
        """The options every command needs to find this swarm."""
        return ["-e", self.endpoint, "--scenario", str(self.scenario_file), "--swarm", self.swarm]


def _reap(procs: list[subprocess.Popen[bytes]], grace: float) -> None:
    """Wait `grace` seconds for them to exit, then SIGTERM, then SIGKILL."""
    for step in ("wait", "terminate", "kill"):
        for proc in procs:
            if proc.poll() is None and step == "terminate":
                proc.terminate()
            elif proc.poll() is None and step == "kill":
                proc.kill()
        deadline = time.monotonic() + grace
        for proc in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        if all(p.poll() is not None for p in procs):
            return


async def _until_serving(
    endpoint: str, sc: Scenario, swarm: str, procs: list[subprocess.Popen[bytes]]
) -> None:
    """Until the mission is over and every sensor has fused its last tick."""
    keys = Keys(swarm)
    last = (sc.ticks or 0) - 1
    async with await Bus.open(BusConfig(mode="client", connect=[endpoint])) as bus:
        async with asyncio.timeout(START):
            while True:
                for proc in procs:
                    if proc.poll() is not None:
                        raise RuntimeError(f"{proc.args!r} exited with {proc.returncode}")
                history = await bus.get(keys.world_history, timeout=2.0)
                maps = await bus.get(keys.agent_map("*"), timeout=2.0)
                done = bool(history) and decode(history[0].payload, HistoryReply).ticks == sc.ticks
                ticks = [decode(r.payload, MapReply).tick for r in maps]
                if done and len(ticks) == sc.sensors.count and min(ticks) >= last:
                    return
                await asyncio.sleep(0.1)


async def _stop(endpoint: str, swarm: str) -> None:
    async with await Bus.open(BusConfig(mode="client", connect=[endpoint])) as bus:
        pub = bus.publisher(Keys(swarm).stop)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(pub.wait_matched(), 2.0)
        for _ in range(3):  # a first put may be lost; a second Stop is harmless
            pub.put(encode(Stop(reason="test over")))
            await asyncio.sleep(0.05)


@contextlib.contextmanager
def running_swarm(folder: Path, swarm: str) -> Iterator[LiveSwarm]:
    """A router in this process, the world and two batches of sensors in children."""
    sc = Scenario.model_validate(SMALL)
    scenario_file = folder / "small.json"
    scenario_file.write_text(json.dumps(SMALL))
    with Router() as router:
        live = LiveSwarm(router.endpoint, scenario_file, sc, swarm)
        procs: list[subprocess.Popen[bytes]] = []
        try:
            procs.append(spawn(["world", *live.args], folder / "world.log"))
            procs.append(spawn(["agents", "--ids", "0-1", *live.args], folder / "a.log"))
            procs.append(spawn(["agents", "--ids", "2-3", *live.args], folder / "b.log"))
            try:
                asyncio.run(_until_serving(router.endpoint, sc, swarm, procs))
            except (RuntimeError, TimeoutError) as err:
                logs = "\n".join(p.read_text() for p in sorted(folder.glob("*.log")))
                raise RuntimeError(f"the swarm did not come up: {err!r}\n{logs}") from None
            yield live
        finally:
            with contextlib.suppress(Exception):
                asyncio.run(asyncio.wait_for(_stop(router.endpoint, swarm), 10.0))
            _reap(procs, grace=10.0)
            assert all(p.poll() is not None for p in procs), "a swarm process outlived the test"


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveSwarm]:
    with running_swarm(tmp_path_factory.mktemp("watch"), "watched") as swarm:
        yield swarm


def invoke(args: list[str]) -> Any:
    return CliRunner().invoke(app, args)


# -- against the live swarm -----------------------------------------------------------------


def test_once_json_lists_every_sensor_alive_with_its_counts(live: LiveSwarm) -> None:
    result = invoke(["watch", *live.args, "--once", "--json"])
    assert result.exit_code == 0, result.output
    assert result.stdout.count("\n") == 1  # one line per refresh, as its help says
    snap = json.loads(result.stdout)
    n = live.scenario.sensors.count
    assert snap["swarm"] == "watched"
    assert snap["n"] == n
    assert snap["parts"] == {"world": True, "radio": True, "fusion": True}
    assert snap["malformed"] == {}
    assert snap["fusion"]["tick"] == live.last_tick
    assert snap["fusion"]["known_cells"] > 0
    assert snap["variant"] in ("stream", "ratio-weighted")  # the scenario's default filter
    rows = snap["sensors"]
    assert [r["id"] for r in rows] == list(range(n))
    for r in rows:
        assert r["alive"] is True
        assert r["tick"] == live.last_tick
        assert r["frames_in"] > 0
        assert r["frames_out"] > 0
        assert r["dropped"] == 0  # no loss model in this scenario
        assert r["refused"] >= 0
        assert 0 < r["known"] <= 1
        assert r["map_error"] >= 0
        assert r["disagreement"] >= 0
        # a lossless flock this small agrees with the centre to well within the field's range
        assert r["map_error"] < 1.0


def test_once_prints_a_table_with_a_row_per_sensor(live: LiveSwarm) -> None:
    result = invoke(["watch", *live.args, "--once"])
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "swarm watched" in out
    assert "map err" in out
    assert "world up, radio up, fusion up" in out
    assert out.count("alive") == 1 + live.scenario.sensors.count  # the header, then each row


def test_the_live_view_refreshes_until_ctrl_c(live: LiveSwarm) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "coopsense", "watch", *live.args, "--interval", "0.2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="100"),
    )
    try:
        assert proc.stdout is not None
        fd, printed = proc.stdout.fileno(), b""
        deadline = time.monotonic() + WAIT
        # on a pipe every refresh is printed after the last: wait for the third table
        while printed.count(b"swarm watched") < 3:
            remaining = deadline - time.monotonic()
            ready, _, _ = select.select([fd], [], [], max(remaining, 0))
            chunk = os.read(fd, 65536) if ready else b""
            if not chunk:
                break
            printed += chunk
        assert printed.count(b"swarm watched") >= 3, printed.decode(errors="replace")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=WAIT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err


def test_a_swarm_name_nobody_answers_exits_1(live: LiveSwarm) -> None:
    args = ["-e", live.endpoint, "--scenario", str(live.scenario_file), "--swarm", "nobody"]
    result = invoke(["watch", *args, "--once", "--timeout", "0.5"])
    assert result.exit_code == 1
    assert "no part of swarm 'nobody' answered" in result.stderr


# -- without a swarm ----------------------------------------------------------------------


def test_an_unreachable_router_exits_1() -> None:
    result = invoke(["watch", "-e", free_tcp_endpoint(), "--once"])
    assert result.exit_code == 1
    assert "cannot reach the swarm" in result.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--interval", "0"], "--interval"),
        (["--timeout", "-1"], "--timeout"),
        (["--swarm", "a/b"], "swarm name"),
        (["--scenario", "/nonexistent.toml"], "cannot read"),
        (["-e", "nonsense"], "-e/--connect: endpoint 'nonsense'"),
        (["--interval", "soon"], "Invalid value"),
    ],
)
def test_bad_options_exit_2(args: list[str], message: str) -> None:
    result = invoke(["watch", "--once", *args])
    assert result.exit_code == 2
    assert message in result.stderr


@pytest.mark.asyncio
async def test_malformed_replies_are_counted_and_skipped(
    open_client: OpenClient, router_endpoint: str, tmp_path: Path
) -> None:
    """Sensors 0-2 hold tokens; 0 answers garbage, 1 a map of another grid, 2 a good map;
    the radio's counts are for another swarm size. The watcher shows what it can."""
    sc = Scenario.model_validate({**SMALL, "sensors": {"count": 3}})
    scenario_file = tmp_path / "s.json"
    scenario_file.write_text(json.dumps(sc.model_dump(mode="json")))
    keys = Keys("fake")
    bus = await open_client()
    c = sc.grid.n_cells
    good = reply_of("sensor/2", {"ratio-weighted": np.arange(c, dtype=float)}, tick=7)
    good = good.model_copy(update={"counts": {"frames-in": 5, "stale-tick": 2, "neighbours": 1}})
    answers = {
        keys.agent_map(0): b"not a coopsense message at all",
        keys.agent_map(1): encode(reply_of("sensor/1", {"ratio-weighted": np.zeros(c + 1)})),
        keys.agent_map(2): encode(good),
        keys.fusion_map: encode(reply_of("fusion", {"centralized": np.arange(c, dtype=float)})),
        keys.radio_stats: encode(
            RadioStats(
                sent=np.zeros(5, "<i8"),
                delivered=np.zeros(5, "<i8"),
                dropped=np.zeros(5, "<i8"),
                rejected={},
            )
        ),
    }
    servers = [
        asyncio.create_task(_answer(bus.queryable(key), data)) for key, data in answers.items()
    ]
    for i in range(3):
        bus.token(keys.alive("sensor", i))
    await _until_visible(await open_client(), keys, list(answers), 3)
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "coopsense",
        "watch",
        "-e",
        router_endpoint,
        "--scenario",
        str(scenario_file),
        "--swarm",
        "fake",
        "--once",
        "--json",
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    try:
        out, err = await asyncio.wait_for(proc.communicate(), WAIT)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        for task in servers:
            task.cancel()
        await asyncio.gather(*servers, return_exceptions=True)
    assert proc.returncode == 0, err.decode()
    snap = json.loads(out)
    assert snap["malformed"] == {"bad-magic": 1, "wrong-grid": 1, "wrong-swarm-size": 1}
    assert snap["parts"] == {"world": False, "radio": False, "fusion": False}
    rows = snap["sensors"]
    assert [r["alive"] for r in rows] == [True, True, True]
    assert rows[0]["tick"] is None
    assert rows[1]["map_error"] is None
    assert rows[2]["tick"] == 7
    assert rows[2]["frames_in"] == 5
    assert rows[2]["neighbours"] == 1
    assert rows[2]["refused"] == 2
    assert rows[2]["dropped"] is None  # the radio's counts were refused
    assert rows[2]["map_error"] == 0.0  # its map is the centre's
    assert rows[2]["disagreement"] == 0.0  # and the only good one


async def _answer(queries: Inbox[IncomingQuery], data: bytes) -> None:
    query: IncomingQuery
    async for query in queries:
        query.reply(data)


async def _until_visible(other: Bus, keys: Keys, queried: list[str], sensors: int) -> None:
    """Until another session sees every queryable answer and every sensor's token."""
    tokens = other.watch_liveliness(keys.alive("sensor", "*"))
    seen: set[str] = set()
    async with asyncio.timeout(WAIT):
        for key in queried:
            while True:
                if await other.get(key, timeout=1.0):
                    break
                await asyncio.sleep(0.02)
        while len(seen) < sensors:
            seen |= {ev.key for ev in await tokens.get_batch() if ev.alive}


# -- the snapshot and its table, as pure functions ------------------------------------------


def reply_of(source: str, maps: dict[str, Any], tick: int = 0) -> MapReply:
    """A MapReply whose maps are NaN where unknown, confidence 1 where known."""
    est = np.vstack([np.asarray(m, dtype=float) for m in maps.values()])
    known = ~np.isnan(est)
    return MapReply(
        source=source,
        tick=tick,
        variants=list(maps),
        estimate=f64(np.where(known, est, 0.0)),
        confidence=f64(known),
        known=f64(known),
    )


def test_the_variant_is_the_scenarios_default_filter_else_the_first() -> None:
    def default(filt: str) -> Scenario:
        return Scenario.model_validate({"consensus": {"maps": "all", "default_variant": filt}})

    have = ["design1-weighted", "ratio-weighted", "ratio-normal", "stream"]
    assert pick_variant(default("ratio"), have) == "ratio-weighted"
    assert pick_variant(default("stream"), have) == "stream"  # no temporal update: bare name
    assert pick_variant(default("design2"), have) == "design1-weighted"
    assert pick_variant(default("ratio"), []) is None


def test_map_error_and_disagreement_follow_their_definitions() -> None:
    sc = Scenario.model_validate(
        {**SMALL, "sensors": {"count": 3}, "consensus": {"maps": "all", "default_variant": "ratio"}}
    )
    c = sc.grid.n_cells
    centre = np.full(c, np.nan)
    centre[:4] = [1.0, 2.0, 3.0, 4.0]
    a = np.full(c, np.nan)
    a[:3] = [1.0, 2.0, 5.0]  # cell 2 off by 2, cell 3 unknown (counts as 0, so off by 4)
    b = np.full(c, np.nan)
    b[:3] = [3.0, 2.0, 1.0]
    replies = Replies(
        maps={
            0: reply_of("sensor/0", {"design1-weighted": b, "ratio-weighted": a}),
            1: reply_of("sensor/1", {"design1-weighted": a, "ratio-weighted": b}),
        },
        fusion=reply_of("fusion", {"centralized": centre}),
        radio=RadioStats(
            sent=np.zeros(3, "<i8"),
            delivered=np.zeros(3, "<i8"),
            dropped=np.array([4, 0, 1], "<i8"),
            rejected={},
        ),
    )
    snap = build_snapshot(sc, "s", replies, {"sensor/0", "sensor/2", "fusion/0"})
    assert snap.variant == "ratio-weighted"  # the scenario's default filter, weighted update
    r0, r1, r2 = snap.rows
    assert r0.map_error == pytest.approx(np.sqrt((0 + 0 + 4 + 16) / 4))
    assert r0.known == pytest.approx(0.75)
    # the mean map is [2, 2, 3]: sensor 0 is off by [1, 0, 2], sensor 1 by [1, 0, 2]
    assert r0.disagreement == pytest.approx(np.sqrt(5 / 3))
    assert r1.disagreement == pytest.approx(np.sqrt(5 / 3))
    assert (r0.alive, r1.alive, r2.alive) == (True, False, True)
    assert r0.dropped == 4
    assert r2 == type(r2)(id=2, alive=True)  # a token, no reply: alive, nothing else
    assert snap.parts == {"world": False, "radio": False, "fusion": True}
    assert snap.fusion_known == 4


def test_the_table_shows_dashes_for_a_sensor_that_did_not_answer() -> None:
    sc = Scenario.model_validate({**SMALL, "sensors": {"count": 2}})
    snap: Snapshot = build_snapshot(
        sc, "s", Replies(malformed=Counter({"wrong-grid": 2})), {"sensor/1"}
    )
    console = Console(width=100, record=True, file=io.StringIO())
    console.print(render(snap))
    text = console.export_text()
    lines = [ln.split() for ln in text.splitlines() if ln.strip()[:1].isdigit()]
    assert lines[0][:3] == ["0", "gone", "-"]
    assert lines[1][:3] == ["1", "alive", "-"]
    assert set(lines[1][2:]) == {"-"}
    caption = " ".join(text.split())
    assert "2 malformed replies skipped (wrong-grid 2)" in caption
    assert "is --scenario the one the swarm runs?" in caption
