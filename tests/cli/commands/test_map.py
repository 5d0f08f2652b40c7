"""`coopsense map` against a real small swarm over Zenoh (started as in test_watch)."""

from __future__ import annotations

import asyncio
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from coopsense.cli.app import app
from coopsense.protocol.bus import Bus, BusConfig, IncomingQuery, free_tcp_endpoint
from coopsense.protocol.codec import decode
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import MapReply
from tests.conftest import OpenClient
from tests.swarms import WAIT, LiveSwarm, running_swarm

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveSwarm]:
    with running_swarm(tmp_path_factory.mktemp("map"), "mapped") as swarm:
        yield swarm


def invoke(args: list[str]) -> Any:
    return CliRunner().invoke(app, args)


async def _ask(endpoint: str, key: str) -> MapReply:
    async with await Bus.open(BusConfig(mode="client", connect=[endpoint])) as bus:
        replies = await bus.get(key, timeout=WAIT)
    assert len(replies) == 1
    return decode(replies[0].payload, MapReply)


def ask(live: LiveSwarm, key: str) -> MapReply:
    """A map reply straight from the swarm, to check the command against."""
    return asyncio.run(_ask(live.endpoint, key))


def grid_of(values: list[list[float | None]]) -> np.ndarray[Any, np.dtype[np.float64]]:
    return np.array([[np.nan if v is None else v for v in row] for row in values])


@pytest.mark.slow
def test_json_holds_the_sensors_map_close_to_the_centres(live: LiveSwarm, tmp_path: Path) -> None:
    out = tmp_path / "m.json"
    result = invoke(["map", *live.args, "--agent", "2", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert f"wrote {out}" in result.stdout
    doc = json.loads(out.read_text())
    grid = live.scenario.grid
    assert doc["agent"] == 2
    assert doc["source"] == "sensor/2"
    assert doc["tick"] == live.last_tick
    assert doc["shape"] == [grid.cells_y, grid.cells_x]
    assert doc["grid"]["cells_x"] == grid.cells_x
    estimate, confidence = grid_of(doc["estimate"]), grid_of(doc["confidence"])
    assert estimate.shape == confidence.shape == (grid.cells_y, grid.cells_x)
    known = ~np.isnan(estimate)
    assert doc["known_cells"] == int(known.sum()) > 0
    assert (confidence[known] > 0).all()
    # exactly what the sensor answers for that variant, laid out row iy, column ix
    reply = ask(live, Keys(live.swarm).agent_map(2))
    row = reply.variants.index(doc["variant"])
    flat = np.where(reply.known[row] > 0, reply.estimate[row], np.nan)
    assert np.array_equal(estimate.ravel(), flat, equal_nan=True)
    # and close to the centralized map on the cells both know
    fusion = ask(live, Keys(live.swarm).fusion_map)
    centre = np.where(fusion.known[0] > 0, fusion.estimate[0], np.nan).reshape(estimate.shape)
    both = known & ~np.isnan(centre)
    assert both.sum() >= 0.5 * (~np.isnan(centre)).sum()
    err = np.sqrt(np.mean((estimate[both] - centre[both]) ** 2))
    assert err < 0.01 * (np.nanmax(centre) - np.nanmin(centre))


@pytest.mark.slow
@pytest.mark.parametrize(
    ("asked", "map_name"),
    [("design2-normal", "design2-normal"), ("design1", "design1-weighted")],  # a filter: its answer
)
def test_variant_chooses_the_map(
    live: LiveSwarm, tmp_path: Path, asked: str, map_name: str
) -> None:
    out = tmp_path / "design2.json"
    result = invoke(["map", *live.args, "--agent", "0", "--out", str(out), "--variant", asked])
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert doc["variant"] == map_name
    reply = ask(live, Keys(live.swarm).agent_map(0))
    row = reply.variants.index(map_name)
    flat = np.where(reply.known[row] > 0, reply.estimate[row], np.nan)
    assert np.array_equal(grid_of(doc["estimate"]).ravel(), flat, equal_nan=True)


@pytest.mark.slow
def test_png_is_a_png(live: LiveSwarm, tmp_path: Path) -> None:
    out = tmp_path / "deep" / "m.PNG"
    result = invoke(["map", *live.args, "--agent", "3", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == PNG
    assert out.stat().st_size > 1000
    assert [p.name for p in out.parent.iterdir()] == ["m.PNG"]  # no temporary file left


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--agent", "4", "--out", "x.json"], "--agent 4: swarm mapped has sensors 0-3"),
        (["--agent", "-1", "--out", "x.png"], "--agent -1"),
        (["--agent", "0", "--out", "x.txt"], "must end in .png or .json"),
        (["--agent", "0", "--out", "x"], "must end in .png or .json"),
        (["--agent", "0", "--out", "x.json", "--variant", "nope"], "choose one of"),
        (["--agent", "0", "--out", "x.json", "--timeout", "0"], "--timeout"),
        (["--agent", "0", "--out", "x.json", "--swarm", "a b"], "swarm name"),
        (["--out", "x.json"], "Missing option '--agent'"),
    ],
)
def test_bad_requests_exit_2_and_write_nothing(
    live: LiveSwarm, tmp_path: Path, args: list[str], message: str
) -> None:
    args = [str(tmp_path / a) if a.startswith("x") else a for a in args]
    result = invoke(["map", *live.args, *args])
    assert result.exit_code == 2, result.output
    assert message in result.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_without_a_scenario_it_learns_the_swarms(live: LiveSwarm, tmp_path: Path) -> None:
    """The paper scenario's grid is not the swarm's: the swarm says its own."""
    out = tmp_path / "m.json"
    args = ["-e", live.endpoint, "--swarm", live.swarm, "--agent", "0", "--out", str(out)]
    result = invoke(["map", *args])
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert len(doc["estimate"]) == live.scenario.grid.cells_y


@pytest.mark.slow
def test_the_wrong_scenario_is_named_and_exits_2(live: LiveSwarm, tmp_path: Path) -> None:
    """A scenario given that is not the swarm's: refused at once, naming the field."""
    out = tmp_path / "m.json"
    paper = tmp_path / "paper.json"
    paper.write_text("{}")
    args = ["-e", live.endpoint, "--swarm", live.swarm, "--agent", "0", "--out", str(out)]
    result = invoke(["map", *args, "--scenario", str(paper), "--timeout", "60"])
    assert result.exit_code == 2
    assert f"coopsense: --scenario {paper}: " in result.stderr
    assert "but swarm mapped runs" in result.stderr
    assert not out.exists()


@pytest.mark.slow
def test_no_answer_within_the_timeout_exits_1(live: LiveSwarm, tmp_path: Path) -> None:
    out = tmp_path / "m.json"
    args = ["-e", live.endpoint, "--scenario", str(live.scenario_file), "--swarm", "other"]
    result = invoke(["map", *args, "--agent", "0", "--out", str(out), "--timeout", "0.5"])
    assert result.exit_code == 1
    assert "no answer from sensor 0 of swarm 'other' within 0.5 s" in result.stderr
    assert not out.exists()


def test_an_unreachable_router_exits_1(tmp_path: Path) -> None:
    out = tmp_path / "m.png"
    result = invoke(["map", "-e", free_tcp_endpoint(), "--agent", "0", "--out", str(out)])
    assert result.exit_code == 1
    assert "cannot reach the swarm" in result.stderr
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.asyncio
async def test_a_malformed_answer_exits_1(
    open_client: OpenClient, router_endpoint: str, tmp_path: Path
) -> None:
    bus = await open_client()
    queries = bus.queryable(Keys("fake").agent_map(0))

    async def garbage() -> None:
        query: IncomingQuery
        async for query in queries:
            query.reply(b"CS\x01\x08\x01\x00\xff\xff")

    server = asyncio.create_task(garbage())
    other = await open_client()
    async with asyncio.timeout(WAIT):  # until the router routes queries to it
        while True:
            if await other.get(Keys("fake").agent_map(0), timeout=1.0):
                break
            await asyncio.sleep(0.02)
    out = tmp_path / "m.json"
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "coopsense",
        "map",
        "-e",
        router_endpoint,
        "--swarm",
        "fake",
        "--agent",
        "0",
        "--out",
        str(out),
        "--timeout",
        "1",
        stderr=asyncio.subprocess.PIPE,
    )
    try:
        _, err = await asyncio.wait_for(proc.communicate(), WAIT)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        server.cancel()
        await asyncio.gather(server, return_exceptions=True)
    assert proc.returncode == 1
    assert "sensor 0 answered, but not with a usable map (truncated)" in err.decode()
    assert not out.exists()
