"""Several routers, one per host, joined to one another: checks (rows of docs/RELIABILITY.md).

The hosts are network namespaces A, B and C on this machine (cli/reliability/netns.py; root and
iproute2 needed, else NetnsUnavailableError). Every host runs its own `coopsense router`,
listening on tcp/0.0.0.0:7447 and connecting (-e) to its neighbours' routers at their addresses
on the link between them: a chain (A-B, B-C; what goes from C to A passes B's router) or a full
mesh (A-B, B-C, A-C). Host A also runs `coopsense world` and a follower (`python -m
coopsense.cli.reliability.netns follow`); the sensor batches in B and C connect only to their own
host's router, on its loopback.

- `routers_joined(links)` (`routers_chain`, `routers_mesh`): the mission in lockstep equals the
  reference bit for bit, as with one router, and its frames crossed the inter-router links.
- `router_link_cut` (`routers_cut`): in the mesh, the link A-B brought down mid-mission (``ip
  link set DEV down`` at both ends) and up again is a partition the swarm rides out: B's traffic
  goes round by C while it lasts, the mission ends, no map holds a NaN, the streaming books
  balance, every sensor's maps agree within 1e-9 of the map's scale after the quiet ticks, and
  lockstep still equals the reference.
"""

from __future__ import annotations

import json
import os
import secrets
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from coopsense.agents.coverage import mission_ticks
from coopsense.agents.fusion import STREAM
from coopsense.agents.streaming import swarm_mass_error
from coopsense.broker_sim.metrics import disagreement
from coopsense.broker_sim.reference import ReferenceResult, run_reference
from coopsense.cli.reliability.check import Check
from coopsense.cli.reliability.netns import (
    CHAIN,
    FOLLOWER,
    GROUPS,
    HOSTS,
    MESH,
    SCENARIO,
    FloatArray,
    Hosts,
    Link,
    default_map,
    dev,
    known_or_nan,
    last_tick,
    link_of,
    wait_for,
)
from coopsense.protocol.scenario import Scenario, load_scenario

PORT = 7447
LOCAL = f"tcp/127.0.0.1:{PORT}"  # where the parts of a host reach its router
# Routers notice a dead link after their transport lease (zenoh's default: 10 s); 2 s here.
ROUTER_LEASE = "transport/link/tx/lease=2000"
PARTS = ("follower", "world", "agents-b", "agents-c")
CROSSED = 10_000  # bytes each way: a link that carried a mission's frames carried this many

# 6 sensors, as in SCENARIO, but long enough to cut a link and mend it mid-mission: 800 ticks
# (about 35 a second here), sensing off for the last 400 so that the consensus settles after
# the heal.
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

_START_SECONDS = 20.0  # for a router, the follower or a sensor batch to be up
_TICK_SECONDS = 60.0  # for the mission to reach CUT_AT_TICK
_FOLLOW_SECONDS = 180.0  # the follower's own bound on the mission
_JOINED_SECONDS = 120.0  # for the parts of the short mission to exit
_CUT_SECONDS = 240.0  # for the parts of the long one
_NAMES = {CHAIN: "chain", MESH: "full mesh"}


def routers_chain() -> Check:
    """A router per host, joined as a chain A-B-C."""
    return routers_joined(CHAIN)


def routers_mesh() -> Check:
    """A router per host, joined as a full mesh."""
    return routers_joined(MESH)


def routers_cut() -> Check:
    """The mesh's link A-B cut and mended mid-mission."""
    return router_link_cut()


# -- the checks -------------------------------------------------------------------------------


def routers_joined(links: Sequence[Link]) -> Check:
    """The mission (SCENARIO) over a router per host, the routers joined by `links`."""
    wanted = tuple(link_of(x, y) for x, y in links)
    layout = _NAMES.get(wanted, "layout " + _show(wanted))
    carried = carrying(wanted)
    check = Check(
        f"a router per host, joined as a {layout}",
        f"3 network namespaces, a router in each, the routers joined by {_show(wanted)}; the "
        "world in A, 3 sensors in each of B and C, each part on its own host's router only "
        "(lockstep)",
        "the mission ends and every part exits 0, the routers alive; the sensors connect only "
        f"to their own host's router; over {_show(carried)} more than {CROSSED} bytes each way; "
        "maps equal the reference's (1e-9), the fusion centre's (1e-12); no unknown cell in the "
        "answer's map; the books balance to 1e-9",
    )
    with tempfile.TemporaryDirectory(prefix="coopsense-routers-") as tmp:
        folder = Path(tmp)
        scenario_file, sc = _write(folder, SCENARIO)
        with Hosts.create(_logs(folder), wanted) as hosts:
            start_routers(hosts)
            out = start_mission(hosts, folder, scenario_file, _swarm("routers"))
            peers = sensor_peers(hosts)
            result, codes, alive = finish(hosts, out, _JOINED_SECONDS)
            traffic = {(x, y): hosts.link_bytes(x, dev(x, y)) for x, y in wanted}
    total = mission_ticks(sc)
    mission = _Mission(result, sc)
    on_own = _on_own_router(peers)
    crossed = all(min(traffic[link]) > CROSSED for link in carried)
    check.measured = {
        "ticks": f"{result['last_tick']} of {total}",
        "exit codes (follower, world, agents B, C)": [codes[p] for p in PARTS],
        "routers alive at the end": alive,
        "sensors' connections": _show_peers(peers),
        **{
            f"bytes over {x.upper()}-{y.upper()} (in / out at {x.upper()})": f"{i} / {o}"
            for (x, y), (i, o) in traffic.items()
        },
        **mission.figures(),
    }
    check.happened = on_own and crossed
    check.held = (
        check.happened
        and mission.ran(codes, alive, total)
        and mission.unknown(default_map(sc.consensus.answer)) == 0
        and mission.equal
        and mission.centre_equal
        and mission.books < 1e-9
    )
    return check


def router_link_cut() -> Check:
    """The mission PARTITION over the mesh, the link CUT down at CUT_AT_TICK for DOWN_SECONDS."""
    x, y = (h.upper() for h in CUT)
    check = Check(
        "a link between routers cut and mended",
        f"a router per host (3 network namespaces) joined as a full mesh; link {x}-{y} brought "
        f"down at both ends (ip link set DEV down) at tick {CUT_AT_TICK} of "
        f"{PARTITION['ticks']} and up again {DOWN_SECONDS:g} s later (the routers' lease: 2 s), "
        "before the quiet ticks; B's traffic must go round by C (lockstep)",
        "the mission ends and every part exits 0, the routers alive; no NaN in the stream maps, "
        "none in the others but where the reference has one; the books balance to 1e-9; after "
        "the quiet ticks the stream maps agree within 1e-9 of the map's scale; maps equal the "
        "reference's (1e-9)",
    )
    sc, cut, peers, (result, codes, alive) = _cut_mission()
    ticks = mission_ticks(sc)
    quiet_from = ticks - sc.consensus.quiet_ticks
    mission = _Mission(result, sc)
    stream = mission.maps.get(STREAM)
    spread = disagreement(stream, mission.seen) if stream is not None else float("nan")
    scale = float(np.nanmax(np.abs(mission.central))) if mission.seen.any() else float("nan")
    check.measured = {
        "cut / mended at tick": f"{cut.at_cut} / {cut.at_heal} (quiet from {quiet_from})",
        f"{x}-{y} seen down, then up": f"{cut.seen_down}, {cut.seen_up}",
        f"B-C bytes in {DOWN_SECONDS:g} s before the cut / during it": (
            f"{cut.before:.0f} / {cut.during}"
        ),
        "ticks": f"{result['last_tick']} of {ticks}",
        "exit codes (follower, world, agents B, C)": [codes[p] for p in PARTS],
        "routers alive at the end": alive,
        "sensors' connections": _show_peers(peers),
        "cells the fusion centre has not seen": int((~mission.seen).sum()),
        "stream map cells unknown": mission.unknown(STREAM),
        "cells unknown where the reference knows them (or known where it does not)": (
            mission.nan_mismatch()
        ),
        **mission.figures(),
        "stream disagreement / scale": f"{spread / scale:.1e}",
    }
    check.happened = (
        cut.seen_down
        and cut.seen_up
        and cut.world_running
        and CUT_AT_TICK <= cut.at_cut <= cut.at_heal < quiet_from
        and cut.during > 10 * cut.before + CROSSED
        and _on_own_router(peers)
    )
    check.held = (
        mission.ran(codes, alive, ticks)
        and bool(mission.seen.all())
        and mission.nan_mismatch() == 0
        and mission.unknown(STREAM) == 0
        and mission.books < 1e-9
        and spread <= 1e-9 * scale
        and mission.equal
    )
    return check


def _cut_mission() -> tuple[
    Scenario, Cut, dict[str, set[str]], tuple[dict[str, Any], dict[str, int | None], bool]
]:
    """Run PARTITION over the mesh with the link CUT cut and mended: the scenario, the cut,
    the sensors' connections and what `finish` gives."""
    with tempfile.TemporaryDirectory(prefix="coopsense-routers-cut-") as tmp:
        folder = Path(tmp)
        scenario_file, sc = _write(folder, PARTITION)
        progress = folder / "tick"
        with Hosts.create(_logs(folder), MESH) as hosts:
            start_routers(hosts)
            out = start_mission(hosts, folder, scenario_file, _swarm("cut"), progress)
            peers = sensor_peers(hosts)
            what = f"the follower to see tick {CUT_AT_TICK}"
            wait_for(lambda: last_tick(progress) >= CUT_AT_TICK, _TICK_SECONDS, what, hosts)
            cut = cut_and_mend(hosts, progress)
            return sc, cut, peers, finish(hosts, out, _CUT_SECONDS)


# -- the hosts' parts -------------------------------------------------------------------------


def start_routers(hosts: Hosts) -> None:
    """A router in every host; on each link the later host (B of A-B) connects to the other.
    TimeoutError if one does not listen within _START_SECONDS, RuntimeError if one exits."""
    for host in HOSTS:
        towards = [
            arg
            for x, y in hosts.links
            if host == y
            for arg in ("-e", f"tcp/{hosts.addr(x, y)}:{PORT}")
        ]
        hosts.python(
            host,
            f"router-{host}",
            *("-m", "coopsense", "router", "-l", f"tcp/0.0.0.0:{PORT}", *towards),
            *("--cfg", ROUTER_LEASE),
        )
    for host in HOSTS:
        name, proc = f"router-{host}", hosts.procs[f"router-{host}"]

        def listening(n: str = name) -> bool:
            return "router listening" in hosts.log(n) or hosts.procs[n].poll() is not None

        wait_for(listening, _START_SECONDS, f"the router in {host.upper()} to listen", hosts)
        if proc.poll() is not None:
            raise RuntimeError(f"the router in {host.upper()} exited {proc.poll()}\n{hosts.logs()}")


def start_mission(
    hosts: Hosts, folder: Path, scenario: Path, swarm: str, progress: Path | None = None
) -> Path:
    """The follower and the world in A, the sensor batches in B and C, each on its host's
    router; returns where the follower writes its result."""
    common = ["-e", LOCAL, "--scenario", str(scenario), "--swarm", swarm]
    ready, out = folder / "ready", folder / "result.json"
    watch = ["--timeout", f"{_FOLLOW_SECONDS:g}", "--ready", str(ready), "--out", str(out)]
    watch += [] if progress is None else ["--progress", str(progress)]
    follower = hosts.python("a", "follower", "-m", FOLLOWER, "follow", *common, *watch)
    up = "the follower in A to subscribe"
    wait_for(lambda: ready.exists() or follower.poll() is not None, _START_SECONDS, up, hosts)
    if not ready.exists():
        raise RuntimeError(f"the follower in A exited {follower.poll()}\n{hosts.logs()}")
    hosts.python("a", "world", "-m", "coopsense", "world", *common)
    for host, ids in GROUPS.items():
        hosts.python(host, f"agents-{host}", "-m", "coopsense", "agents", "--ids", ids, *common)
    return out


def sensor_peers(hosts: Hosts) -> dict[str, set[str]]:
    """host -> where its sensor batch is connected, once it is (TCP, as ``ss`` shows it)."""
    peers = {}
    for host in GROUPS:
        pid = hosts.procs[f"agents-{host}"].pid

        def connected(h: str = host, p: int = pid) -> bool:
            return bool(hosts.tcp_peers(h, p))

        wait_for(connected, _START_SECONDS, f"the sensors in {host.upper()} to connect", hosts)
        peers[host] = hosts.tcp_peers(host, pid)
    return peers


@dataclass
class Cut:
    """What the cut and mend of CUT did, as seen from the hosts and the follower."""

    at_cut: int
    at_heal: int
    seen_down: bool
    seen_up: bool
    world_running: bool  # at the heal
    before: float  # bytes B and C exchanged directly in DOWN_SECONDS before the cut
    during: int  # bytes they exchanged during the cut


def cut_and_mend(hosts: Hosts, progress: Path) -> Cut:
    """Bring CUT down at both ends for DOWN_SECONDS and up again; what B-C carried meanwhile."""
    start = sum(hosts.link_bytes("b", dev("b", "c")))
    time.sleep(1.0)  # what B and C exchange directly with every link up: their routers' upkeep
    direct = sum(hosts.link_bytes("b", dev("b", "c")))
    before = (direct - start) * DOWN_SECONDS  # as much time as the cut will last
    hosts.set_link(*CUT, up=False)
    at_cut = last_tick(progress)
    seen_down = not hosts.link_up(*CUT)
    time.sleep(DOWN_SECONDS)  # the cut itself: nothing to poll for
    during = sum(hosts.link_bytes("b", dev("b", "c"))) - direct
    hosts.set_link(*CUT, up=True)
    at_heal = last_tick(progress)
    seen_up = hosts.link_up(*CUT)
    running = hosts.procs["world"].poll() is None
    return Cut(at_cut, at_heal, seen_down, seen_up, running, before, during)


def finish(
    hosts: Hosts, out: Path, timeout: float
) -> tuple[dict[str, Any], dict[str, int | None], bool]:
    """Wait for the parts to end (the routers stay): what the follower saw, the parts' exit
    codes, and whether every router is still alive. TimeoutError if the follower is still
    running after `timeout` s, RuntimeError if it saw no end of the mission."""
    codes = hosts.wait_all(PARTS, timeout=timeout)
    alive = all(hosts.procs[f"router-{h}"].poll() is None for h in HOSTS)
    if codes["follower"] is None or not out.exists():
        raise TimeoutError(
            f"timed out after {timeout:g} s waiting for the mission to end (exit codes {codes})"
            f"\n{hosts.logs()}"
        )
    result: dict[str, Any] = json.loads(out.read_text())
    if not result["final"] or "sensors" not in result:
        raise RuntimeError(
            f"the mission did not end: the follower saw tick {result['last_tick']} of "
            f"{result['ticks']} (exit codes {codes})\n{hosts.logs()}"
        )
    return result, codes, alive


# -- judging a mission's result ---------------------------------------------------------------


class _Mission:
    """The follower's result next to the reference's run of the same scenario."""

    def __init__(self, result: dict[str, Any], sc: Scenario) -> None:
        self.result, self.sc = result, sc
        self.ref: ReferenceResult = run_reference(sc, with_loss=True, metrics_every=0)
        self.answered, self.maps = sensor_maps(result, sc.sensors.count)
        fusion = result.get("fusion") or []
        cells = self.ref.centralized.shape[0]
        self.central = known_or_nan(fusion[0], 0) if fusion else np.full(cells, np.nan)
        self.seen = ~np.isnan(self.central)
        self.books = books_error(result)
        common = sorted(set(self.maps) & set(self.ref.maps))
        self.unequal = [
            v
            for v in common
            if not np.allclose(self.maps[v], self.ref.maps[v], rtol=1e-9, atol=1e-9, equal_nan=True)
        ]
        self.equal = bool(common) and not self.unequal
        self.centre_equal = bool(
            np.allclose(self.central, self.ref.centralized, rtol=1e-12, equal_nan=True)
        )

    def ran(self, codes: dict[str, int | None], alive: bool, ticks: int) -> bool:
        """Every part exited 0, the routers stayed, the mission reached its last tick, every
        sensor answered with its maps."""
        return (
            all(codes[p] == 0 for p in PARTS)
            and alive
            and self.result["last_tick"] == ticks
            and self.answered == self.sc.sensors.count
        )

    def unknown(self, variant: str) -> int:
        """Cells of `variant`'s map some sensor does not know (all of them if it is missing)."""
        maps = self.maps.get(variant)
        return int(np.isnan(maps).any(axis=0).sum()) if maps is not None else self.seen.size

    def nan_mismatch(self) -> int:
        """Map cells, over every sensor and variant, unknown where the reference's is known or
        known where it is not (a per-tick design filter may know nothing of a cell)."""
        return sum(
            int((np.isnan(self.maps[v]) != np.isnan(self.ref.maps[v])).sum())
            for v in self.maps
            if v in self.ref.maps
        )

    def figures(self) -> dict[str, Any]:
        """What this mission measured that every check shows."""
        equal: Any = self.equal if not self.unequal else f"False ({', '.join(self.unequal)})"
        return {
            "sensors that answered": f"{self.answered} of {self.sc.sensors.count}",
            "maps equal the reference's (1e-9)": equal,
            "fusion centre's map equals the reference's (1e-12)": self.centre_equal,
            f"{default_map(self.sc.consensus.answer)} map cells unknown": self.unknown(
                default_map(self.sc.consensus.answer)
            ),
            "books error": f"{self.books:.1e}",
        }


def sensor_maps(result: dict[str, Any], n: int) -> tuple[int, dict[str, FloatArray]]:
    """How many of the `n` sensors answered, and for each variant the (sensors, cells) maps,
    NaN where unknown (a whole row for a sensor that did not answer)."""
    sensors = {int(i): m for i, m in result["sensors"].items()}
    if not sensors:
        return 0, {}
    first = next(iter(sensors.values()))
    names: list[str] = first["variants"]
    blank = np.full(len(first["estimate"][0]), np.nan)
    maps = {
        v: np.array([known_or_nan(sensors[i], k) if i in sensors else blank for i in range(n)])
        for k, v in enumerate(names)
    }
    return sum(1 for i in sensors if 0 <= i < n), maps


def books_error(result: dict[str, Any]) -> float:
    """The streaming filter's swarm-wide books error (`agents.streaming.swarm_mass_error`)."""
    books = {int(i): m["books"] for i, m in result["sensors"].items() if m["books"]}
    links = {int(i): m["links"] for i, m in result["sensors"].items()}
    return float(swarm_mass_error(books, links)) if books else float("nan")


# -- helpers ----------------------------------------------------------------------------------


def carrying(links: Sequence[Link]) -> list[Link]:
    """The links on the shortest paths from the sensors' hosts (GROUPS) to A, the world's:
    those the mission's frames must cross. ValueError if a sensors' host cannot reach A."""
    wanted = [link_of(x, y) for x, y in links]
    carried: set[Link] = set()
    for host in GROUPS:
        paths: dict[str, list[Link]] = {host: []}
        frontier = [host]
        while frontier and "a" not in paths:
            here = frontier.pop(0)
            for x, y in wanted:
                there = y if x == here else x if y == here else None
                if there is not None and there not in paths:
                    paths[there] = [*paths[here], (x, y)]
                    frontier.append(there)
        if "a" not in paths:
            raise ValueError(f"host {host.upper()} does not reach A over {_show(wanted)}")
        carried |= set(paths["a"])
    return [link for link in wanted if link in carried]


def _on_own_router(peers: dict[str, set[str]]) -> bool:
    return all(p == {f"127.0.0.1:{PORT}"} for p in peers.values())


def _show(links: Sequence[Link]) -> str:
    return ", ".join(f"{x.upper()}-{y.upper()}" for x, y in links)


def _show_peers(peers: dict[str, set[str]]) -> str:
    return "; ".join(f"{h.upper()}: {', '.join(sorted(p))}" for h, p in peers.items())


def _write(folder: Path, spec: dict[str, Any]) -> tuple[Path, Scenario]:
    path = folder / f"{spec['name']}.json"
    path.write_text(json.dumps(spec))
    return path, load_scenario(path)


def _logs(folder: Path) -> Path:
    logs = folder / "logs"
    logs.mkdir()
    return logs


def _swarm(stem: str) -> str:
    return f"{stem}-{os.getpid()}-{secrets.token_hex(2)}"
