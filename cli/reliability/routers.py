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
- `routers_joined(CHAIN, RT_RATE)` (`routers_chain_realtime`): the same chain with the world in
  real time, which waits for no late control: the mission ends, every part exits 0, the frames
  crossed both links, the books balance, and every stream map's RMSE is within RMSE_BOUND of the
  fusion centre's.
The checks that cut a link between routers are in `cli.reliability.router_cuts`; the parts,
the mission's start and end and how a result is judged are here, for both.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from coopsense.agents.coverage import mission_ticks
from coopsense.agents.fusion import STREAM
from coopsense.agents.stream_books import swarm_mass_error
from coopsense.broker_sim.field import truth
from coopsense.broker_sim.metrics import map_rmse
from coopsense.broker_sim.reference import ReferenceResult, run_reference
from coopsense.cli.reliability.check import RMSE_BOUND, Check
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


RT_RATE = 4.0  # ticks a second: the real-time rows' rate; SCENARIO's 70 ticks take 17.5 s

START_SECONDS = 20.0  # for a router, the follower or a sensor batch to be up
_FOLLOW_SECONDS = 180.0  # the follower's own bound on the mission
_JOINED_SECONDS = 120.0  # for the parts of the short mission to exit
_NAMES = {CHAIN: "chain", MESH: "full mesh"}


def routers_chain() -> Check:
    """A router per host, joined as a chain A-B-C."""
    return routers_joined(CHAIN)


def routers_mesh() -> Check:
    """A router per host, joined as a full mesh."""
    return routers_joined(MESH)


def routers_chain_realtime() -> Check:
    """A router per host, joined as a chain A-B-C, the world in real time at RT_RATE."""
    return routers_joined(CHAIN, RT_RATE)


# -- the checks -------------------------------------------------------------------------------


def routers_joined(links: Sequence[Link], rate: float | None = None) -> Check:
    """The mission (SCENARIO) over a router per host, the routers joined by `links`: in
    lockstep, or in real time at `rate` ticks a second."""
    wanted = tuple(link_of(x, y) for x, y in links)
    layout = _NAMES.get(wanted, "layout " + _show(wanted))
    carried = carrying(wanted)
    timing = "lockstep" if rate is None else f"real time, {rate:g} ticks/s"
    check = Check(
        f"a router per host, joined as a {layout}" + ("" if rate is None else " (real time)"),
        f"3 network namespaces, a router in each, the routers joined by {_show(wanted)}; the "
        "world in A, 3 sensors in each of B and C, each part on its own host's router only "
        f"({timing})",
        "the mission ends and every part exits 0, the routers alive; the sensors connect only "
        f"to their own host's router; over {_show(carried)} more than {CROSSED} bytes each way; "
        + (
            "maps equal the reference's bit for bit, the fusion centre's too; no unknown cell "
            "in the answer's map; the books balance to 1e-9"
            if rate is None
            else "no unknown cell in the stream maps; the books balance to 1e-9; every sensor's "
            f"stream map RMSE at most {RMSE_BOUND}x the fusion centre's (real time does not "
            "wait for a late control: no bit-equality with the reference)"
        ),
    )
    spec = SCENARIO if rate is None else _realtime(SCENARIO, rate)
    with tempfile.TemporaryDirectory(prefix="coopsense-routers-") as tmp:
        folder = Path(tmp)
        scenario_file, sc = write_scenario(folder, spec)
        with Hosts.create(logs_folder(folder), wanted) as hosts:
            start_routers(hosts)
            out = start_mission(hosts, folder, scenario_file, swarm_name("routers"))
            peers = sensor_peers(hosts)
            result, codes, alive = finish(hosts, out, _JOINED_SECONDS)
            traffic = {(x, y): hosts.link_bytes(x, dev(x, y)) for x, y in wanted}
    total = mission_ticks(sc)
    mission = Mission(result, sc)
    on_own = on_own_router(peers)
    crossed = all(min(traffic[link]) > CROSSED for link in carried)
    check.measured = {
        "ticks": f"{result['last_tick']} of {total}",
        "exit codes (follower, world, agents B, C)": [codes[p] for p in PARTS],
        "routers alive at the end": alive,
        "sensors' connections": show_peers(peers),
        **{
            f"bytes over {x.upper()}-{y.upper()} (in / out at {x.upper()})": f"{i} / {o}"
            for (x, y), (i, o) in traffic.items()
        },
    }
    check.happened = on_own and crossed
    ran = mission.ran(codes, alive, total) and mission.books < 1e-9
    if rate is None:
        check.measured |= mission.figures()
        check.held = (
            check.happened
            and ran
            and mission.unknown(default_map(sc.consensus.answer)) == 0
            and mission.equal
            and mission.centre_equal
        )
    else:
        worst, centre = mission.rmse()
        nominal = (result["last_tick"] - 1) / rate  # from the first state heard to the last
        check.measured |= {
            "seconds from the world's first state to its last (nominal)": (
                f"{result.get('seconds', math.nan):.1f} ({nominal:.1f})"
            ),
            "sensors that answered": f"{mission.answered} of {sc.sensors.count}",
            "stream map cells unknown": mission.unknown(STREAM),
            "books error": f"{mission.books:.1e}",
            "worst stream RMSE / fusion centre's": (
                f"{worst:.4f} / {centre:.4f} = {worst / centre:.3f}"
            ),
        }
        check.held = (
            check.happened and ran and mission.unknown(STREAM) == 0 and worst <= RMSE_BOUND * centre
        )
    return check


# -- the hosts' parts -------------------------------------------------------------------------


def start_routers(hosts: Hosts) -> None:
    """A router in every host; on each link the later host (B of A-B) connects to the other.
    TimeoutError if one does not listen within START_SECONDS, RuntimeError if one exits."""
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

        wait_for(listening, START_SECONDS, f"the router in {host.upper()} to listen", hosts)
        if proc.poll() is not None:
            raise RuntimeError(f"the router in {host.upper()} exited {proc.poll()}\n{hosts.logs()}")


def start_mission(
    hosts: Hosts, folder: Path, scenario: Path, swarm: str, progress: Path | None = None
) -> Path:
    """The follower and the world in A, the sensor batches in B and C, each on its host's
    router; returns where the follower writes its result."""
    common = _common(scenario, swarm)
    ready, out = folder / "ready", folder / "result.json"
    watch = ["--timeout", f"{_FOLLOW_SECONDS:g}", "--ready", str(ready), "--out", str(out)]
    watch += [] if progress is None else ["--progress", str(progress)]
    follower = hosts.python("a", "follower", "-m", FOLLOWER, "follow", *common, *watch)
    up = "the follower in A to subscribe"
    wait_for(lambda: ready.exists() or follower.poll() is not None, START_SECONDS, up, hosts)
    if not ready.exists():
        raise RuntimeError(f"the follower in A exited {follower.poll()}\n{hosts.logs()}")
    hosts.python("a", "world", "-m", "coopsense", "world", *common)
    for host in GROUPS:
        start_batch(hosts, host, f"agents-{host}", folder, scenario, swarm)
    return out


def start_batch(
    hosts: Hosts, host: str, name: str, folder: Path, scenario: Path, swarm: str
) -> None:
    """`host`'s sensor batch (GROUPS) on its host's router, its checkpoints in `folder`: the
    same command line each time, as a site's supervisor starts it again."""
    where = ["--checkpoint-dir", str(folder / f"checkpoints-{host}")]
    ids = ["--ids", GROUPS[host], *where]
    hosts.python(host, name, "-m", "coopsense", "agents", *ids, *_common(scenario, swarm))


def _common(scenario: Path, swarm: str) -> list[str]:
    return ["-e", LOCAL, "--scenario", str(scenario), "--swarm", swarm]


def sensor_peers(hosts: Hosts) -> dict[str, set[str]]:
    """host -> where its sensor batch is connected, once it is (TCP, as ``ss`` shows it)."""
    peers = {}
    for host in GROUPS:
        pid = hosts.procs[f"agents-{host}"].pid

        def connected(h: str = host, p: int = pid) -> bool:
            return bool(hosts.tcp_peers(h, p))

        wait_for(connected, START_SECONDS, f"the sensors in {host.upper()} to connect", hosts)
        peers[host] = hosts.tcp_peers(host, pid)
    return peers


def finish(
    hosts: Hosts, out: Path, timeout: float, parts: Sequence[str] = PARTS
) -> tuple[dict[str, Any], dict[str, int | None], bool]:
    """Wait for the `parts` to end (the routers stay): what the follower saw, the parts' exit
    codes, and whether every router is still alive. TimeoutError if the follower is still
    running after `timeout` s, RuntimeError if it saw no end of the mission."""
    codes = hosts.wait_all(parts, timeout=timeout)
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


class Mission:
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
            v for v in common if not np.array_equal(self.maps[v], self.ref.maps[v], equal_nan=True)
        ]
        self.equal = bool(common) and not self.unequal
        self.centre_equal = bool(np.array_equal(self.central, self.ref.centralized, equal_nan=True))

    def ran(self, codes: dict[str, int | None], alive: bool, ticks: int) -> bool:
        """Every part waited for (`codes`) exited 0, the routers stayed, the mission reached
        its last tick, every sensor answered with its maps."""
        return (
            all(code == 0 for code in codes.values())
            and alive
            and self.result["last_tick"] == ticks
            and self.answered == self.sc.sensors.count
        )

    def rmse(self) -> tuple[float, float]:
        """The worst sensor's stream map RMSE against the truth and the fusion centre's, over
        the cells the centre has seen (an unknown cell counts as 0)."""
        true = truth(self.sc)
        stream = self.maps.get(STREAM, np.full((1, self.seen.size), np.nan))
        worst = float(map_rmse(stream, true, self.seen).max())
        return worst, float(map_rmse(self.central, true, self.seen))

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
            "maps equal the reference's bit for bit": equal,
            "fusion centre's map equals the reference's bit for bit": self.centre_equal,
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


def books_error(result: dict[str, Any], gone: dict[str, Any] | None = None) -> float:
    """The streaming filter's swarm-wide books error (`agents.streaming.swarm_mass_error`);
    `gone` (sensor -> map) holds the books of incarnations that went, taken at their going,
    counted as crashed ones are: what they held then, lost."""
    books, links = ledgers(result["sensors"])
    crashed = [(int(i), m["books"], m["links"]) for i, m in (gone or {}).items() if m["books"]]
    return float(swarm_mass_error(books, links, crashed)) if books else float("nan")


def ledgers(maps: dict[str, Any]) -> tuple[dict[int, Any], dict[int, Any]]:
    """Each sensor's books and link books, from its map (as the follower writes them)."""
    books = {int(i): m["books"] for i, m in maps.items() if m["books"]}
    return books, {int(i): m["links"] for i, m in maps.items()}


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


def on_own_router(peers: dict[str, set[str]]) -> bool:
    return all(p == {f"127.0.0.1:{PORT}"} for p in peers.values())


def _show(links: Sequence[Link]) -> str:
    return ", ".join(f"{x.upper()}-{y.upper()}" for x, y in links)


def show_peers(peers: dict[str, set[str]]) -> str:
    return "; ".join(f"{h.upper()}: {', '.join(sorted(p))}" for h, p in peers.items())


def _realtime(spec: dict[str, Any], rate: float) -> dict[str, Any]:
    """`spec` with the world in real time at `rate` ticks a second."""
    emulator = cast("dict[str, Any]", spec["emulator"])
    timed = {"timing": "realtime", "tick_rate": rate}
    return {**spec, "name": f"{spec['name']}-rt", "emulator": {**emulator, **timed}}


def write_scenario(folder: Path, spec: dict[str, Any]) -> tuple[Path, Scenario]:
    path = folder / f"{spec['name']}.json"
    path.write_text(json.dumps(spec))
    return path, load_scenario(path)


def logs_folder(folder: Path) -> Path:
    logs = folder / "logs"
    logs.mkdir()
    return logs


def swarm_name(stem: str) -> str:
    return f"{stem}-{os.getpid()}-{secrets.token_hex(2)}"
