"""The edge where bytes become messages: decode, check, count what is refused.

Nothing raised by a malformed, oversized, wrong-version or impersonating message ever leaves
`accept`: the message is dropped, counted by reason, and logged at most once per reason per
interval, so a flood of garbage cannot flood the log either. Hot-path messages
(`protocol.frames`) are parsed and checked there; control-plane ones (`protocol.messages`)
are decoded by `protocol.codec` and validated by pydantic.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable
from typing import TypeVar, cast

from coopsense.protocol.checks import Context, Rejected
from coopsense.protocol.codec import decode
from coopsense.protocol.frames import Beacon, RoundFrame, WireMessage, read
from coopsense.protocol.messages import Message
from coopsense.protocol.wire import DEFAULT_LIMITS, Limits, peek

M = TypeVar("M", bound=Message | WireMessage)
log = logging.getLogger("coopsense.inbound")


class RejectLog:
    """Counts of refused messages by reason, with rate-limited logging."""

    def __init__(
        self, who: str, interval: float = 10.0, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.who = who
        self.interval = interval
        self.clock = clock
        self.counts: Counter[str] = Counter()
        self._last_logged: dict[str, float] = {}

    def reject(self, reason: str, detail: str, key: str) -> None:
        self.counts[reason] += 1
        now = self.clock()
        last = self._last_logged.get(reason)
        if last is None or now - last >= self.interval:
            self._last_logged[reason] = now
            log.warning(
                "%s dropped a message on %s (%s, %d so far): %s",
                self.who,
                key,
                reason,
                self.counts[reason],
                detail,
            )

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def accept(
    data: bytes | memoryview,
    expect: type[M] | tuple[type[M], ...],
    ctx: Context,
    rejects: RejectLog,
    *,
    key: str = "?",
    sender: int | None = None,
    limits: Limits = DEFAULT_LIMITS,
) -> M | None:
    """The message in `data` if it is well-formed, in range and (if `sender` is given) sent
    by that sensor; otherwise None, with the reason counted."""
    kinds = expect if isinstance(expect, tuple) else (expect,)
    try:
        msg: Message | WireMessage
        claimed: object
        if issubclass(kinds[0], WireMessage):
            hot = read(data, cast(tuple[type[WireMessage], ...], kinds), ctx, limits)
            msg, claimed = hot, hot.ident
        else:
            plain = decode(bytes(data), cast(tuple[type[Message], ...], kinds), limits)
            plain.check(ctx)
            msg, claimed = plain, getattr(plain, "sender", sender)
        if sender is not None and claimed != sender:
            raise Rejected("impersonation", f"claims sender {claimed}")
    except Rejected as err:
        rejects.reject(err.reason, str(err), key)
        return None
    except Exception as err:  # noqa: BLE001 - the edge must hold whatever a message does
        rejects.reject("decoder-error", repr(err), key)
        return None
    return cast(M, msg)


class SharedFrames:
    """The frames a process took from its sensors' bundles, each checked once.

    A frame is broadcast: every neighbour of its sender gets the same bytes in its own bundle,
    and a process hosting several of them would check it once per receiver. This keeps the
    last `size` frames it accepted, by their header, and hands the same (read-only) message
    out again for equal bytes; anything else is checked in full. What depends on the bundle
    (the sender the radio names) is still checked per delivery.
    """

    def __init__(self, ctx: Context, size: int = 4096) -> None:
        self.ctx, self.size = ctx, size
        self._taken: dict[tuple[int, ...], tuple[bytes, Beacon | RoundFrame]] = {}
        self.hits = 0

    def __len__(self) -> int:
        """Frames remembered now."""
        return len(self._taken)

    def take(
        self, raw: memoryview, sender: int, rejects: RejectLog, key: str
    ) -> Beacon | RoundFrame | None:
        head = peek(raw)
        memo = None
        data = bytes(raw)  # a copy is a memcpy; comparing a memoryview is item by item
        if head is not None:
            memo = (head.kind, head.ident, head.incarnation, head.tick, head.round, len(raw))
            seen = self._taken.get(memo)
            if seen is not None and seen[0] == data:
                if seen[1].ident != sender:
                    rejects.reject("impersonation", f"claims sender {seen[1].ident}", key)
                    return None
                self.hits += 1
                return seen[1]
        frame = cast(
            Beacon | RoundFrame | None,
            accept(data, (Beacon, RoundFrame), self.ctx, rejects, key=key, sender=sender),
        )
        if frame is not None and memo is not None:
            if len(self._taken) >= self.size:
                del self._taken[next(iter(self._taken))]
            self._taken[memo] = (data, frame)
        return frame
