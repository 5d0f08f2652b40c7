"""The streaming filter's books over a whole swarm, from each sensor's own (sans-IO).

Every sensor keeps its share of the books (`agents.stream_rows.StreamRows.books` and
`link_books`): what it took in, holds, sent on each of its links and credited on each link into
it. No sensor sees the others', so a frame counted twice, or a share created, shows only when
they are matched up: over the whole swarm, what was taken in (readings, and mass restored from
checkpoints) equals what is held plus what is in flight on the links (sent by one end and not
credited by the other), and a crashed incarnation's books, taken at its crash, count what it
held then as lost (DESIGN.md §3.4).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

Books = dict[str, float]
LinkBooks = dict[str, Any]


def swarm_mass_error(
    books: dict[int, Books],
    links: dict[int, LinkBooks],
    crashed: Sequence[tuple[int, Books, LinkBooks]] = (),
) -> float:
    """|held + lost + in flight - injected| of the information (z) over the whole swarm,
    relative to what was injected, from each running sensor's `books` and `link_books` and
    each crashed incarnation's, taken at its crash (`crashed`: (sensor, books, link books));
    what a crashed one held then is lost (`lost_mass`).

    In flight on a link j -> i, live or dead and not yet taken back, is what j sent on it
    minus what i credited on it (nothing, if i never held it). A frame counted twice, or a
    share created, shows here; the local books cannot see it.
    """
    every = [*links.items(), *((i, lb) for i, _, lb in crashed)]
    credited = _credited(every)
    in_flight = 0.0
    for j, book in every:
        for i, epoch, sent in [*book["out"], *book["closing"], *book.get("forgot_out", ())]:
            in_flight += sent - credited.get((j, int(i), int(epoch)), 0.0)
    ledgers = _ledgers(books, crashed)
    total_in = sum(_taken_in(b) for b in ledgers)
    balance = sum(b["held_z"] for b in ledgers) + in_flight
    return abs(balance - total_in) / total_in if total_in > 0 else 0.0


def stranded_mass(
    books: dict[int, Books],
    links: dict[int, LinkBooks],
    crashed: Sequence[tuple[int, Books, LinkBooks]] = (),
) -> float:
    """What the links forgotten on a restart carried uncredited (sent less credited, as
    `swarm_mass_error` counts it), relative to what the whole swarm took in: stranded for
    good, since neither end will ever take it back."""
    every = [*links.items(), *((i, lb) for i, _, lb in crashed)]
    credited = _credited(every)
    stranded = sum(
        sent - credited.get((j, int(i), int(epoch)), 0.0)
        for j, book in every
        for i, epoch, sent in book.get("forgot_out", ())
    )
    return _share(stranded, books, crashed)


def _credited(every: list[tuple[int, LinkBooks]]) -> dict[tuple[int, int, int], float]:
    """(sender, receiver, epoch) -> what the receiver credited on that link, from every
    receiver's link books."""
    credited: dict[tuple[int, int, int], float] = {}
    for i, book in every:
        for j, epoch, z in [*book["into"], *book["closed"], *book.get("forgot_in", ())]:
            credited[(int(j), i, int(epoch))] = z
    return credited


def _ledgers(
    books: dict[int, Books], crashed: Sequence[tuple[int, Books, LinkBooks]]
) -> list[Books]:
    """Every incarnation's books: the running sensors', then the crashed ones' at their crash."""
    return [*books.values(), *(b for _, b, _ in crashed)]


def _share(
    z: float, books: dict[int, Books], crashed: Sequence[tuple[int, Books, LinkBooks]]
) -> float:
    """`z` relative to what the whole swarm took in (0 if nothing was)."""
    total_in = sum(_taken_in(b) for b in _ledgers(books, crashed))
    return z / total_in if total_in > 0 else 0.0


def _taken_in(book: Books) -> float:
    """Information (z) a sensor put into the swarm: its readings and any restored mass."""
    return book["injected_z"] + book.get("restored_z", 0.0)


def lost_mass(books: dict[int, Books], crashed: Sequence[tuple[int, Books, LinkBooks]]) -> float:
    """The information (z) crashed incarnations held at their crash, relative to what the
    whole swarm took in (theirs included, restored mass too)."""
    return _share(sum(b["held_z"] for _, b, _ in crashed), books, crashed)


def restored_mass(
    books: dict[int, Books], crashed: Sequence[tuple[int, Books, LinkBooks]]
) -> float:
    """The information (z) incarnations restored from checkpoints, relative to what the whole
    swarm took in."""
    restored = sum(b.get("restored_z", 0.0) for b in _ledgers(books, crashed))
    return _share(restored, books, crashed)
