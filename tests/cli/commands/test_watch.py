"""`coopsense watch` against a real small swarm over Zenoh, and against one that misbehaves.

The swarm (`tests.swarms.running_swarm`) is started as a user would by hand.
"""

from __future__ import annotations

import asyncio
import json
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray
from typer.testing import CliRunner

from coopsense.cli.app import app
from coopsense.protocol.bus import Bus, BusConfig, Inbox, IncomingQuery, free_tcp_endpoint
from coopsense.protocol.codec import decode, encode
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import MapReply, RadioStats
from coopsense.protocol.scenario import Scenario
from tests.conftest import OpenClient
from tests.swarms import SMALL, WAIT, LiveSwarm, reply_of, running_swarm


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveSwarm]:
    with running_swarm(tmp_path_factory.mktemp("watch"), "watched") as swarm:
        yield swarm


def invoke(args: list[str]) -> Any:
    return CliRunner().invoke(app, args)


# -- against the live swarm -----------------------------------------------------------------


@pytest.mark.slow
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
    # the figures, worked out here from what the swarm (done, idle) answers us
    maps, centre, counts = asyncio.run(answers(live, snap["variant"]))
    seen = ~np.isnan(centre)
    known = ~np.isnan(maps)
    mean = np.where(known, maps, 0.0).sum(axis=0) / np.maximum(known.sum(axis=0), 1)
    for r in rows:
        i = r["id"]
        assert r["alive"] is True
        assert r["tick"] == live.last_tick
        assert r["frames_in"] == counts[i]["frames-in"] > 0
        assert r["frames_out"] == counts[i]["frames-out"] > 0
        assert r["dropped"] == 0  # no loss model in this scenario
        assert r["channel"] == 0  # nor a bound on the channel
        assert r["bytes_out"] > 100 * r["frames_out"]  # frames of a few hundred bytes and more
        refused = sum(v for k, v in counts[i].items() if k.startswith(("stale-", "rejected-")))
        assert r["refused"] == refused
        assert r["known"] == pytest.approx(known[i, seen].mean(), abs=1e-12)
        assert 0 < r["known"] <= 1
        error = np.sqrt(np.mean((np.nan_to_num(maps[i, seen]) - centre[seen]) ** 2))
        assert r["map_error"] == pytest.approx(error, rel=1e-9, abs=1e-12)
        apart = np.sqrt(np.mean((maps[i, known[i]] - mean[known[i]]) ** 2))
        assert r["disagreement"] == pytest.approx(apart, rel=1e-9, abs=1e-12)
        # a lossless flock this small agrees with the centre to well within the field's range
        assert r["map_error"] < 1.0


async def answers(
    live: LiveSwarm, variant: str
) -> tuple[NDArray[np.float64], NDArray[np.float64], list[dict[str, int]]]:
    """The sensors' maps of `variant` (NaN where unknown), the centre's map and the sensors'
    counts, as the swarm answers them."""
    keys = Keys(live.swarm)
    n, cells = live.scenario.sensors.count, live.scenario.grid.n_cells
    maps, counts = np.full((n, cells), np.nan), [dict[str, int]() for _ in range(n)]
    async with await Bus.open(BusConfig(mode="client", connect=[live.endpoint])) as bus:
        for _ in range(3):  # a loaded machine may leave a reply out: ask again (bounded)
            for reply in await bus.get(keys.agent_map("*"), timeout=WAIT):
                msg = decode(reply.payload, MapReply)
                i = keys.sensor_of(reply.key)
                row = msg.variants.index(variant)
                maps[i] = np.where(msg.known[row] > 0, msg.estimate[row], np.nan)
                counts[i] = dict(msg.counts)
            if all(counts):
                break
        (fusion,) = await bus.get(keys.fusion_map, timeout=WAIT)
    assert all(counts), counts  # every sensor answered us
    centre = decode(fusion.payload, MapReply)
    return maps, np.where(centre.known[0] > 0, centre.estimate[0], np.nan), counts


@pytest.mark.slow
def test_without_a_scenario_it_learns_the_swarms_and_lists_its_sensors(live: LiveSwarm) -> None:
    result = invoke(["watch", "-e", live.endpoint, "--swarm", live.swarm, "--once", "--json"])
    assert result.exit_code == 0, result.output
    snap = json.loads(result.stdout)
    assert snap["n"] == live.scenario.sensors.count  # not the paper's 20
    assert [r["id"] for r in snap["sensors"]] == list(range(live.scenario.sensors.count))
    assert snap["malformed"] == {}


@pytest.mark.slow
def test_a_scenario_that_disagrees_with_the_swarms_is_named(
    live: LiveSwarm, tmp_path: Path
) -> None:
    other = tmp_path / "other.json"
    other.write_text(json.dumps({**SMALL, "sensors": {**SMALL["sensors"], "count": 8}}))
    args = ["-e", live.endpoint, "--swarm", live.swarm, "--scenario", str(other), "--once"]
    result = invoke(["watch", *args])
    assert result.exit_code == 2
    assert result.stderr == (
        f"coopsense: --scenario {other}: sensors.count is 8 there, but swarm watched runs "
        "sensors.count = 4 (leave it out: the swarm says its scenario)\n"
    )


@pytest.mark.slow
def test_once_prints_a_table_with_a_row_per_sensor(live: LiveSwarm) -> None:
    result = invoke(["watch", *live.args, "--once"])
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "swarm watched" in out
    assert "map err" in out
    assert "world up, radio up, fusion up" in out
    assert out.count("alive") == 1 + live.scenario.sensors.count  # the header, then each row


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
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
                sent_bytes=np.zeros(5, "<i8"),
                delivered=np.zeros(5, "<i8"),
                dropped=np.zeros(5, "<i8"),
                channel=np.zeros(5, "<i8"),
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
