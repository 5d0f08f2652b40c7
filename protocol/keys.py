"""The key space, in one place: builders for every key and parsers for the per-host ones.

    coopsense/<swarm>/world/tick/<host>     world -> a host: its sensors' states and readings
    coopsense/<swarm>/world/control/<host>  a host -> world: its sensors' controls u_i
    coopsense/<swarm>/world/state           world -> radio, watchers: every position (WorldState)
    coopsense/<swarm>/world/history         queryable: the world's record of the mission
    coopsense/<swarm>/world/scenario        queryable: the scenario the swarm runs
    coopsense/<swarm>/radio/tx/<host>       a host -> radio: its sensors' frames (beacons, rounds)
    coopsense/<swarm>/radio/rx/<host>       radio -> a host: the frames its sensors hear (Delivery)
    coopsense/<swarm>/radio/stats           queryable: the radio's counts
    coopsense/<swarm>/fusion/readings       world -> fusion centre: every reading of a tick
    coopsense/<swarm>/fusion/map            queryable: the centralized map
    coopsense/<swarm>/agent/<i>/map         queryable: sensor i's fused maps and confidences
    coopsense/<swarm>/host/<host>/stats     queryable: a host's counts (refused, shed, bytes)
    coopsense/<swarm>/alive/<role>/<id>     liveliness (role: world, radio, fusion, sensor, host)
    coopsense/<swarm>/admin/stop            anyone -> everyone: end the mission
    coopsense/<swarm>/admin/fault           anyone -> world, radio, sensor hosts: a Fault

A host is a process running a batch of sensors; it is named by the ids it runs, in their
canonical spec (`spec_of`: sorted ranges, "0-9" or "0-4,7,9-10"), so any part that sees one
of its keys knows which sensors it speaks for. Messages travel per host: one message carries a
phase's frames of all its sensors, so the traffic is a few messages a phase whatever the
number of sensors. A sensor itself uses only its own id (its frames name it, its map and token
carry it), so it runs unchanged in any host on any machine.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from typing import Literal

ROOT = "coopsense"
Role = Literal["world", "radio", "fusion", "sensor", "host"]
_SWARM = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
_SPEC = re.compile(r"^\d{1,9}(-\d{1,9})?(,\d{1,9}(-\d{1,9})?)*$")
HostKeyKind = Literal["tick", "control", "tx", "rx"]
_MAX_IDS = 1_000_000


class KeyError_(ValueError):  # noqa: N818 - not an exception about a missing dict key
    """A key that is not in the key space."""


DEFAULT_SWARM = "default"  # the swarm every command joins unless told --swarm


def check_swarm(swarm: str) -> str:
    """A swarm name is 1-64 letters, digits, '_' or '-' (no key-expression wildcards)."""
    if not _SWARM.match(swarm):
        raise KeyError_(f"swarm name {swarm!r} must be 1-64 of [A-Za-z0-9_-]")
    return swarm


def spec_of(ids: Iterable[int]) -> str:
    """The canonical name of a set of sensor ids: sorted ranges, e.g. '0-4,7,9-10'."""
    parts: list[str] = []
    run: list[int] = []
    for i in sorted(set(ids)):
        if run and i == run[-1] + 1:
            run.append(i)
            continue
        if run:
            parts.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
        run = [i]
    if run:
        parts.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
    return ",".join(parts)


def ids_of(spec: str) -> list[int]:
    """The ids a host name stands for; raises KeyError_ unless it is a canonical spec."""
    if not _SPEC.match(spec):
        raise KeyError_(f"{spec!r} is not a host name (sensor ids like 0-9,12)")
    ids: list[int] = []
    for part in spec.split(","):
        lo, _, hi = part.partition("-")
        a, b = int(lo), int(hi or lo)
        if b < a or len(ids) + b - a >= _MAX_IDS:
            raise KeyError_(f"{spec!r} is not a host name (a range runs backwards or is huge)")
        ids.extend(range(a, b + 1))
    if spec_of(ids) != spec:
        raise KeyError_(f"{spec!r} is not a host name in canonical form ({spec_of(ids)})")
    return ids


_KEYS_REMEMBERED = 1024  # per-host keys whose parse is kept (a swarm has a few per host)


class Keys:
    """Every key of one swarm."""

    def __init__(self, swarm: str) -> None:
        self.swarm = check_swarm(swarm)
        self.prefix = f"{ROOT}/{swarm}"
        self._hosts_of: dict[str, tuple[HostKeyKind, str, list[int]]] = {}

    def tick(self, host: str) -> str:
        return f"{self.prefix}/world/tick/{host}"

    def control(self, host: str) -> str:
        return f"{self.prefix}/world/control/{host}"

    def tx(self, host: str) -> str:
        return f"{self.prefix}/radio/tx/{host}"

    def rx(self, host: str) -> str:
        return f"{self.prefix}/radio/rx/{host}"

    def host_stats(self, host: str) -> str:
        return f"{self.prefix}/host/{host}/stats"

    def agent_map(self, i: int | str) -> str:
        return f"{self.prefix}/agent/{i}/map"

    def alive(self, role: Role | str, ident: int | str) -> str:
        return f"{self.prefix}/alive/{role}/{ident}"

    def claim(self, name: str) -> str:
        """A batch's claim on its sensor ids (`protocol.claims`), a liveliness token."""
        return f"{self.prefix}/claim/{name}"

    @property
    def claims(self) -> str:
        return f"{self.prefix}/claim/**"

    def claim_of(self, key: str) -> str:
        """The claim's name (`<stamp>/<ids>`) in a claim key; raises KeyError_ otherwise."""
        rest = self._parts(key)
        if len(rest) != 3 or rest[0] != "claim":
            raise KeyError_(f"{key!r} is not a claim key")
        return f"{rest[1]}/{rest[2]}"

    @property
    def world_state(self) -> str:
        return f"{self.prefix}/world/state"

    @property
    def world_history(self) -> str:
        return f"{self.prefix}/world/history"

    @property
    def world_scenario(self) -> str:
        """Where the world answers the scenario it runs (`messages.ScenarioReply`)."""
        return f"{self.prefix}/world/scenario"

    @property
    def radio_stats(self) -> str:
        return f"{self.prefix}/radio/stats"

    @property
    def fusion_readings(self) -> str:
        return f"{self.prefix}/fusion/readings"

    @property
    def fusion_map(self) -> str:
        return f"{self.prefix}/fusion/map"

    @property
    def stop(self) -> str:
        return f"{self.prefix}/admin/stop"

    @property
    def fault(self) -> str:
        return f"{self.prefix}/admin/fault"

    def fault_ack(self, part: str) -> str:
        """Where a part acknowledges the faults it hears (`messages.FaultAck`)."""
        return f"{self.prefix}/admin/fault/ack/{part}"

    @property
    def fault_acks(self) -> str:
        return f"{self.prefix}/admin/fault/ack/*"

    @property
    def recorded(self) -> str:
        """Where the recorder says that its recording is whole (`messages.Recorded`)."""
        return f"{self.prefix}/record/done"

    def _parts(self, key: str) -> list[str]:
        parts = key.split("/")
        if len(parts) < 4 or parts[0] != ROOT or parts[1] != self.swarm:
            raise KeyError_(f"{key!r} is not a key of swarm {self.swarm!r}")
        return parts[2:]

    def host_of(self, key: str) -> tuple[HostKeyKind, str, list[int]]:
        """(kind, host name, its ids) of a per-host key; raises KeyError_ for anything else.
        (The few keys a swarm has are parsed once each: this is asked of every message.)"""
        known = self._hosts_of.get(key)
        if known is None:
            known = self._hosts_of[key] = self._host_of(key)
            if len(self._hosts_of) > _KEYS_REMEMBERED:
                self._hosts_of.pop(next(iter(self._hosts_of)))
        kind, name, ids = known
        return kind, name, list(ids)

    def _host_of(self, key: str) -> tuple[HostKeyKind, str, list[int]]:
        rest = self._parts(key)
        kinds: dict[tuple[str, str], HostKeyKind] = {
            ("world", "tick"): "tick",
            ("world", "control"): "control",
            ("radio", "tx"): "tx",
            ("radio", "rx"): "rx",
        }
        if len(rest) != 3 or (rest[0], rest[1]) not in kinds:
            raise KeyError_(f"{key!r} is not a per-host key")
        return kinds[(rest[0], rest[1])], rest[2], ids_of(rest[2])

    def sensor_of(self, key: str) -> int:
        """The sensor id of an agent/<i>/map key; raises KeyError_ for anything else."""
        rest = self._parts(key)
        if len(rest) != 3 or rest[0] != "agent" or rest[2] != "map":
            raise KeyError_(f"{key!r} is not a sensor's map key")
        if not rest[1].isdigit() or len(rest[1]) > 9:
            raise KeyError_(f"{key!r} does not name a sensor id")
        return int(rest[1])
