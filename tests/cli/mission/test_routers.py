"""Several routers: one per host, joined to one another (see tests/netns.py for the hosts).

Every host runs its own `coopsense router`, listening on tcp/0.0.0.0:7447 and connecting (-e) to
its neighbours' routers at their addresses on the link between them: a chain (A-B, B-C; what
goes from C to A passes B's router) or a full mesh (A-B, B-C, A-C). Host A also runs
`coopsense world` and a follower; the sensor batches in B and C connect only to their own host's
router, on its loopback. The mission in lockstep equals the reference bit for bit, as with one
router (tests/cli/mission/test_netns.py).

In the mesh, one inter-router link brought down mid-mission (`ip link set DEV down` at both
ends) and up again is a partition the swarm rides out: the mission ends, no map holds a NaN, the
streaming books balance, and after the quiet ticks every sensor's maps agree within 1e-9 of the
map's scale.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest

from coopsense.agents.coverage import mission_ticks
from coopsense.agents.fusion import STREAM
from coopsense.agents.streaming import swarm_mass_error
from coopsense.broker_sim.metrics import disagreement
from coopsense.broker_sim.reference import run_reference
from coopsense.protocol.scenario import Scenario, load_scenario
from tests.cli.mission.test_netns import GROUPS, SCENARIO, default_map, known_or_nan, wait_for
from tests.netns import CHAIN, HOSTS, MESH, Hosts, Link, NetnsUnavailableError, last_tick

pytestmark = [pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(300)]

PORT = 7447
LOCAL = f"tcp/127.0.0.1:{PORT}"  # where the parts of a host reach its router
# Routers notice a dead link after their transport lease (zenoh's default: 10 s); 2 s here.
ROUTER_LEASE = "transport/link/tx/lease=2000"


@pytest.fixture
def make_hosts(tmp_path: Path) -> Iterator[Any]:
    """A function building the hosts joined by the given links; they go at the test's end."""
    made: list[Hosts] = []

    def build(links: tuple[Link, ...]) -> Hosts:
        logs = tmp_path / "logs"
        logs.mkdir(exist_ok=True)
        try:
            made.append(Hosts.create(logs, links))
        except NetnsUnavailableError as err:
            pytest.skip(f"network namespaces cannot be used here: {err}")
        return made[-1]

    try:
        yield build
    finally:
        for hosts in made:
            names = list(hosts.names.values())
            hosts.close()
            assert not set(names) & set(Hosts.existing()), "a namespace outlived the test"


def start_routers(hosts: Hosts) -> dict[str, Any]:
    """A router in every host; on each link the later host (B of A-B) connects to the other."""
    procs = {}
    for host in HOSTS:
        towards = [
            arg
            for x, y in hosts.links
            if host == y
            for arg in ("-e", f"tcp/{hosts.addr(x, y)}:{PORT}")
        ]
        procs[host] = hosts.python(
            host,
            f"router-{host}",
            "-m",
            "coopsense",
            "router",
            "-l",
            f"tcp/0.0.0.0:{PORT}",
            *towards,
            "--cfg",
            ROUTER_LEASE,
        )
    for host, proc in procs.items():

        def listening(h: str = host, p: subprocess.Popen[bytes] = proc) -> bool:
            return "router listening" in hosts.log(f"router-{h}") or p.poll() is not None

        wait_for(listening, 20, f"the router in {host.upper()}", hosts)
        assert proc.poll() is None, hosts.logs()
    return procs


def start_mission(
    hosts: Hosts, tmp_path: Path, scenario: Path, swarm: str, progress: Path | None = None
) -> Path:
    """The follower and the world in A, the sensor batches in B and C, each on its host's
    router; returns where the follower writes its result."""
    common = ["-e", LOCAL, "--scenario", str(scenario), "--swarm", swarm]
    ready, out = tmp_path / "ready", tmp_path / "result.json"
    watch = ["--timeout", "180", "--ready", str(ready), "--out", str(out)]
    watch += [] if progress is None else ["--progress", str(progress)]
    follower = hosts.python("a", "follower", "-m", "tests.netns", "follow", *common, *watch)
    wait_for(lambda: ready.exists() or follower.poll() is not None, 20, "the follower in A", hosts)
    assert ready.exists(), hosts.logs()
    hosts.python("a", "world", "-m", "coopsense", "world", *common)
    for host, ids in GROUPS.items():
        hosts.python(host, f"agents-{host}", "-m", "coopsense", "agents", "--ids", ids, *common)
    return out


def sensors_only_on_their_router(hosts: Hosts) -> None:
    """Each sensor batch's one connection is to its own host's router, on loopback."""
    for host in GROUPS:
        pid = hosts.procs[f"agents-{host}"].pid

        def connected(h: str = host, p: int = pid) -> bool:
            return bool(hosts.tcp_peers(h, p))

        wait_for(connected, 20, f"the sensors in {host.upper()} to connect", hosts)
        assert hosts.tcp_peers(host, pid) == {f"127.0.0.1:{PORT}"}, hosts.logs()


def finish(hosts: Hosts, out: Path, timeout: float) -> dict[str, Any]:
    """Wait for the parts to end (the routers stay); what the follower saw."""
    parts = ["follower", "world", "agents-b", "agents-c"]
    codes = hosts.wait_all(parts, timeout=timeout)
    assert codes == dict.fromkeys(parts, 0), hosts.logs()
    for host in HOSTS:
        alive = hosts.procs[f"router-{host}"].poll() is None
        assert alive, f"the router in {host.upper()} died\n{hosts.logs()}"
    result: dict[str, Any] = json.loads(out.read_text())
    assert result["final"], hosts.logs()
    return result


def sensor_maps(result: dict[str, Any], n: int) -> tuple[list[str], dict[str, np.ndarray]]:
    """The variants' names and, for each, the (sensors, cells) maps, NaN where unknown."""
    sensors = {int(i): m for i, m in result["sensors"].items()}
    assert sorted(sensors) == list(range(n)), sorted(sensors)
    names: list[str] = sensors[0]["variants"]
    maps = {
        v: np.array([known_or_nan(sensors[i], k) for i in range(n)]) for k, v in enumerate(names)
    }
    return names, maps


def books_error(result: dict[str, Any]) -> float:
    books = {int(i): m["books"] for i, m in result["sensors"].items() if m["books"]}
    links = {int(i): m["links"] for i, m in result["sensors"].items()}
    return swarm_mass_error(books, links)


@pytest.mark.parametrize("links", [CHAIN, MESH], ids=["chain", "mesh"])
def test_a_router_per_host_joined_as_a_chain_or_a_mesh_equals_the_reference(
    make_hosts: Any, tmp_path: Path, links: tuple[Link, ...]
) -> None:
    hosts: Hosts = make_hosts(links)
    scenario = tmp_path / "routers.json"
    scenario.write_text(json.dumps(SCENARIO))
    sc = load_scenario(scenario)
    total, n = mission_ticks(sc), sc.sensors.count
    start_routers(hosts)
    out = start_mission(hosts, tmp_path, scenario, f"routers-{os.getpid()}")
    sensors_only_on_their_router(hosts)
    result = finish(hosts, out, timeout=120)
    assert result["last_tick"] == total

    names, maps = sensor_maps(result, n)
    (fusion,) = result["fusion"]
    central = known_or_nan(fusion, 0)
    assert not np.isnan(maps[default_map(sc.consensus.answer)]).any()

    # Routing over two or three routers changes nothing: lockstep equals the reference.
    ref = run_reference(sc, with_loss=True, metrics_every=0)
    for v in sorted(set(names) & set(ref.maps)):
        assert np.allclose(maps[v], ref.maps[v], rtol=1e-9, atol=1e-9, equal_nan=True), v
    assert np.allclose(central, ref.centralized, rtol=1e-12, equal_nan=True)
    assert books_error(result) < 1e-9

    # The sensors' frames crossed the routers' links: in the chain, C's pass B.
    carried = [(x, y) for x, y in links if (x, y) != ("b", "c")] if links == MESH else links
    for x, y in carried:
        received, sent = hosts.link_bytes(x, f"to-{y}")
        assert min(received, sent) > 10_000, f"link {x}-{y}: {received} in, {sent} out"


# 6 sensors, as above, but long enough to cut a link and mend it mid-mission: 800 ticks (about
# 35 a second here), sensing off for the last 400 so that the consensus settles after the heal.
PARTITION: dict[str, Any] = {
    **SCENARIO,
    "name": "routers-partition",
    "ticks": 800,
    "consensus": {"maps": "all", "quiet_ticks": 400},
    "emulator": {**cast("dict[str, Any]", SCENARIO["emulator"]), "lease": 2.0},
}
CUT: Link = ("a", "b")  # the world's link to B: B's traffic goes round by C while it is down
CUT_AT_TICK = 20
DOWN_SECONDS = 4.0  # twice the routers' lease: they notice, and route round


def test_a_link_between_routers_cut_and_mended_mid_mission_is_ridden_out(
    make_hosts: Any, tmp_path: Path
) -> None:
    hosts: Hosts = make_hosts(MESH)
    scenario = tmp_path / "partition.json"
    scenario.write_text(json.dumps(PARTITION))
    sc: Scenario = load_scenario(scenario)
    n, progress = sc.sensors.count, tmp_path / "tick"
    start_routers(hosts)
    out = start_mission(hosts, tmp_path, scenario, f"cut-{os.getpid()}", progress)
    sensors_only_on_their_router(hosts)
    wait_for(lambda: last_tick(progress) >= CUT_AT_TICK, 60, f"tick {CUT_AT_TICK}", hosts)

    # What B and C exchange directly while all links are up (their routers' upkeep), then cut.
    start = sum(hosts.link_bytes("b", "to-c"))
    time.sleep(1.0)
    round_by_c = sum(hosts.link_bytes("b", "to-c"))
    before = (round_by_c - start) * DOWN_SECONDS  # as much time as the cut will last
    hosts.set_link(*CUT, up=False)
    at_cut = last_tick(progress)
    assert not hosts.link_up(*CUT)
    time.sleep(DOWN_SECONDS)  # the cut itself: nothing to poll for
    round_by_c = sum(hosts.link_bytes("b", "to-c")) - round_by_c
    hosts.set_link(*CUT, up=True)
    at_heal = last_tick(progress)
    assert hosts.link_up(*CUT)
    print(f"cut at tick {at_cut}, healed at tick {at_heal}; B-C carried {before} bytes before")
    print(f"the cut, {round_by_c} while it lasted")
    # The cut and the heal came mid-mission, before the quiet ticks; B's traffic went round.
    assert hosts.procs["world"].poll() is None, "the mission ended before the heal"
    assert sc.ticks is not None
    assert CUT_AT_TICK <= at_cut <= at_heal < sc.ticks - sc.consensus.quiet_ticks
    assert round_by_c > 10 * before + 10_000, f"B-C: {before} bytes before, {round_by_c} in it"

    result = finish(hosts, out, timeout=240)
    assert result["last_tick"] == sc.ticks
    names, maps = sensor_maps(result, n)
    (fusion,) = result["fusion"]
    central = known_or_nan(fusion, 0)
    seen = ~np.isnan(central)
    assert seen.all(), "the mission should observe every cell"
    ref = run_reference(sc, with_loss=True, metrics_every=0)
    for v in names:  # no NaN but where the reference has one too (a per-tick design filter's)
        assert (np.isnan(maps[v]) == np.isnan(ref.maps[v])).all(), v
    assert not np.isnan(maps[STREAM]).any()
    # The books balance, and after the quiet ticks the streaming maps agree.
    assert books_error(result) < 1e-9
    spread = disagreement(maps[STREAM], seen)
    scale = np.abs(central).max()
    print(
        f"books error {books_error(result):.1e}, stream disagreement / scale {spread / scale:.1e}"
    )
    assert spread <= 1e-9 * scale, f"the stream maps disagree by {spread} (scale {scale})"
    # Lockstep lost nothing: what went missing at the cut was sent again.
    for v in sorted(set(names) & set(ref.maps)):
        assert np.allclose(maps[v], ref.maps[v], rtol=1e-9, atol=1e-9, equal_nan=True), v
