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

import numpy as np
from numpy.typing import NDArray

from coopsense.protocol.checks import Context, Rejected
from coopsense.protocol.codec import decode
from coopsense.protocol.frame_batch import read_frames, starts_of
from coopsense.protocol.frame_table import FrameRef, refs_in
from coopsense.protocol.frames import Batch, Beacon, Delivery, RoundFrame, WireMessage, read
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


def frames_heard(
    got: Delivery, ctx: Context, rejects_of: Callable[[int], RejectLog | None], key: str
) -> list[tuple[int, list[FrameRef]]]:
    """Each receiver of a checked Delivery, and the frames it hears: every frame read and
    checked once, with the others (`protocol.frame_batch`). A frame that is refused, or that is
    not of the sender the delivery names, is counted under its reason at every receiver here
    that would have heard it (`rejects_of(receiver)`; None: a receiver not here, left out)."""
    senders = got.get("senders").astype(np.int64)
    sizes = got.get("sizes").astype(np.int64)
    data = got.get("frames")
    read = read_frames(data, starts_of(sizes), sizes, ctx)
    refs: list[FrameRef | None] = [None] * len(senders)
    for where, table in read.tables.values():
        named = np.flatnonzero(table.sender == senders[where])
        for k, ref in zip(where[named].tolist(), refs_in(table, named.tolist()), strict=True):
            refs[k] = ref
    verdicts: dict[int, tuple[str, str]] = {}
    out = []
    picks, at = got.get("picks").tolist(), 0
    for receiver, count in zip(got.get("receivers").tolist(), got.get("counts").tolist(),
                               strict=True):  # fmt: skip
        mine = picks[at : at + count]
        at += count
        rejects = rejects_of(receiver)
        if rejects is None:
            continue
        heard = []
        for k in mine:
            ref = refs[k]
            if ref is not None:
                heard.append(ref)
                continue
            if k not in verdicts:
                verdicts[k] = _why(data, sizes, k, int(senders[k]), ctx)
            rejects.reject(*verdicts[k], key)
        out.append((receiver, heard))
    return out


def _why(
    data: NDArray[np.uint8], sizes: NDArray[np.int64], k: int, sender: int, ctx: Context
) -> tuple[str, str]:
    """Why frame k of a delivery was refused: the one-frame reader's reason and detail."""
    start = int(sizes[:k].sum())
    raw = data[start : start + int(sizes[k])].tobytes()
    log = RejectLog("why")
    if accept(raw, (Beacon, RoundFrame), ctx, log, sender=sender) is not None:
        return "invalid", "refused by the batch check, accepted alone"  # pragma: no cover
    reason = next(iter(log.counts))
    return reason, f"a frame of {sender}"


def frames_sent(
    batch: Batch, mine: set[int], ctx: Context, rejects: RejectLog, key: str
) -> dict[tuple[int, int], list[tuple[int, bytes]]]:
    """The frames of a checked Batch of one host's sensors (`mine`), by (tick, round): each
    (sender, bytes) read and checked at once with the others (`protocol.frame_batch`); one
    that is refused, not of a sensor of the host, or not of the sender the batch names, is
    counted under its reason."""
    ids = batch.get("ids").astype(np.int64)
    sizes = batch.get("sizes").astype(np.int64)
    data = batch.get("data")
    starts = starts_of(sizes)
    read = read_frames(data, starts, sizes, ctx)
    ours = np.isin(ids, np.fromiter(mine, dtype=np.int64, count=len(mine)))
    taken: dict[tuple[int, int], list[tuple[int, bytes]]] = {}
    refused = np.ones(len(ids), dtype=bool)
    raw = data.tobytes()
    begins, ends, senders = starts.tolist(), (starts + sizes).tolist(), ids.tolist()
    for where, table in read.tables.values():
        good = np.flatnonzero(ours[where] & (table.sender == ids[where]))
        refused[where[good]] = False
        at = where[good].tolist()
        for k, tick, round_ in zip(at, table.tick[good].tolist(), table.round[good].tolist(),
                                   strict=True):  # fmt: skip
            taken.setdefault((tick, round_), []).append((senders[k], raw[begins[k] : ends[k]]))
    for k in np.flatnonzero(refused).tolist():
        sender = int(ids[k])
        if not ours[k]:
            rejects.reject("impersonation", f"a frame of {sender}", key)
            continue
        raw = data[starts[k] : starts[k] + sizes[k]].tobytes()  # for its reason
        accept(raw, (Beacon, RoundFrame), ctx, rejects, key=key, sender=sender)
    return taken
