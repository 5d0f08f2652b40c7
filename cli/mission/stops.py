"""A Stop that someone else sent while `coopsense run` runs its mission.

Every part ends at a Stop on admin/stop (`protocol.lifecycle`), the world among them, so a
Stop that another tool sends mid-mission ends it there: nothing is left to answer for the
maps, and `run` says so (`MissionStoppedError`) instead of taking the world's exit for a
failure. `run`'s own Stop, at the end, goes out after its follower has stopped listening.
"""

from __future__ import annotations

import asyncio
import contextlib

from coopsense.protocol.bus import Inbox, InboxClosed, Received
from coopsense.protocol.checks import Rejected
from coopsense.protocol.codec import decode
from coopsense.protocol.messages import Stop


class MissionStoppedError(RuntimeError):
    """The mission was ended by a Stop on `key` at `tick` (the last tick the world began),
    for `reason` (the Stop's own): every part has stopped, so the mission has no result."""

    def __init__(self, key: str, tick: int, reason: str) -> None:
        super().__init__(f"stopped at tick {tick} by a Stop on {key} (reason {reason!r})")
        self.key, self.tick, self.reason = key, tick, reason


def _first_stop(items: list[Received]) -> tuple[str, Stop] | None:
    for item in items:
        with contextlib.suppress(Rejected):
            return item.key, decode(item.payload, Stop)
    return None


def stop_in(inbox: Inbox[Received]) -> tuple[str, Stop] | None:
    """The first valid Stop waiting in `inbox`, with its key (None: none came)."""
    return _first_stop(inbox.get_nowait_all())


async def stop_within(inbox: Inbox[Received], seconds: float) -> tuple[str, Stop] | None:
    """A Stop waiting in `inbox` or coming within `seconds` (a part that ended at one may be
    seen to end a moment before its Stop is heard here)."""
    found = stop_in(inbox)
    with contextlib.suppress(TimeoutError, InboxClosed):
        async with asyncio.timeout(seconds):
            while found is None:
                found = _first_stop(await inbox.get_batch())
    return found
