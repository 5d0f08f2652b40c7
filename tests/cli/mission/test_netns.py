"""One mission over three hosts: network namespaces joined by veth pairs (see
cli/reliability/netns.py).

Host A runs `coopsense router` and `coopsense world` (world, radio, fusion centre); B and C each
run `coopsense agents` for half of the sensors and reach A only over their veth link, at A's
address on that link, as a second machine would. A follower inside A watches the mission end,
fetches every map and the radio's counts over Zenoh, and stops the swarm.
"""

from __future__ import annotations

import json
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from coopsense.agents.coverage import mission_ticks
from coopsense.agents.fusion import VARIANTS
from coopsense.broker_sim.reference import run_reference
from coopsense.cli.reliability.netns import (
    FOLLOWER,
    GROUPS,
    SCENARIO,
    Hosts,
    NetnsUnavailableError,
    default_map,
    known_or_nan,
    wait_for,
)
from coopsense.protocol.scenario import load_scenario

pytestmark = [pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(240)]

PORT = 7447


@pytest.fixture
def hosts(tmp_path: Path) -> Iterator[Hosts]:
    logs = tmp_path / "logs"
    logs.mkdir()
    try:
        made = Hosts.create(logs)
    except NetnsUnavailableError as err:
        pytest.skip(f"network namespaces cannot be used here: {err}")
    names = list(made.names.values())
    try:
        yield made
    finally:
        made.close()
    left = subprocess.run(
        ["ip", "netns", "list"], capture_output=True, text=True, timeout=10, check=False
    )
    assert not [n for n in names if n in left.stdout.split()], "a namespace outlived the test"


def test_a_mission_spread_over_three_hosts(hosts: Hosts, tmp_path: Path) -> None:
    scenario = tmp_path / "netns.json"
    scenario.write_text(json.dumps(SCENARIO))
    sc = load_scenario(scenario)
    total, n = mission_ticks(sc), sc.sensors.count
    # where each host reaches the router in A: over its own link (A too, at one of its addresses)
    reach = {h: f"tcp/{hosts.addr('a', 'c' if h == 'c' else 'b')}:{PORT}" for h in "abc"}
    common = ["--scenario", str(scenario), "--swarm", f"netns-{os.getpid()}"]
    listen = [arg for peer in "bc" for arg in ("-l", f"tcp/{hosts.addr('a', peer)}:{PORT}")]

    router = hosts.python("a", "router", "-m", "coopsense", "router", *listen)
    wait_for(
        lambda: "router listening" in hosts.log("router") or router.poll() is not None,
        20,
        "the router in A",
        hosts,
    )
    assert router.poll() is None, hosts.logs()

    ready, out = tmp_path / "ready", tmp_path / "result.json"
    watch = ["--timeout", "60", "--ready", str(ready), "--out", str(out)]
    follower = hosts.python(
        "a", "follower", "-m", FOLLOWER, "follow", "-e", reach["a"], *common, *watch
    )
    wait_for(lambda: ready.exists() or follower.poll() is not None, 20, "the follower in A", hosts)
    assert ready.exists(), hosts.logs()

    world = hosts.python("a", "world", "-m", "coopsense", "world", "-e", reach["a"], *common)
    agents = {
        host: hosts.python(
            host,
            f"agents-{host}",
            "-m",
            "coopsense",
            "agents",
            "--ids",
            ids,
            "-e",
            reach[host],
            *common,
        )
        for host, ids in GROUPS.items()
    }

    # Each part runs in the namespace it was put in, and only there.
    wait_for(
        lambda: all(p.pid in hosts.pids(h) for h, p in agents.items()),
        10,
        "the sensors' processes to show up in B and C",
        hosts,
    )
    in_a = hosts.pids("a")
    assert {router.pid, follower.pid, world.pid} <= in_a
    assert agents["b"].pid not in in_a | hosts.pids("c")
    assert agents["c"].pid not in in_a | hosts.pids("b")

    parts = ["follower", "world", "agents-b", "agents-c"]
    codes = hosts.wait_all(parts, timeout=90)
    assert codes == dict.fromkeys(parts, 0), hosts.logs()
    assert router.poll() is None, "the router died during the mission\n" + hosts.logs()

    result = json.loads(out.read_text())
    assert result["final"], hosts.logs()
    assert result["last_tick"] == total
    assert result["states"] >= total

    # Every sensor answered with its maps of the last tick, finite where it knows a cell.
    sensors = {int(i): m for i, m in result["sensors"].items()}
    assert sorted(sensors) == list(range(n))
    names = sensors[0]["variants"]
    assert set(VARIANTS) <= set(names), names
    for i, reply in sensors.items():
        assert reply["tick"] >= total - 1, f"sensor {i} answered for tick {reply['tick']}"
        assert reply["variants"] == names
        est, known = np.array(reply["estimate"]), np.array(reply["known"]) > 0
        assert np.isfinite(est[known]).all(), f"sensor {i} has non-finite known cells"
    maps = {  # variant -> (sensors, cells), NaN where a sensor knows nothing
        v: np.array([known_or_nan(sensors[i], k) for i in range(n)]) for k, v in enumerate(names)
    }

    # The product's map at every sensor is close to the fusion centre's.
    (fusion,) = result["fusion"]
    assert fusion["tick"] >= total - 1
    central = known_or_nan(fusion, 0)
    assert not np.isnan(central).any(), "the mission should observe every cell"
    answer = default_map(sc.consensus.answer)
    assert not np.isnan(maps[answer]).any(), f"a sensor's {answer} map has unknown cells"
    gap = np.abs(maps[answer] - central).max()
    assert gap <= 0.05 * np.abs(central).max(), f"{answer} is {gap} from the centralized map"

    # Spreading the swarm over three hosts changes nothing: lockstep equals the reference bit
    # for bit (the maps come through JSON, whose floats round-trip exactly).
    ref = run_reference(sc, with_loss=True, metrics_every=0)
    for v in sorted(set(names) & set(ref.maps)):
        assert np.array_equal(maps[v], ref.maps[v], equal_nan=True), v
    assert np.array_equal(central, ref.centralized, equal_nan=True)

    # Frames flowed from the sensors in B and C to the radio in A and back, over the veth links:
    # every sensor sent frames, and took in exactly those the radio delivered to it.
    assert "radio" in result, "the radio did not answer with its counts"
    sent, delivered = result["radio"]["sent"], result["radio"]["delivered"]
    assert all(s > 0 for s in sent), sent
    assert all(d > 0 for d in delivered), delivered
    for i, reply in sensors.items():
        assert reply["counts"]["frames-in"] == delivered[i]
    for host in GROUPS:
        received, transmitted = hosts.link_bytes(host, "to-a")
        assert received > 10_000, f"{host} received only {received} bytes"
        assert transmitted > 10_000, f"{host} sent only {transmitted} bytes"
