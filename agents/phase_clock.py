"""Real time: when each phase of a sensor's tick ends, and which frames it hands the node.

Sans-IO, after aioquic's timers: the clock is told the time (`now`) and what arrived, answers
its next deadline (`deadline`), and says when a phase is over and with which bundles; the
actor around it only sleeps until that deadline or the next message.

A tick's L + 1 phases (beacon, then the rounds) each last `phase_seconds`, counted from the
moment the tick started (the actor gives them an equal share of 90% of the tick). A phase ends
at its deadline, and nothing else ends it: the sensors of one host, which start a tick at the
same moment, then end each phase together and their frames leave in one message, and a frame
has its whole phase to arrive. (Ending a phase once every expected neighbour was heard made
the frames of the others, which the receiver had not heard a beacon from, late by
construction; measured on 20 sensors it doubled the share of late frames.) Bundles wait by
the (tick, round) they were sent for until the node's phase for that slot ends; the node then
gets that slot's frames and every older one's (too late for their own phase: the node lets only
the streaming filter take them).
Slots of ticks more than one behind the node's are shed unread, and between ticks the slots
of ticks the node has finished are handed over at once, so what was sent in a mission's last
rounds is not left in flight. A phase that ends more than half a phase after its deadline
counts as an overrun: the process is too busy to keep the schedule.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from typing import Generic, Protocol, TypeVar


class _Bundle(Protocol):
    @property
    def tick(self) -> int: ...
    @property
    def round(self) -> int: ...


B = TypeVar("B", bound=_Bundle)
Slot = tuple[int, int]


class PhaseClock(Generic[B]):
    """The phase deadlines of one sensor and the bundles waiting for their phase."""

    def __init__(self, phase_seconds: float) -> None:
        self.phase_seconds = phase_seconds
        self.deadline: float | None = None  # None: no tick running
        self.waiting: defaultdict[Slot, list[B]] = defaultdict(list)
        self.counts: Counter[str] = Counter()

    def start(self, now: float) -> None:
        """A tick started now: its first phase ends one phase from now."""
        self.deadline = now + self.phase_seconds

    def idle(self) -> None:
        """The tick is done (or abandoned): no deadline until the next one starts."""
        self.deadline = None

    def hold(self, bundle: B) -> None:
        """A bundle came: it waits for the phase of the slot it was sent for."""
        self.waiting[(bundle.tick, bundle.round)].append(bundle)

    def wait_for(self, now: float, idle_poll: float) -> float:
        """Seconds until the actor must look again (`idle_poll` when no tick runs)."""
        return idle_poll if self.deadline is None else max(self.deadline - now, 0.0)

    def phase_over(self, now: float) -> bool:
        """Whether the running phase ends now: its deadline has come."""
        return self.deadline is not None and now >= self.deadline

    def end_phase(self, now: float, slot: Slot) -> list[B]:
        """End the phase of `slot`: its bundles and every older slot's, in slot order; slots
        of ticks before the one before are shed. The next phase ends one phase later."""
        if self.deadline is not None:
            if now > self.deadline + self.phase_seconds / 2:
                self.counts["phase-overrun"] += 1
            self.deadline += self.phase_seconds
        for old in [k for k in self.waiting if k[0] < slot[0] - 1]:
            self.counts["shed-bundles"] += len(self.waiting.pop(old))
        return self._take(sorted(k for k in self.waiting if k <= slot))

    def late(self, completed_tick: int) -> list[tuple[Slot, list[B]]]:
        """Between ticks: the slots of ticks done, each with its bundles, in slot order."""
        slots = sorted(k for k in self.waiting if k[0] <= completed_tick)
        return [(slot, self.waiting.pop(slot)) for slot in slots]

    def clear(self) -> int:
        """Drop every waiting bundle (after a pause); returns how many there were."""
        dropped = sum(map(len, self.waiting.values()))
        self.waiting.clear()
        self.deadline = None
        return dropped

    def _take(self, slots: list[Slot]) -> list[B]:
        out: list[B] = []
        for slot in slots:
            out += self.waiting.pop(slot)
        return out
