"""The mission's worker processes under supervision, as Erlang/OTP's supervisors do it.

A sensor batch that dies (SIGKILL, out of memory, a crash) is started again with the same
arguments: its sensors rejoin the mission as new incarnations, from their checkpoints. A part
that dies too often is given up on: at most `max_restarts` restarts in any `period` seconds
(`RestartIntensity`, OTP's intensity and period), then the mission fails naming it. Any other
worker (the world, the radio) that dies ends the mission at once. A worker's failure is said
with its exit code (and the signal that ended it) and the last lines it wrote (`last_words`).
"""

from __future__ import annotations

import logging
import signal
import subprocess
import time
from collections import deque
from collections.abc import Callable, Mapping

log = logging.getLogger("coopsense.run")

MAX_RESTARTS = 3
PERIOD = 60.0


class MissionFailedError(RuntimeError):
    """A part of the swarm died or the mission did not finish; the message says which."""


TAIL_LINES = 20  # of a failed worker's output, in the mission's error


def exit_code(code: int) -> str:
    """`code -6 (SIGABRT)`: an exit code, and the signal a negative one stands for."""
    if code >= 0:
        return f"code {code}"
    try:
        return f"code {code} ({signal.Signals(-code).name})"
    except ValueError:
        return f"code {code}"


def failed(name: str, code: int, last_words: str, how: str = "exited", then: str = "") -> str:
    """What a worker's failure says: `world exited early with code -6 (SIGABRT)` (`how`:
    "exited early"), `then` after it, then the last lines it wrote, indented, if any."""
    said = f"{name} {how} with {exit_code(code)}{then}"
    lines = last_words.rstrip("\n").splitlines()
    if not lines:
        return said
    return f"{said}; the end of its output:\n" + "\n".join(f"    {line}" for line in lines)


def tail(text: str, lines: int = TAIL_LINES) -> str:
    """The last `lines` lines of `text`."""
    return "\n".join(text.rstrip("\n").splitlines()[-lines:])


class RestartIntensity:
    """At most `max_restarts` restarts in any `period` seconds (sans-IO: told the time)."""

    def __init__(self, max_restarts: int = MAX_RESTARTS, period: float = PERIOD) -> None:
        self.max_restarts, self.period = max_restarts, period
        self.at: deque[float] = deque()

    def allow(self, now: float) -> bool:
        """Whether a restart now stays within the intensity; if so, it is counted."""
        while self.at and self.at[0] <= now - self.period:
            self.at.popleft()
        if len(self.at) >= self.max_restarts:
            return False
        self.at.append(now)
        return True


class Supervisor:
    """The workers by name; `start(name)` starts (or starts again) the one of that name."""

    def __init__(
        self,
        start: Callable[[str], subprocess.Popen[bytes]],
        restartable: Callable[[str], bool],
        intensity: RestartIntensity | None = None,
        last_words: Callable[[str], str] = lambda _: "",
    ) -> None:
        """`last_words(name)`: the last lines the worker `name` wrote (stderr), for the
        failure's message."""
        self.start, self.restartable, self.last_words = start, restartable, last_words
        self.intensity = intensity or RestartIntensity()
        self.workers: dict[str, subprocess.Popen[bytes]] = {}
        self.restarts: dict[str, int] = {}

    def add(self, name: str) -> None:
        self.workers[name] = self.start(name)

    def check(self, now: float | None = None) -> None:
        """Start again each restartable worker that died; raises MissionFailedError naming
        one that may not be restarted, or one more restart than the intensity allows."""
        now = time.monotonic() if now is None else now
        for name, proc in list(self.workers.items()):
            code = proc.poll()
            if code is None:
                continue
            if not self.restartable(name):
                raise MissionFailedError(failed(name, code, self.last_words(name), "exited early"))
            if not self.intensity.allow(now):
                i = self.intensity
                then = f" after {i.max_restarts} restarts within {i.period:g} s: giving up"
                raise MissionFailedError(failed(name, code, self.last_words(name), then=then))
            self.restarts[name] = self.restarts.get(name, 0) + 1
            log.warning("%s; starting it again", failed(name, code, self.last_words(name)))
            self.workers[name] = self.start(name)

    def failures(self, codes: Mapping[str, int | None]) -> str:
        """What the workers that exited badly (`codes`: their exit codes at the end, None for
        one still running) say, one after another; empty if none did."""
        bad = {name: code for name, code in codes.items() if code not in (0, None)}
        return "\n".join(failed(name, code, self.last_words(name)) for name, code in bad.items())
