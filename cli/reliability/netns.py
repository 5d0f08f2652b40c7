"""Three hosts on one machine, as network namespaces: the several-routers checks'
(cli/reliability/routers.py) and tests/cli/mission/test_netns.py's.

`Hosts.create` makes the namespaces ``cs-<pid>-<hex>-a``, ``-b`` and ``-c``, brings ``lo`` up in
each and joins the hosts with one veth pair per link: a star (A-B, A-C: the default), a chain
(A-B, B-C) or a full mesh (A-B, B-C, A-C). Each link is its own /24, 10.231.N.0, where a host
keeps its own last octet (A .1, B .2, C .3), and its ends are called after the host they lead
to (``to-a``, ``to-b``, ``to-c``)::

    A 10.231.1.1 to-b ---- to-a 10.231.1.2 B      link A-B: 10.231.1.0/24
    A 10.231.2.1 to-c ---- to-a 10.231.2.3 C      link A-C: 10.231.2.0/24
    B 10.231.3.2 to-c ---- to-b 10.231.3.3 C      link B-C: 10.231.3.0/24

No host forwards, so a host reaches only its neighbours, each over their link and only at that
link's addresses (nor does the root namespace reach any of them). `Hosts.addr` names a host's
address on a link, `Hosts.set_link` brings a link down or up again (both ends, ``ip link set DEV
down|up`` in each namespace: a cable pulled and plugged back), `Hosts.spawn` runs a command
inside a host with ``ip netns exec``, and `Hosts.close` (or leaving ``with Hosts.create(...)``)
stops every process started in the hosts and deletes the namespaces. It needs root and
iproute2; where they are missing, `Hosts.create` raises NetnsUnavailableError.

Run as a module inside a host, this file follows a mission like ``coopsense run`` does, then
stops the swarm and writes what it saw as JSON::

    python -m coopsense.cli.reliability.netns follow -e tcp/10.231.1.1:7447 \\
        --scenario s.json --swarm x --ready ready.txt --out result.json [--progress tick.txt]

With ``--progress``, it keeps in that file the last tick it has seen (rewritten whole, at most
ten times a second), for a check that acts mid-mission (`last_tick`). ``snapshot`` writes, once,
the maps of every sensor the host reaches at that moment (as ``{"sensors": {id: map}}``), for a
check that looks at one side of a partition mid-mission; with ``--ready`` and ``--go`` it
connects, says so in the first file, and takes the maps once the second one exists::

    python -m coopsense.cli.reliability.netns snapshot -e tcp/127.0.0.1:7447 --swarm x \\
        --out maps.json [--ready ready.txt --go go.txt]

The package is imported by name, so this runs from any directory (the processes in the hosts
run in their log folder).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.coverage import mission_ticks
from coopsense.protocol.bus import Bus, BusConfig
from coopsense.protocol.codec import decode, encode
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import MapReply, RadioStats, Stop, WorldState
from coopsense.protocol.scenario import load_scenario

FOLLOWER = "coopsense.cli.reliability.netns"  # python -m FOLLOWER follow ...
HOSTS = ("a", "b", "c")
_OCTET = {"a": 1, "b": 2, "c": 3}  # a host's last octet, on every link it has
_SUBNET = {("a", "b"): 1, ("a", "c"): 2, ("b", "c"): 3}  # the third octet of each link's /24
Link = tuple[str, str]
STAR: tuple[Link, ...] = (("a", "b"), ("a", "c"))
CHAIN: tuple[Link, ...] = (("a", "b"), ("b", "c"))
MESH: tuple[Link, ...] = (("a", "b"), ("b", "c"), ("a", "c"))
_IP_TIMEOUT = 10.0
_SNAPSHOT_SECONDS = 5.0  # for the sensors a snapshot reaches to answer
_GO_SECONDS = 120.0  # for a snapshot's go

# The missions over the hosts: 6 sensors mowing a 4 x 4 area on a 9 x 9 grid, 70 ticks (a few
# seconds); half of the sensors on each of B and C (`coopsense agents --ids`).
SCENARIO: dict[str, Any] = {
    "name": "netns",
    "seed": 3,
    "field": {
        "components": [{"weight": 12.0, "mean": [0.5, 0.3], "cov": [[1.0, 0.1], [0.1, 1.0]]}]
    },
    "grid": {"x_min": -2, "x_max": 2, "y_min": -2, "y_max": 2, "cells_x": 9, "cells_y": 9},
    "sensors": {"count": 6, "start_corner": [-2.0, -2.0]},
    "coverage": {"speed": 2.0, "line_spacing": 2.0, "settle_ticks": 10},
    "emulator": {"start_timeout": 30, "round_timeout": 10, "control_timeout": 10},
    "consensus": {"maps": "all"},
}
GROUPS = {"b": "0-2", "c": "3-5"}
FloatArray = NDArray[np.float64]


class NetnsUnavailableError(RuntimeError):
    """``ip netns`` cannot be used on this machine; the message says why."""


def _binary(name: str) -> str:
    found = shutil.which(name)
    if found is None:
        raise NetnsUnavailableError(f"no `{name}` binary (install iproute2)")
    return found


def _run(args: Sequence[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(  # noqa: S603 - iproute2 with our own arguments
        list(args), capture_output=True, text=True, timeout=_IP_TIMEOUT, check=False
    )


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = _run([_binary("ip"), *args])
    if check and proc.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)} failed: {proc.stderr.strip()}")
    return proc


def link_of(x: str, y: str) -> Link:
    """The link between hosts ``x`` and ``y``, as the hosts name it (``("a", "b")``)."""
    pair = (min(x, y), max(x, y))
    if pair not in _SUBNET:
        raise ValueError(f"no link between {x!r} and {y!r}: hosts are {', '.join(HOSTS)}")
    return pair


def link_addr(host: str, peer: str) -> str:
    """``host``'s address on its link to ``peer`` (whether or not the hosts have that link)."""
    return f"10.231.{_SUBNET[link_of(host, peer)]}.{_OCTET[host]}"


def dev(host: str, peer: str) -> str:
    """The name, inside ``host``, of its end of the link to ``peer``."""
    link_of(host, peer)
    return f"to-{peer}"


@dataclass
class Hosts:
    """Namespaces a, b, c (see the module docstring) and the processes started in them."""

    names: dict[str, str]
    log_dir: Path
    links: tuple[Link, ...] = STAR
    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)
    created: list[str] = field(default_factory=list)

    @classmethod
    def create(cls, log_dir: Path, links: Sequence[Link] = STAR) -> Hosts:
        """Build the three hosts joined by ``links``; raises NetnsUnavailableError where ip
        netns cannot be used."""
        if os.geteuid() != 0:
            raise NetnsUnavailableError("network namespaces need root")
        _binary("ip")
        wanted = tuple(link_of(x, y) for x, y in links)
        if len(set(wanted)) != len(wanted):
            raise ValueError(f"a link given twice in {list(links)}")
        stem = f"cs-{os.getpid()}-{secrets.token_hex(2)}"
        hosts = cls({h: f"{stem}-{h}" for h in HOSTS}, log_dir, wanted)
        try:
            for name in hosts.names.values():
                added = _ip("netns", "add", name, check=False)
                if added.returncode != 0:
                    raise NetnsUnavailableError(
                        f"`ip netns add {name}` failed: {added.stderr.strip()}"
                    )
                hosts.created.append(name)
                probe = _ip("netns", "exec", name, "true", check=False)
                if probe.returncode != 0:
                    raise NetnsUnavailableError(
                        f"`ip netns exec {name} true` failed: {probe.stderr.strip()}"
                    )
                _ip("-n", name, "link", "set", "lo", "up")
            for x, y in wanted:
                # Created straight inside the namespaces: no name is taken in the root one.
                pair = ["type", "veth", "peer", "name", dev(y, x), "netns", hosts.names[y]]
                _ip("link", "add", dev(x, y), "netns", hosts.names[x], *pair)
                for here, there in ((x, y), (y, x)):
                    ns, end = hosts.names[here], dev(here, there)
                    _ip("-n", ns, "addr", "add", f"{link_addr(here, there)}/24", "dev", end)
                    _ip("-n", ns, "link", "set", end, "up")
        except BaseException as err:
            try:
                hosts.close()
            except RuntimeError as left:
                err.add_note(f"and then: {left}")
            raise
        return hosts

    def __enter__(self) -> Hosts:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        try:
            self.close()
        except RuntimeError as err:
            if exc is None:
                raise
            exc.add_note(f"and then: {err}")  # the first error is the one to report

    @staticmethod
    def existing() -> list[str]:
        """The names of every network namespace on the machine (``ip netns list``)."""
        out = _ip("netns", "list", check=False).stdout
        return [line.split()[0] for line in out.splitlines() if line.strip()]

    def addr(self, host: str, peer: str) -> str:
        """``host``'s address on its link to ``peer``, where ``peer`` reaches it."""
        if link_of(host, peer) not in self.links:
            raise ValueError(f"hosts {host} and {peer} have no link")
        return link_addr(host, peer)

    def set_link(self, x: str, y: str, *, up: bool) -> None:
        """Bring the link between ``x`` and ``y`` down or up, at both ends."""
        if link_of(x, y) not in self.links:
            raise ValueError(f"hosts {x} and {y} have no link")
        for here, there in ((x, y), (y, x)):
            state = "up" if up else "down"
            _ip("-n", self.names[here], "link", "set", dev(here, there), state)

    def link_up(self, host: str, peer: str) -> bool:
        """Whether ``host``'s end of its link to ``peer`` is administratively up."""
        out = _ip("-n", self.names[host], "-j", "link", "show", "dev", dev(host, peer)).stdout
        return "UP" in json.loads(out)[0]["flags"]

    def tcp_peers(self, host: str, pid: int) -> set[str]:
        """The remote ``address:port`` of every established TCP connection of ``pid`` in
        ``host`` (as ``ss`` shows it)."""
        ss = ["netns", "exec", self.names[host], _binary("ss"), "-Htnp", "state", "established"]
        out = _ip(*ss, check=False).stdout
        return {line.split()[3] for line in out.splitlines() if f"pid={pid}," in line}

    def spawn(self, host: str, name: str, args: Sequence[str]) -> subprocess.Popen[bytes]:
        """Start ``args`` inside ``host``, in ``log_dir``, logging to ``<log_dir>/<name>.log``.

        ``ip netns exec`` enters the namespace and then execs ``args``: the pid is the command's.
        """
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with (self.log_dir / f"{name}.log").open("wb") as log:
            proc = subprocess.Popen(  # noqa: S603 - our own interpreter and CLI, in a host
                [_binary("ip"), "netns", "exec", self.names[host], *args],
                cwd=self.log_dir,
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=env,
                start_new_session=True,
            )
        self.procs[name] = proc
        return proc

    def python(self, host: str, name: str, *args: str) -> subprocess.Popen[bytes]:
        """Run this interpreter inside ``host`` with ``args``, e.g. ``-m coopsense agents ...``."""
        return self.spawn(host, name, [sys.executable, *args])

    def pids(self, host: str) -> set[int]:
        """The pids of every process in ``host``'s network namespace."""
        out = _ip("netns", "pids", self.names[host], check=False).stdout
        return {int(p) for p in out.split()}

    def link_bytes(self, host: str, dev: str) -> tuple[int, int]:
        """(received, sent) bytes on ``dev`` inside ``host``."""
        out = _ip("-n", self.names[host], "-j", "-s", "link", "show", "dev", dev).stdout
        stats = json.loads(out)[0]["stats64"]
        return int(stats["rx"]["bytes"]), int(stats["tx"]["bytes"])

    def log(self, name: str, lines: int = 30) -> str:
        path = self.log_dir / f"{name}.log"
        text = path.read_text(errors="replace") if path.exists() else ""
        return "\n".join(text.splitlines()[-lines:])

    def logs(self, lines: int = 30) -> str:
        """The tail of every process's log, for error messages."""
        return "\n".join(f"--- {name} ---\n{self.log(name, lines)}" for name in self.procs)

    def wait_all(self, names: Sequence[str], timeout: float) -> dict[str, int | None]:
        """Wait up to ``timeout`` s in all for ``names`` to exit; their codes (None: running)."""
        deadline = time.monotonic() + timeout
        for name in names:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.procs[name].wait(timeout=max(0.0, deadline - time.monotonic()))
        return {name: self.procs[name].poll() for name in names}

    def stop_all(self, grace: float = 5.0) -> None:
        """SIGTERM every process started here (and its group), then SIGKILL after ``grace``."""
        for sig in (signal.SIGTERM, signal.SIGKILL):
            alive = [p for p in self.procs.values() if p.poll() is None]
            for proc in alive:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(proc.pid, sig)
            deadline = time.monotonic() + grace
            for proc in alive:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=max(0.1, deadline - time.monotonic()))

    def close(self) -> None:
        """Stop every process, kill whatever is left in the namespaces, delete them; raises
        RuntimeError if a namespace is still there afterwards."""
        self.stop_all()
        for name in self.created:
            # Anything still in a namespace of ours was started in these hosts.
            out = _ip("netns", "pids", name, check=False).stdout
            for pid in (int(p) for p in out.split()):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        for name in reversed(self.created):
            _ip("netns", "del", name, check=False)
        left = set(self.created) & set(self.existing())
        self.created.clear()
        if left:
            raise RuntimeError(f"network namespaces outlived their hosts: {sorted(left)}")


def wait_for(done: Callable[[], bool], timeout: float, what: str, hosts: Hosts) -> None:
    """Poll ``done`` until it holds; TimeoutError naming ``what`` (and the hosts' logs) after
    ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}\n{hosts.logs()}")
        time.sleep(0.05)


def known_or_nan(reply: dict[str, Any], row: int) -> FloatArray:
    """One map of a MapReply (as the follower writes it), NaN where it knows nothing."""
    known = np.array(reply["known"][row]) > 0
    return np.where(known, np.array(reply["estimate"][row], dtype=np.float64), np.nan)


def default_map(variant: str) -> str:
    """The map that `consensus.default_variant` names (as `coopsense run` reports it)."""
    return variant if variant == "stream" else f"{variant}-weighted"


# --- the follower, run inside host A ---------------------------------------------------------


async def _latest_replies(
    bus: Bus, selector: str, last_tick: int, want: int, seconds: float
) -> dict[str, MapReply]:
    """key -> the newest MapReply on ``selector``, until ``want`` keys reached ``last_tick``."""
    got: dict[str, MapReply] = {}
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for reply in await bus.get(selector, timeout=max(0.5, deadline - time.monotonic())):
            msg = decode(reply.payload, MapReply)
            if reply.key not in got or msg.tick >= got[reply.key].tick:
                got[reply.key] = msg
        if sum(m.tick >= last_tick for m in got.values()) >= want:
            break
        await asyncio.sleep(0.1)
    return got


def _map_json(msg: MapReply) -> dict[str, Any]:
    return {
        "tick": msg.tick,
        "source": msg.source,
        "variants": list(msg.variants),
        "estimate": msg.estimate.tolist(),
        "known": msg.known.tolist(),
        "counts": dict(msg.counts),
        "books": dict(msg.books),
        "links": dict(msg.links),
    }


def _note(path: Path, tick: int) -> None:
    """Write ``tick`` to ``path`` whole: a reader never sees half of it."""
    tmp = path.with_suffix(".tmp")
    tmp.write_text(f"{tick}\n")
    tmp.replace(path)


def last_tick(path: Path) -> int:
    """The last tick a follower run with ``--progress path`` has seen (-1: none yet)."""
    try:
        return int(path.read_text())
    except (FileNotFoundError, ValueError):
        return -1


async def follow(
    endpoint: str,
    scenario_file: Path,
    swarm: str,
    seconds: float,
    ready: Path,
    out: Path,
    progress: Path | None = None,
) -> int:
    """Follow the mission to its final WorldState, fetch the maps and counts, stop the swarm."""
    sc = load_scenario(scenario_file)
    keys, total, n = Keys(swarm), mission_ticks(sc), sc.sensors.count
    result: dict[str, Any] = {"final": False, "states": 0, "last_tick": -1, "ticks": total}
    bus = await Bus.open(BusConfig(mode="client", connect=[endpoint]))
    try:
        states = bus.subscribe(keys.world_state, maxlen=65536)
        await asyncio.to_thread(ready.write_text, "subscribed\n")
        deadline, noted, first = time.monotonic() + seconds, 0.0, math.nan
        while not result["final"] and time.monotonic() < deadline:
            try:
                items = await asyncio.wait_for(states.get_batch(), 0.5)
            except TimeoutError:
                continue
            for item in items:
                state = decode(item.payload, WorldState)
                first = time.monotonic() if math.isnan(first) else first
                result["states"] += 1
                result["last_tick"] = max(result["last_tick"], state.tick)
                result["final"] = result["final"] or state.final
            # from the first state heard to the last: the mission's pace, as this host saw it
            result["seconds"] = time.monotonic() - first
            if progress is not None and time.monotonic() >= noted + 0.1:
                noted = time.monotonic()
                await asyncio.to_thread(_note, progress, result["last_tick"])
        if result["final"]:
            maps = await _latest_replies(bus, keys.agent_map("*"), total - 1, n, 15.0)
            result["sensors"] = {
                str(keys.sensor_of(key)): _map_json(msg) for key, msg in maps.items()
            }
            fusion = await _latest_replies(bus, keys.fusion_map, total - 1, 1, 15.0)
            result["fusion"] = [_map_json(msg) for msg in fusion.values()]
            for reply in await bus.get(keys.radio_stats, timeout=10.0):
                radio = decode(reply.payload, RadioStats)
                result["radio"] = {
                    "sent": radio.sent.tolist(),
                    "delivered": radio.delivered.tolist(),
                    "dropped": radio.dropped.tolist(),
                    "rejected": dict(radio.rejected),
                }
    finally:
        with contextlib.suppress(Exception):
            bus.put(keys.stop, encode(Stop(reason="netns mission over")))
            await asyncio.sleep(0.2)
        await bus.close()
        await asyncio.to_thread(out.write_text, json.dumps(result))
    return 0 if result["final"] else 1


async def snapshot(
    endpoint: str, swarm: str, out: Path, ready: Path | None = None, go: Path | None = None
) -> int:
    """Write the maps of every sensor that answers within _SNAPSHOT_SECONDS (those this host
    reaches now), keyed by sensor id; a sensor beyond a cut link is simply absent. With
    ``ready`` and ``go``: connected, write ``ready``, then wait for ``go`` to exist (at most
    _GO_SECONDS) before asking, so that a check takes the maps at a moment of its own and not
    a process's start later. 1 if ``go`` never came."""
    keys = Keys(swarm)
    async with await Bus.open(BusConfig(mode="client", connect=[endpoint])) as bus:
        if ready is not None and go is not None:
            await asyncio.to_thread(ready.write_text, "connected\n")
            deadline = time.monotonic() + _GO_SECONDS
            while not await asyncio.to_thread(go.exists):
                if time.monotonic() > deadline:
                    return 1
                await asyncio.sleep(0.02)
        replies = await bus.get(keys.agent_map("*"), timeout=_SNAPSHOT_SECONDS)
    maps = {str(keys.sensor_of(r.key)): _map_json(decode(r.payload, MapReply)) for r in replies}
    await asyncio.to_thread(out.write_text, json.dumps({"sensors": maps}))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=f"python -m {FOLLOWER}")
    commands = parser.add_subparsers(dest="command", required=True)
    cmd = commands.add_parser("follow", help="follow a mission, fetch its maps, stop it")
    cmd.add_argument("-e", "--connect", required=True)
    cmd.add_argument("--scenario", type=Path, required=True)
    cmd.add_argument("--swarm", required=True)
    cmd.add_argument("--timeout", type=float, default=60.0)
    cmd.add_argument("--ready", type=Path, required=True)
    cmd.add_argument("--out", type=Path, required=True)
    cmd.add_argument("--progress", type=Path, default=None)
    shot = commands.add_parser("snapshot", help="write the maps of the sensors reached now")
    shot.add_argument("-e", "--connect", required=True)
    shot.add_argument("--swarm", required=True)
    shot.add_argument("--out", type=Path, required=True)
    shot.add_argument("--ready", type=Path, default=None)
    shot.add_argument("--go", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.command == "snapshot":
        return asyncio.run(snapshot(args.connect, args.swarm, args.out, args.ready, args.go))
    return asyncio.run(
        follow(
            args.connect,
            args.scenario,
            args.swarm,
            args.timeout,
            args.ready,
            args.out,
            args.progress,
        )
    )


if __name__ == "__main__":
    sys.exit(main())
