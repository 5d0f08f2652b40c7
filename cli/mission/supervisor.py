"""The mission's worker processes under supervision, as Erlang/OTP's supervisors do it.

A sensor batch that dies (SIGKILL, out of memory, a crash) is started again with the same
arguments: its sensors rejoin the mission as new incarnations, from their checkpoints. A part
that dies too often is given up on: at most `max_restarts` restarts in any `period` seconds
(`RestartIntensity`, OTP's intensity and period), then the mission fails naming it. Any other
worker (the world, the radio) that dies ends the mission at once.
"""

from __future__ import annotations

import logging
import subprocess
import time
from collections import deque
from collections.abc import Callable

log = logging.getLogger("coopsense.run")

MAX_RESTARTS = 3
PERIOD = 60.0


class MissionFailedError(RuntimeError):
    """A part of the swarm died or the mission did not finish; the message says which."""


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
    ) -> None:
        self.start, self.restartable = start, restartable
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
                raise MissionFailedError(f"{name} exited early with code {code}")
            if not self.intensity.allow(now):
                i = self.intensity
                raise MissionFailedError(
                    f"{name} exited with code {code} after {i.max_restarts} restarts within "
                    f"{i.period:g} s: giving up"
                )
            self.restarts[name] = self.restarts.get(name, 0) + 1
            log.warning("%s exited with code %s; starting it again", name, code)
            self.workers[name] = self.start(name)
