"""Three hosts on one machine, as network namespaces, for tests/cli/mission/test_netns.py.

`Hosts.create` makes the namespaces ``cs-<pid>-<hex>-a``, ``-b`` and ``-c``, brings ``lo`` up in
each and joins A to B and A to C with one veth pair each, addressed point to point::

    B 10.231.0.2 ---- veth ---- 10.231.0.1 A 10.231.0.1 ---- veth ---- 10.231.0.3 C

A has the one address 10.231.0.1 on both links, so B and C reach it at the same endpoint, as two
machines on a LAN reach a server (B and C do not reach each other, nor does the root namespace
reach any of them). `Hosts.spawn` runs a command inside a host with ``ip netns exec``, and
`Hosts.close` stops every process started in the hosts and deletes the namespaces.

Run as a module inside host A, this file follows a mission like ``coopsense run`` does, then
stops the swarm and writes what it saw as JSON::

    python -m tests.netns follow -e tcp/10.231.0.1:7447 --scenario s.json --swarm x \\
        --ready ready.txt --out result.json
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coopsense.agents.coverage import mission_ticks
from coopsense.protocol.bus import Bus, BusConfig
from coopsense.protocol.codec import decode, encode
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import MapReply, RadioStats, Stop, WorldState
from coopsense.protocol.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent
HOST_ADDR = {"a": "10.231.0.1", "b": "10.231.0.2", "c": "10.231.0.3"}
_IP_TIMEOUT = 10.0


class NetnsUnavailableError(RuntimeError):
    """``ip netns`` cannot be used on this machine; the message says why."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(
        ["ip", *args], capture_output=True, text=True, timeout=_IP_TIMEOUT, check=False
    )
    if check and proc.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)} failed: {proc.stderr.strip()}")
    return proc


@dataclass
class Hosts:
    """Namespaces a, b, c (see the module docstring) and the processes started in them."""

    names: dict[str, str]
    log_dir: Path
    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)
    created: list[str] = field(default_factory=list)

    @classmethod
    def create(cls, log_dir: Path) -> Hosts:
        """Build the three hosts; raises NetnsUnavailableError where ip netns cannot be used."""
        if os.geteuid() != 0:
            raise NetnsUnavailableError("network namespaces need root")
        if shutil.which("ip") is None:
            raise NetnsUnavailableError("no `ip` binary (install iproute2)")
        stem = f"cs-{os.getpid()}-{secrets.token_hex(2)}"
        hosts = cls({h: f"{stem}-{h}" for h in HOST_ADDR}, log_dir)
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
            a = hosts.names["a"]
            for peer in ("b", "c"):
                here, there = f"to-{peer}", "eth0"
                # Created straight inside the namespaces: no name is taken in the root one.
                pair = ["type", "veth", "peer", "name", there, "netns", hosts.names[peer]]
                _ip("link", "add", here, "netns", a, *pair)
                for ns, dev, local, remote in (
                    (a, here, HOST_ADDR["a"], HOST_ADDR[peer]),
                    (hosts.names[peer], there, HOST_ADDR[peer], HOST_ADDR["a"]),
                ):
                    _ip("-n", ns, "addr", "add", f"{local}/32", "peer", f"{remote}/32", "dev", dev)
                    _ip("-n", ns, "link", "set", dev, "up")
        except BaseException:
            hosts.close()
            raise
        return hosts

    def spawn(self, host: str, name: str, args: Sequence[str]) -> subprocess.Popen[bytes]:
        """Start ``args`` inside ``host``, logging to ``<log_dir>/<name>.log``.

        ``ip netns exec`` enters the namespace and then execs ``args``: the pid is the command's.
        """
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with (self.log_dir / f"{name}.log").open("wb") as log:
            proc = subprocess.Popen(
                ["ip", "netns", "exec", self.names[host], *args],
                cwd=REPO,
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

    def logs(self) -> str:
        """The tail of every process's log, for assertion messages."""
        return "\n".join(f"--- {name} ---\n{self.log(name)}" for name in self.procs)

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
        """Stop every process, kill whatever is left in the namespaces, delete them."""
        self.stop_all()
        for name in self.created:
            # Anything still in a namespace of ours was started by this test.
            out = _ip("netns", "pids", name, check=False).stdout
            for pid in (int(p) for p in out.split()):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        for name in reversed(self.created):
            _ip("netns", "del", name, check=False)
        self.created.clear()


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
    }


async def follow(
    endpoint: str, scenario_file: Path, swarm: str, seconds: float, ready: Path, out: Path
) -> int:
    """Follow the mission to its final WorldState, fetch the maps and counts, stop the swarm."""
    sc = load_scenario(scenario_file)
    keys, total, n = Keys(swarm), mission_ticks(sc), sc.sensors.count
    result: dict[str, Any] = {"final": False, "states": 0, "last_tick": -1, "ticks": total}
    bus = await Bus.open(BusConfig(mode="client", connect=[endpoint]))
    try:
        states = bus.subscribe(keys.world_state, maxlen=65536)
        await asyncio.to_thread(ready.write_text, "subscribed\n")
        deadline = time.monotonic() + seconds
        while not result["final"] and time.monotonic() < deadline:
            try:
                items = await asyncio.wait_for(states.get_batch(), 0.5)
            except TimeoutError:
                continue
            for item in items:
                state = decode(item.payload, WorldState)
                result["states"] += 1
                result["last_tick"] = max(result["last_tick"], state.tick)
                result["final"] = result["final"] or state.final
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
            bus.put(keys.stop, encode(Stop(reason="netns test over")))
            await asyncio.sleep(0.2)
        await bus.close()
        await asyncio.to_thread(out.write_text, json.dumps(result))
    return 0 if result["final"] else 1


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.netns")
    commands = parser.add_subparsers(dest="command", required=True)
    cmd = commands.add_parser("follow", help="follow a mission, fetch its maps, stop it")
    cmd.add_argument("-e", "--connect", required=True)
    cmd.add_argument("--scenario", type=Path, required=True)
    cmd.add_argument("--swarm", required=True)
    cmd.add_argument("--timeout", type=float, default=60.0)
    cmd.add_argument("--ready", type=Path, required=True)
    cmd.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    return asyncio.run(
        follow(args.connect, args.scenario, args.swarm, args.timeout, args.ready, args.out)
    )


if __name__ == "__main__":
    sys.exit(main())
