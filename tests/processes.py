"""Our CLI as real processes, for the tests that run parts by hand, and the world's progress
(spawn and world_at are the library's, cli/mission/processes.py)."""

import json
import time
from pathlib import Path

import pytest

from coopsense.cli.mission.processes import logged, world_at
from coopsense.cli.mission.processes import spawn_part as spawn
from coopsense.protocol.bus import Inbox, LivelinessEvent, Received
from coopsense.protocol.codec import decode
from coopsense.protocol.messages import WorldState


async def world_final(states: Inbox[Received]) -> None:
    """Wait (bounded by the caller) for the world's final state: the mission's end."""
    while not any(decode(s.payload, WorldState).final for s in await states.get_batch()):
        pass


def log_line(path: Path, text: str, timeout: float) -> str:
    """The first line of a process's log that holds `text`, once it is written (the
    library's `logged`); the test fails with the log if none comes within `timeout`."""
    try:
        return logged(path, text, timeout)
    except TimeoutError as err:
        pytest.fail(f"{err}:\n{path.read_text()}")


def wait_for_json(path: Path, timeout: float) -> dict[str, object]:
    """The JSON document at `path` once it is written whole (bounded by `timeout`)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError):  # not written yet, or half written
            time.sleep(0.2)
            continue
        assert isinstance(doc, dict)
        return doc
    pytest.fail(f"{path} was not written within {timeout} s")


async def token_event(inbox: Inbox[LivelinessEvent], key: str, *, alive: bool) -> None:
    """Wait for the token `key` to appear (alive) or go (bounded by the caller)."""
    while True:
        for event in await inbox.get_batch():
            if event.key == key and event.alive == alive:
                return


__all__ = ["log_line", "spawn", "token_event", "wait_for_json", "world_at", "world_final"]
