"""Our CLI's parts as real processes, started by hand (as on machines of their own), and waits
on what they say: their logs, the world's progress. Every wait is bounded by its caller or by
its own timeout."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from coopsense.protocol.bus import Inbox, Received
from coopsense.protocol.codec import decode
from coopsense.protocol.messages import WorldState


def spawn_part(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    """`python -m coopsense ARGS` in a session of its own (a signal reaches only it), its
    output (both streams) in `log`."""
    with log.open("wb") as out:
        return subprocess.Popen(  # noqa: S603 - our own interpreter and CLI
            [sys.executable, "-m", "coopsense", *args],
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
            start_new_session=True,
        )


def logged(log: Path, text: str, timeout: float) -> str:
    """The first line of `log` that holds `text`, once it is written; TimeoutError after
    `timeout` seconds, naming the log and the text."""
    deadline = time.monotonic() + timeout
    while True:
        for line in log.read_text().splitlines():
            if text in line:
                return line
        if time.monotonic() > deadline:
            raise TimeoutError(f"no {text!r} in {log} within {timeout:g} s")
        time.sleep(0.2)


async def world_at(states: Inbox[Received], tick: int) -> None:
    """Wait (bounded by the caller) for a world state of `tick` or later on `states`."""
    while max(decode(s.payload, WorldState).tick for s in await states.get_batch()) < tick:
        pass
