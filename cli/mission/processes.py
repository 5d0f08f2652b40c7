"""Our CLI's parts as real processes, started by hand (as on machines of their own), and waits
on what they say: their logs, the world's progress. Every wait is bounded by its caller or by
its own timeout."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from coopsense.protocol.bus import Inbox, Received
from coopsense.protocol.codec import decode
from coopsense.protocol.messages import WorldState


async def command_beside(args: Sequence[str], log: Path, what: str) -> None:
    """`python -m coopsense ARGS` in a process of its own until cancelled (then stopped as
    Ctrl-C stops it, killed after 10 s), its output in `log`; one that stops by itself says so
    on stderr, naming `what` it is, with the last line it wrote."""
    with log.open("ab") as out:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "coopsense", *args,
            stdin=asyncio.subprocess.DEVNULL, stdout=out, stderr=out, start_new_session=True,
        )  # fmt: skip
    try:
        code = await proc.wait()
        said = await asyncio.to_thread(_last_line, log)
        print(f"coopsense: the {what} stopped (exit {code}): {said}", file=sys.stderr)
    finally:
        if proc.returncode is None:
            proc.send_signal(signal.SIGINT)
            try:
                await asyncio.wait_for(proc.wait(), 10.0)
            except TimeoutError:
                proc.kill()
                await proc.wait()


def _last_line(log: Path) -> str:
    lines = log.read_text(errors="replace").strip().splitlines()
    return lines[-1] if lines else ""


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
