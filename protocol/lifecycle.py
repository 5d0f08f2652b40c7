"""How every part of the swarm lives on a bus: present while it serves, stopped all together.

`presence` holds a liveliness token and runs the part's query servers for as long as its main
loop runs, and takes both down however the loop ends. `run_parts` runs the parts of one process
until a Stop arrives on admin/stop, `stop` is set, or a part fails; then it stops every part and
waits for them a bounded time. Its exit code is 0 after a stop and 1 after a failure.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Callable, Coroutine, Sequence
from typing import Any, Protocol

from coopsense.protocol.bus import Bus, LivelinessEvent, Token
from coopsense.protocol.codec import encode
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import FaultAck

log = logging.getLogger("coopsense.parts")
STOP_GRACE = 5.0
WAIT_NOTICE = 5.0  # seconds between a waiting part's notices that it still waits
# A token that goes while this part's own link is steady is taken as its part's going after
# SETTLE seconds (the token's loss may be seen a moment before the link's). One that goes
# with the link (the router lost, restarted) is given REJOIN seconds once the link is back: a
# zenoh client retries its router every 1 s, backing off to every 4 s, and then declares its
# tokens again (DESIGN.md §7.3).
SETTLE = 0.3
REJOIN = 6.0


class StatedFailure(RuntimeError):  # noqa: N818 - a failure, not an error of ours
    """A part's failure that its message explains (logged without a traceback)."""


class Waiting:
    """When a part that waits should say so again: every `every` seconds from `since`."""

    def __init__(self, since: float, every: float = WAIT_NOTICE) -> None:
        self.since, self.every = since, every
        self.next = since + every

    def due(self, now: float) -> bool:
        if now < self.next:
            return False
        self.next = now + self.every
        return True


class Link:
    """Whether this part's session has its router, and since when without a break: told what
    `Bus.routers` says (sans-IO), it keeps `since`, None while the link is down and else the
    time it last came up (a new router, restarted on the same endpoint, is a new id: a break
    even if no look saw the link down), and counts the `breaks`."""

    def __init__(self) -> None:
        self.routers: frozenset[str] = frozenset()
        self.since: float | None = None
        self.breaks = 0
        self.down_at: float | None = None  # when the link was last seen down

    @property
    def up(self) -> bool:
        return self.since is not None

    def observe(self, routers: frozenset[str], now: float) -> bool:
        """What the session has now; True when the link just came back after a break."""
        before, self.routers = self.routers, routers
        if not routers:
            if self.since is not None:
                self.since, self.down_at = None, now
            return False
        # back after a break seen, or on another router (a break no look saw)
        back = self.down_at is not None if not before else not before & routers
        if back:
            self.breaks += 1
        if self.since is None or back:
            self.since = now
        return back

    def settled(self, lost_at: float, now: float, settle: float = SETTLE) -> bool:
        """Whether a token that went at `lost_at` is gone for good by `now`: the link is up,
        and it has stayed up `settle` seconds since the token went, or, when it broke after
        that, REJOIN seconds since it came back (see SETTLE)."""
        if self.since is None:
            return False
        if self.since <= lost_at:
            return now - lost_at >= settle
        return now - self.since >= max(REJOIN, settle)


class Departures:
    """Tokens gone but not yet taken for their parts' going, for a shell that tells its model
    only of real departures: a token also goes when the shell's own link to the router breaks
    (the router killed, restarted), and comes back, the same part, once the link is back.

    `went` and `came` as the tokens go and come; `due(settled)` gives, sorted, those gone for
    good, `settled(lost_at)` saying whether a loss at that time is (`Link.settled`)."""

    def __init__(self) -> None:
        self.lost: dict[str, float] = {}  # who -> when its token went

    def went(self, who: str, now: float) -> None:
        self.lost.setdefault(who, now)

    def came(self, who: str) -> bool:
        """The token is back; True if its loss was pending (its part never went)."""
        return self.lost.pop(who, None) is not None

    def due(self, settled: Callable[[float], bool]) -> list[str]:
        gone = sorted(who for who, at in self.lost.items() if settled(at))
        for who in gone:
            del self.lost[who]
        return gone

    def changes(
        self, events: Sequence[LivelinessEvent], prefix: str, link: Link, now: float
    ) -> list[tuple[str, bool]]:
        """What liveliness events under `prefix` mean for the parts, in order: (who, True) for
        a token that came, its part alive again at once; (who, False) for one that went, only
        once `link.settled` says so (now, or at a later call)."""
        out: list[tuple[str, bool]] = []
        for event in events:
            who = event.key.removeprefix(prefix)
            if event.alive:
                self.came(who)
                out.append((who, True))
            else:
                self.went(who, now)
        gone = self.due(lambda lost_at: link.settled(lost_at, now))
        return out + [(who, False) for who in gone]


class Part(Protocol):
    """Anything `run_parts` can run: a main loop and a way to end it."""

    async def run(self) -> None: ...

    def stop(self) -> None: ...


class Presence:
    """A part's liveliness token, which a paused part withdraws (as its lease would lapse)."""

    def __init__(self, bus: Bus, key: str) -> None:
        self.bus, self.key = bus, key
        self._token: Token | None = bus.token(key)

    def withdraw(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._token = None

    def restore(self) -> None:
        if self._token is None:
            self._token = self.bus.token(self.key)


@contextlib.asynccontextmanager
async def presence(
    bus: Bus, alive_key: str, *servers: Coroutine[Any, Any, None]
) -> AsyncIterator[Presence]:
    """A liveliness token on `alive_key` and the `servers` running, for the block's duration."""
    here = Presence(bus, alive_key)
    tasks = [asyncio.create_task(s) for s in servers]
    try:
        yield here
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        here.withdraw()


def acknowledge(bus: Bus, keys: Keys, ack: FaultAck) -> None:
    """A part's answer to a fault, on admin/fault/ack/<part> (a bus closing under us: nobody
    is left to tell)."""
    with contextlib.suppress(Exception):
        bus.put(keys.fault_ack(ack.part), encode(ack))


def causes(err: BaseException | None) -> str:
    """An exception and the chain of its causes, on one line: `sensor 4 failed: ValueError:
    ...`, so a failure's reason is in the log's first line, not only in a traceback."""
    parts: list[str] = []
    while err is not None:
        text = str(err)
        parts.append(
            text if isinstance(err, RuntimeError) and text else f"{type(err).__name__}: {text}"
        )
        err = err.__cause__
    return ": ".join(parts)


async def run_parts(bus: Bus, swarm: str, parts: Sequence[Part], stop: asyncio.Event) -> int:
    """Run `parts` until stopped or one fails; see the module docstring."""
    stop_inbox = bus.subscribe(Keys(swarm).stop, maxlen=16)
    tasks = {asyncio.create_task(p.run(), name=type(p).__name__): p for p in parts}
    watchers = [asyncio.create_task(stop_inbox.get()), asyncio.create_task(stop.wait())]
    done, _ = await asyncio.wait([*tasks, *watchers], return_when=asyncio.FIRST_COMPLETED)
    failed = [t for t in tasks if t in done and t.exception() is not None]
    for t in failed:
        err = t.exception()
        trace = None if isinstance(err, StatedFailure) else err
        log.error("%s failed: %s", t.get_name(), causes(err), exc_info=trace)
    for p in parts:
        p.stop()
    for w in watchers:
        w.cancel()
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(
            asyncio.gather(*tasks, *watchers, return_exceptions=True), STOP_GRACE
        )
    return 1 if failed else 0
