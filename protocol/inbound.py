"""The edge where bytes become messages: decode, check, count what is refused.

Nothing raised by a malformed, oversized, wrong-version or impersonating message ever leaves
`accept`: the message is dropped, counted by reason, and logged at most once per reason per
interval, so a flood of garbage cannot flood the log either.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable
from typing import TypeVar

from protocol.codec import DEFAULT_LIMITS, Limits, decode
from protocol.messages import Context, Message, Rejected

M = TypeVar("M", bound=Message)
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
    data: bytes,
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
    try:
        msg = decode(data, expect, limits)
        msg.check(ctx)
        if sender is not None and getattr(msg, "sender", sender) != sender:
            raise Rejected("impersonation", f"claims sender {getattr(msg, 'sender', None)}")
    except Rejected as err:
        rejects.reject(err.reason, str(err), key)
        return None
    except Exception as err:  # noqa: BLE001 - the edge must hold whatever a message does
        rejects.reject("decoder-error", repr(err), key)
        return None
    return msg
