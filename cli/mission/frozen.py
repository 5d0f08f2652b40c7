"""A sensor process frozen past its lease (SIGSTOP then SIGCONT, a machine that froze) starts
again: the same command line, exec'd in place of the frozen process (same pid, so a supervisor
sees nothing), whose sensors rejoin from their checkpoints as new incarnations.

The exec happens as early as Python can act after the thaw: in the SIGCONT handler, which runs
before the event loop takes its next callback, so the stale actors never run again and
nothing from before the freeze is sent from Python; a freeze without SIGCONT is caught by a
look at the clock every `_LOOK` seconds. Decisions are `agents.freeze.FreezeWatch`'s.
"""

from __future__ import annotations

import asyncio
import os
import signal
import sys
import time
from types import FrameType

from coopsense.agents.freeze import FreezeWatch

_LOOK = 0.1  # seconds between looks at the clock


def _start_again(gap: float, lease: float) -> None:
    print(
        f"coopsense: this process was frozen for {gap:.1f} s, longer than the lease "
        f"({lease:g} s): its sensors were declared gone; starting again from their checkpoints",
        file=sys.stderr,
        flush=True,
    )
    os.execv(sys.executable, [sys.executable, *sys.orig_argv[1:]])  # noqa: S606 - ourselves


async def start_again_after_a_freeze(lease: float) -> None:
    """Until cancelled: start this process again once it finds it was frozen past `lease`."""
    watch = FreezeWatch(lease, time.monotonic())

    def look(*_: int | FrameType | None) -> None:
        gap = watch.look(time.monotonic())
        if gap is not None:
            _start_again(gap, lease)

    previous = signal.signal(signal.SIGCONT, look)
    try:
        while True:
            look()
            await asyncio.sleep(_LOOK)
    finally:
        signal.signal(signal.SIGCONT, previous)
