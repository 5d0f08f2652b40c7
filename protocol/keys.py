"""The key space, in one place: builders for every key and a parser for the per-sensor ones.

    coopsense/<swarm>/world/tick/<i>       world -> sensor i: its state and readings (TickMsg)
    coopsense/<swarm>/world/control/<i>    sensor i -> world: u_i (ControlMsg)
    coopsense/<swarm>/world/state          world -> radio, watchers: every position (WorldState)
    coopsense/<swarm>/world/history        queryable: the world's record of the mission
    coopsense/<swarm>/radio/tx/<i>         sensor i -> radio: a frame (Beacon, RoundFrame)
    coopsense/<swarm>/radio/rx/<i>         radio -> sensor i: delivered frames (RxBundle)
    coopsense/<swarm>/radio/stats          queryable: the radio's counts
    coopsense/<swarm>/fusion/readings      world -> fusion centre: every reading of a tick
    coopsense/<swarm>/fusion/map           queryable: the centralized map
    coopsense/<swarm>/agent/<i>/map        queryable: sensor i's fused maps and confidences
    coopsense/<swarm>/alive/<role>/<id>    liveliness tokens (role: world, radio, fusion, sensor)
    coopsense/<swarm>/admin/stop           anyone -> everyone: end the mission
    coopsense/<swarm>/admin/fault          anyone -> world, radio, sensor hosts: a Fault

A sensor uses only the keys that carry its own id, so it can run in any process on any machine.
"""

from __future__ import annotations

import re
from typing import Literal

ROOT = "coopsense"
Role = Literal["world", "radio", "fusion", "sensor"]
_SWARM = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
SensorKeyKind = Literal["tick", "control", "tx", "rx", "map"]


class KeyError_(ValueError):  # noqa: N818 - not an exception about a missing dict key
    """A key that is not in the key space."""


def check_swarm(swarm: str) -> str:
    """A swarm name is 1-64 letters, digits, '_' or '-' (no key-expression wildcards)."""
    if not _SWARM.match(swarm):
        raise KeyError_(f"swarm name {swarm!r} must be 1-64 of [A-Za-z0-9_-]")
    return swarm


class Keys:
    """Every key of one swarm."""

    def __init__(self, swarm: str) -> None:
        self.swarm = check_swarm(swarm)
        self.prefix = f"{ROOT}/{swarm}"

    def tick(self, i: int | str) -> str:
        return f"{self.prefix}/world/tick/{i}"

    def control(self, i: int | str) -> str:
        return f"{self.prefix}/world/control/{i}"

    def tx(self, i: int | str) -> str:
        return f"{self.prefix}/radio/tx/{i}"

    def rx(self, i: int | str) -> str:
        return f"{self.prefix}/radio/rx/{i}"

    def agent_map(self, i: int | str) -> str:
        return f"{self.prefix}/agent/{i}/map"

    def alive(self, role: Role | str, ident: int | str) -> str:
        return f"{self.prefix}/alive/{role}/{ident}"

    @property
    def world_state(self) -> str:
        return f"{self.prefix}/world/state"

    @property
    def world_history(self) -> str:
        return f"{self.prefix}/world/history"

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

    def sensor_of(self, key: str) -> tuple[SensorKeyKind, int]:
        """(kind, sensor id) of a per-sensor key; raises KeyError_ for anything else."""
        parts = key.split("/")
        if len(parts) < 5 or parts[0] != ROOT or parts[1] != self.swarm:
            raise KeyError_(f"{key!r} is not a key of swarm {self.swarm!r}")
        rest = parts[2:]
        kinds: dict[tuple[str, str], SensorKeyKind] = {
            ("world", "tick"): "tick",
            ("world", "control"): "control",
            ("radio", "tx"): "tx",
            ("radio", "rx"): "rx",
        }
        if len(rest) == 3 and (rest[0], rest[1]) in kinds:
            kind, ident = kinds[(rest[0], rest[1])], rest[2]
        elif len(rest) == 3 and rest[0] == "agent" and rest[2] == "map":
            kind, ident = "map", rest[1]
        else:
            raise KeyError_(f"{key!r} is not a per-sensor key")
        if not ident.isdigit() or len(ident) > 9:
            raise KeyError_(f"{key!r} does not end in a sensor id")
        return kind, int(ident)
