"""Who runs which sensors: a batch claims its ids before it runs them, and the oldest claim wins.

A batch of sensors (`coopsense agents --ids ...`) holds one liveliness token for as long as it
runs, `<swarm>/claim/<stamp>/<ids>`: the stamp is the wall time of the claim in nanoseconds and
a random tag (so two claims never tie), the ids the batch's canonical spec (`keys.spec_of`).
Before it starts its sensors it declares its claim, gathers every claim of its swarm for a
moment (`SETTLE` seconds, so that a claim made at the same time on another machine reaches it)
and keeps its ids only if no older live claim holds any of them (`refused`). Every batch judges
the same claims by the same order, so of two that start together exactly one runs; a claim
lapses with its holder's liveliness (a crashed batch's with its session), so a batch started
again after a crash takes its ids back.
"""

from __future__ import annotations

import secrets
import time
from dataclasses import dataclass

from coopsense.protocol.keys import KeyError_, ids_of, spec_of

SETTLE = 0.5  # seconds to gather the swarm's claims before judging them


@dataclass(frozen=True, order=True)
class Claim:
    """One batch's claim: ordered by its stamp, oldest first."""

    stamp: str  # zero-padded wall-clock nanoseconds, '-', a random tag
    ids: tuple[int, ...]

    @classmethod
    def new(cls, ids: list[int], now_ns: int | None = None) -> Claim:
        now = time.time_ns() if now_ns is None else now_ns
        return cls(f"{now:020d}-{secrets.token_hex(4)}", tuple(sorted(ids)))

    @property
    def name(self) -> str:
        """The last two levels of its key: `<stamp>/<ids>`."""
        return f"{self.stamp}/{spec_of(self.ids)}"

    @classmethod
    def parse(cls, name: str) -> Claim:
        """The claim a key's last two levels name; raises KeyError_ on anything else."""
        stamp, _, spec = name.partition("/")
        head, _, tag = stamp.partition("-")
        if len(head) != 20 or not head.isdigit() or not tag or not tag.isalnum():
            raise KeyError_(f"{name!r} is not a claim")
        return cls(stamp, tuple(ids_of(spec)))

    @property
    def since(self) -> str:
        """When it was made, in local time to the second."""
        seconds = int(self.stamp.partition("-")[0]) / 1e9
        return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(seconds))


def refused(mine: Claim, live: set[Claim]) -> dict[int, Claim]:
    """The ids of `mine` that an older claim among `live` holds, each with the oldest such."""
    held: dict[int, Claim] = {}
    for other in sorted(live):
        if other >= mine:
            break
        for i in set(other.ids) & set(mine.ids):
            held.setdefault(i, other)
    return dict(sorted(held.items()))
