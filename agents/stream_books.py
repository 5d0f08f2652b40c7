"""The streaming filter's books over a whole swarm, from each sensor's own (sans-IO).

Every sensor keeps its share of the books (`agents.stream_rows.StreamRows.books` and
`link_books`): what it took in, holds, sent on each of its links and credited on each link into
it. No sensor sees the others', so a frame counted twice, or a share created, shows only when
they are matched up. Over the whole swarm, what was taken in (readings, and own readings
restored from checkpoints) equals what is held, less what running sensors hold of a sensor
that is gone (*stranded*: all that passed between them, until they undo it), plus what is in
flight on the links between sensors that run (sent by one end and not credited by the other),
plus the crashed incarnations' own readings at their crash (*lost*: once every survivor has
undone a crashed sensor, that is all a crash takes), plus the rounding the undos dropped
(DESIGN.md §3.4, §3.5).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

Books = dict[str, float]
LinkBooks = dict[str, Any]
Crashed = Sequence[tuple[int, Books, LinkBooks]]  # (sensor, books, link books) at its crash


def swarm_mass_error(
    books: dict[int, Books], links: dict[int, LinkBooks], crashed: Crashed = ()
) -> float:
    """|held - stranded + in flight + lost + dust - taken in| of the information (z) over the
    whole swarm, relative to what was taken in, from each running sensor's `books` and
    `link_books` and each crashed incarnation's books at its crash (`crashed`).

    A frame counted twice, or a share created, shows here; so does an undo that one end of a
    link did and the other did not: the local books cannot see it.
    """
    in_flight, stranded = _flows(books, links)
    ledgers = _ledgers(books, crashed)
    total_in = sum(_taken_in(b) for b in ledgers)
    held = sum(b["held_z"] for b in books.values())
    dust = sum(b.get("dust_z", 0.0) for b in ledgers)
    lost = sum(b.get("own_z", 0.0) for _, b, _ in crashed)
    balance = held - stranded + in_flight + lost + dust
    return abs(balance - total_in) / total_in if total_in > 0 else 0.0


def stranded_mass(
    books: dict[int, Books], links: dict[int, LinkBooks], crashed: Crashed = ()
) -> float:
    """What running sensors hold of all that passed between them and a sensor gone (one not
    running, or an old incarnation of one), given back by their undos once they hear it is
    gone (signed: a sensor may have sent more than it took); relative to what the whole swarm
    took in."""
    return _share(_flows(books, links)[1], books, crashed)


def _flows(books: dict[int, Books], links: dict[int, LinkBooks]) -> tuple[float, float]:
    """(in flight, stranded) over the running sensors' links. In flight on a link j -> i
    between running incarnations: what j sent less what i credited (nothing, if i never held
    it). Stranded: what all that passed between a running sensor and one gone (not running,
    or its running incarnation began after their first link: an old one) brought the
    running one, which its undo of the gone gives back (`StreamRows.undo`)."""
    since = {i: b.get("since", float("-inf")) for i, b in books.items()}

    def gone(other: int, epoch: int) -> bool:
        return other not in since or epoch < since[other]

    stranded = 0.0
    old: set[tuple[int, int]] = set()  # (running sensor, gone one)
    for i, book in links.items():
        for j, first, z in book.get("net", ()):
            if gone(int(j), int(first)):
                stranded += z
                old.add((i, int(j)))
    credited: dict[tuple[int, int, int], float] = {}
    for i, book in links.items():
        for j, epoch, z in [*book["into"], *book["closed"]]:
            credited[(int(j), i, int(epoch))] = z
    in_flight = 0.0
    for j, book in links.items():
        for i, epoch, sent in [*book["out"], *book["closing"]]:
            if (j, int(i)) not in old and not gone(int(i), int(epoch)):
                in_flight += sent - credited.get((j, int(i), int(epoch)), 0.0)
    return in_flight, stranded


def _ledgers(books: dict[int, Books], crashed: Crashed) -> list[Books]:
    """Every incarnation's books: the running sensors', then the crashed ones' at their crash."""
    return [*books.values(), *(b for _, b, _ in crashed)]


def taken_in(books: dict[int, Books], crashed: Crashed = ()) -> float:
    """The information (z) the whole swarm took in: readings, and own readings restored."""
    return sum(_taken_in(b) for b in _ledgers(books, crashed))


def _share(z: float, books: dict[int, Books], crashed: Crashed) -> float:
    """`z` relative to what the whole swarm took in (0 if nothing was)."""
    total_in = taken_in(books, crashed)
    return z / total_in if total_in > 0 else 0.0


def _taken_in(book: Books) -> float:
    """Information (z) a sensor put into the swarm: its readings and any restored."""
    return book["injected_z"] + book.get("restored_z", 0.0)


def lost_mass(books: dict[int, Books], crashed: Crashed) -> float:
    """The own readings (z) crashed incarnations had at their crash (what undone crashes
    take), relative to what the whole swarm took in (theirs included, restored too)."""
    return _share(sum(b.get("own_z", 0.0) for _, b, _ in crashed), books, crashed)


def held_at_crash(books: dict[int, Books], crashed: Crashed) -> float:
    """The information (z) crashed incarnations held at their crash (what a crash took
    before undos), relative to what the whole swarm took in."""
    return _share(sum(b["held_z"] for _, b, _ in crashed), books, crashed)


def restored_mass(books: dict[int, Books], crashed: Crashed) -> float:
    """The own readings (z) incarnations restored from checkpoints, relative to what the whole
    swarm took in."""
    restored = sum(b.get("restored_z", 0.0) for b in _ledgers(books, crashed))
    return _share(restored, books, crashed)
