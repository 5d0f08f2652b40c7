"""Whether this process was frozen for longer than its lease, sans-IO (told the time).

A process stopped by SIGSTOP, or on a machine that froze, keeps its state but not its place
in the swarm: once its lease lapsed the router dropped its session, the world declared its
sensors gone and the swarm went on without them. What it holds is stale, and what it had
queued must not reach the swarm. `FreezeWatch` tells the shell when that happened (a gap
between two looks longer than the lease, on a clock that runs while the process is
stopped), so that the shell can start the process again, its sensors rejoining from their
checkpoints as new incarnations, as after a crash.
"""

from __future__ import annotations


class FreezeWatch:
    """Looks at the clock; says how long the process was frozen, once, when that was longer
    than `lease` seconds (a shorter stall is the loop being busy, and changes nothing)."""

    def __init__(self, lease: float, now: float) -> None:
        if not lease > 0:
            raise ValueError(f"lease {lease!r} must be above 0 s")
        self.lease, self.last = lease, now

    def look(self, now: float) -> float | None:
        """The gap since the last look if it was longer than the lease, else None."""
        gap, self.last = now - self.last, max(self.last, now)
        return gap if gap > self.lease else None
