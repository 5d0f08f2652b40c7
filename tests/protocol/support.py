"""What the protocol tests share: valid hot-path messages of every kind, with every block
filled, generated from a seed; random changes to valid bytes; the documented verdicts.

`sample(kind, seed)` builds a message that the checks of `protocol.frames` must accept: ids
below n and cells below C, strictly increasing where docs/WIRE.md says sorted (and within each
block where it says sorted in blocks), sizes that add up, positive variances, finite floats.
Everything else is drawn over its whole range: ints up to the type's limit, floats from every
exponent (subnormals, -0.0, the largest finite ones), 32-bit header fields. `least` and `most`
bound the rows of each block: up to 16 rows the checks take their list paths, above 16 their
numpy ones (`protocol.checks._SHORT`), so the big samples exercise the other code.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.protocol.checks import Context
from coopsense.protocol.frames import (
    Batch,
    Beacon,
    ControlMsg,
    Delivery,
    RoundFrame,
    TickMsg,
    WireMessage,
)
from coopsense.protocol.inbound import RejectLog

AnyArray = NDArray[Any]

# every reason docs/WIRE.md says a message is counted under (accept counts any exception of a
# decoder that is not a verdict under "decoder-error", which is not one of them)
DOCUMENTED = frozenset(
    (
        "truncated",
        "oversized",
        "malformed",
        "bad-magic",
        "wrong-version",
        "unknown-kind",
        "unexpected-kind",
        "invalid",
        "out-of-range",
        "non-finite",
        "impersonation",
        "not-mine",
    )
)


class Verdicts(RejectLog):
    """A RejectLog that keeps each verdict's detail, to see which field it names."""

    def __init__(self) -> None:
        super().__init__("test")
        self.details: list[str] = []

    def reject(self, reason: str, detail: str, key: str) -> None:
        super().reject(reason, detail, key)
        self.details.append(detail)


class Counts(RejectLog):
    """A RejectLog that only counts (thousands of verdicts need no log lines)."""

    def reject(self, reason: str, detail: str, key: str) -> None:
        self.counts[reason] += 1


I4, I8, F8, U1 = "<i4", "<i8", "<f8", "|u1"
I8_MAX = 2**63 - 1
SMALL = Context(n_sensors=20, n_cells=625, dims=2, user_filters=3)
BIG = Context(n_sensors=200, n_cells=5000, dims=3, user_filters=40)

# finite doubles a generator is unlikely to draw but a codec must keep bit for bit
SPECIAL = np.array(
    [0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, -1.0, 1.0]
)


@dataclass
class Sample:
    """A valid message: its class, header fields and blocks, and the swarm it is valid in."""

    cls: type[WireMessage]
    ident: int
    tick: int
    blocks: dict[str, AnyArray]
    ctx: Context
    incarnation: int = 0
    round: int = 0
    degree: int = 0
    inner: list[bytes] = field(default_factory=list)  # a Batch's or Delivery's messages

    def message(self, blocks: dict[str, AnyArray] | None = None) -> WireMessage:
        return self.cls(
            self.ident,
            self.tick,
            self.blocks if blocks is None else blocks,
            incarnation=self.incarnation,
            round_=self.round,
            degree=self.degree,
        )

    def encode(self, blocks: dict[str, AnyArray] | None = None) -> bytes:
        return self.message(blocks).encode()

    @property
    def expect(self) -> tuple[type[WireMessage], ...]:
        """What the hot path's receiver of this kind accepts (`accept`'s `expect`)."""
        return (Beacon, RoundFrame) if self.cls in (Beacon, RoundFrame) else (self.cls,)

    @property
    def sender(self) -> int | None:
        """The sender the receiver knows from the key or the batch (`accept`'s `sender`)."""
        return self.ident if self.cls in (Beacon, RoundFrame, ControlMsg) else None


class Gen:
    """Draws from one seeded generator; rows of every block in [least, most]."""

    def __init__(self, rng: np.random.Generator, ctx: Context, least: int, most: int) -> None:
        self.rng, self.ctx, self.least, self.most = rng, ctx, least, most

    def fewer(self, most: int) -> Gen:
        """The same draws, with blocks of 1 to `most` rows (the messages inside a container)."""
        return Gen(self.rng, self.ctx, 1, most)

    def rows(self, least: int | None = None) -> int:
        return int(self.rng.integers(self.least if least is None else least, self.most + 1))

    def u32(self) -> int:
        return int(self.rng.integers(0, 2**32))

    def sorted_below(self, bound: int, k: int) -> AnyArray:
        """k distinct values below `bound`, increasing."""
        return np.sort(self.rng.choice(bound, size=k, replace=False)).astype(I4)

    def ids(self, k: int | None = None) -> AnyArray:
        return self.sorted_below(self.ctx.n_sensors, self.rows() if k is None else k)

    def cells(self, k: int | None = None) -> AnyArray:
        return self.sorted_below(self.ctx.n_cells, self.rows() if k is None else k)

    def floats(self, *shape: int, positive: bool = False) -> AnyArray:
        """Finite doubles from every exponent, with the special ones mixed in."""
        bits = self.rng.integers(0, 2**64, size=shape, dtype=np.uint64)
        values = bits.view(F8).copy()
        bad = ~np.isfinite(values)
        values[bad] = self.rng.choice(SPECIAL, size=int(bad.sum()))
        special = self.rng.random(shape) < 0.15
        values[special] = self.rng.choice(SPECIAL, size=int(special.sum()))
        if positive:
            values = np.abs(values)
            values[values == 0] = 5e-324
        return values.astype(F8)

    def at_least(self, low: int, *shape: int) -> AnyArray:
        """int64 values >= low, some at the floor and some at the top of the range."""
        values = self.rng.integers(low, I8_MAX, size=shape, dtype=np.int64, endpoint=True)
        small = self.rng.random(shape) < 0.5
        values[small] = self.rng.integers(low, low + 50, size=int(small.sum()))
        edge = self.rng.random(shape) < 0.15
        values[edge] = self.rng.choice([low, low + 1, I8_MAX], size=int(edge.sum()))
        return values.astype(I8)

    def repeated_ids(self, k: int) -> AnyArray:
        """k sensors, sorted, repeats allowed (a sensor may have several dead links)."""
        return np.sort(self.rng.integers(0, self.ctx.n_sensors, size=k)).astype(I4)

    def sizes(self, k: int, first: int) -> AnyArray:
        """k block sizes, some 0, the first at least `first` (so the blocks are not empty)."""
        sizes = self.rng.integers(0, 6, size=k)
        sizes[0] = max(int(sizes[0]), first)
        return sizes.astype(I4)

    def cells_in_blocks(self, sizes: AnyArray) -> AnyArray:
        return np.concatenate([self.cells(int(s)) for s in sizes]).astype(I4)

    def position(self) -> AnyArray:
        return self.floats(self.ctx.dims)


def round_frame(g: Gen) -> Sample:
    m, to, heard = g.rows(), g.ids(), g.ids()
    base_to = np.sort(g.rng.choice(to, size=min(len(to), g.rows()), replace=False))
    base_sizes = g.sizes(len(base_to), first=2)
    closed = g.rows()
    closed_sizes = g.sizes(closed, first=2)
    paper, ratio = g.rows(), g.rows()
    base_cells = g.cells_in_blocks(base_sizes)
    closed_cells = g.cells_in_blocks(closed_sizes)
    blocks = {
        "stream.cells": g.cells(m),
        "stream.to": to,
        "stream.to_link": np.column_stack([g.at_least(0, len(to)), g.at_least(-1, len(to))]),
        "stream.from": heard,
        "stream.from_link": g.at_least(-1, len(heard), 3),
        "stream.base_to": base_to.astype(I4),
        "stream.base_sizes": base_sizes,
        "stream.base_cells": base_cells,
        "stream.closed_to": g.repeated_ids(closed),
        "stream.closed_link": np.column_stack(
            [g.at_least(0, closed), closed_sizes.astype(I8)]
        ).astype(I8),
        "stream.closed_cells": closed_cells,
        "stream.reclaimed_to": g.repeated_ids(r := g.rows()),
        "stream.reclaimed_epoch": g.at_least(0, r),
        "stream.upto": g.at_least(0, 1),
        "paper.cells": g.cells(paper),
        "ratio.cells": g.cells(ratio),
        "stream.sigma": g.floats(m, 2),
        "stream.base": g.floats(len(base_cells), 2),
        "stream.closed_rho": g.floats(len(closed_cells), 2),
        "paper.degree": g.floats(paper),
        "paper.state": g.floats(paper, 4),
        "ratio.state": g.floats(ratio, 2),
        **user_sections(g),
    }
    sender = int(g.rng.integers(0, g.ctx.n_sensors))
    return Sample(
        RoundFrame,
        sender,
        g.u32(),
        blocks,
        g.ctx,
        incarnation=g.u32(),
        round=int(g.rng.integers(1, 1001)),
        degree=int(g.rng.integers(0, 2**16)),
    )


def user_sections(g: Gen) -> dict[str, AnyArray]:
    """The user filters' section (protocol.user_arrays): some filters' slots, each with its
    cells (the first section at least 2) and 1 to 3 arrays of 1 to 3 columns, the first of
    each section one float64 row per cell, the others free float64 or int64 of 1 to 4 rows
    (the first section's second one int64), every array's name of 1 to 8 letters, digits or _,
    none twice in a section (so every block has rows)."""
    slots = g.sorted_below(g.ctx.user_filters, min(g.rows(), g.ctx.user_filters))
    alphabet = np.frombuffer(
        b"abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_", "u1"
    )
    heads, cells, shapes, names = [], [], [], []
    values: dict[int, list[AnyArray]] = {0: [], 1: []}
    for k, slot in enumerate(slots.tolist()):
        n_cells, n_arrays = (
            g.rows(2 if k == 0 else None),
            int(g.rng.integers(2 if k == 0 else 1, 4)),
        )
        heads.append((slot, n_cells, n_arrays))
        cells.append(g.cells(n_cells))
        for a in range(n_arrays):
            # its index first: no name twice in a section
            name = np.concatenate(
                [[alphabet[a]], g.rng.choice(alphabet, size=int(g.rng.integers(0, 8)))]
            )
            cols = int(g.rng.integers(1, 4))
            rows = n_cells if a == 0 else int(g.rng.integers(1, 5))
            kind = 0 if a == 0 else (1 if k == 0 and a == 1 else int(g.rng.integers(0, 2)))
            shapes.append((len(name), cols, rows, kind))
            names.append(name)
            values[kind].append(
                g.floats(rows * cols) if kind == 0 else g.at_least(-(2**63), rows * cols)
            )
    return {
        "user.sections": np.array(heads, I4),
        "user.cells": np.concatenate(cells).astype(I4),
        "user.arrays": np.array(shapes, I4),
        "user.names": np.concatenate(names).astype(U1),
        "user.ints": np.concatenate(values[1]).astype(I8),
        "user.values": np.concatenate(values[0]).astype(F8),
    }


def tick(g: Gen) -> Sample:
    k = g.rows()
    blocks = {
        "cells": g.cells(k),
        "q": g.position(),
        "p": g.position(),
        "values": g.floats(k),
        "variances": g.floats(k, positive=True),
    }
    return Sample(TickMsg, int(g.rng.integers(0, g.ctx.n_sensors)), g.u32(), blocks, g.ctx)


def beacon(g: Gen) -> Sample:
    k = g.rows()
    blocks = {
        "paper.cells": g.cells(k),
        "q": g.position(),
        "p": g.position(),
        "paper.variances": g.floats(k, positive=True),
        **user_sections(g),
    }
    sender = int(g.rng.integers(0, g.ctx.n_sensors))
    return Sample(Beacon, sender, g.u32(), blocks, g.ctx, incarnation=g.u32())


def control(g: Gen) -> Sample:
    sender = int(g.rng.integers(0, g.ctx.n_sensors))
    return Sample(ControlMsg, sender, g.u32(), {"u": g.position()}, g.ctx, incarnation=g.u32())


def _inner(g: Gen, k: int) -> list[tuple[int, bytes]]:
    """k valid ticks, each for its sensor, a few at the same sensor, sorted by sensor."""
    msgs = [tick(g.fewer(4)) for _ in range(k)]
    msgs[1].ident = msgs[0].ident  # a host's batch may carry two messages of one sensor
    return sorted(((m.ident, m.encode()) for m in msgs), key=lambda m: m[0])


def batch(g: Gen) -> Sample:
    messages = _inner(g, g.rows(least=max(g.least, 3)))
    blocks = {
        "ids": np.array([i for i, _ in messages], I4),
        "sizes": np.array([len(raw) for _, raw in messages], I4),
        "data": np.frombuffer(b"".join(raw for _, raw in messages), np.uint8),
    }
    return Sample(Batch, 0, 0, blocks, g.ctx, inner=[raw for _, raw in messages])


def delivery(g: Gen) -> Sample:
    frames = [round_frame(g.fewer(3)) for _ in range(g.rows())]
    senders = g.ids(len(frames))
    for f, s in zip(frames, senders.tolist(), strict=True):
        f.ident = s
    raw = [f.encode() for f in frames]
    receivers = g.ids()
    counts = g.sizes(len(receivers), first=2).clip(max=len(frames))
    picks = np.concatenate([g.sorted_below(len(frames), int(c)) for c in counts]).astype(I4)
    blocks = {
        "senders": senders,
        "sizes": np.array([len(r) for r in raw], I4),
        "frames": np.frombuffer(b"".join(raw), np.uint8),
        "receivers": receivers,
        "counts": counts,
        "picks": picks,
    }
    r = int(g.rng.integers(1, 1001))
    return Sample(Delivery, 0, g.u32(), blocks, g.ctx, round=r, inner=raw)


MAKERS = {
    "round-frame": round_frame,
    "tick": tick,
    "beacon": beacon,
    "control": control,
    "batch": batch,
    "delivery": delivery,
}


def sample(kind: str, seed: int, *, big: bool = False, least: int = 1) -> Sample:
    """A valid message of `kind` (a key of MAKERS), every block of its layout filled."""
    ctx, most = (BIG, 40) if big else (SMALL, 16)
    rng = np.random.default_rng(seed)
    return MAKERS[kind](Gen(rng, ctx, max(least, 17) if big else least, most))


# words a structure-aware mutation writes over an aligned slot: NaNs (quiet, with a payload,
# signalling, negative), infinities, and the integers at the edges of every check
_WORDS8 = (
    [
        np.array([v], "<u8").tobytes()
        for v in (0x7FF8000000000000, 0x7FF8DEADBEEF0001, 0x7FF0000000000001, 0xFFF8000000000000)
    ]
    + [np.array([v], F8).tobytes() for v in (np.inf, -np.inf, -0.0, 5e-324)]
    + [np.array([v], I8).tobytes() for v in (-1, -2, 0, 1, I8_MAX, -(2**63), 2**62)]
)
_WORDS4 = [
    np.array([v], I4).tobytes()
    for v in (-1, 0, 1, 19, 20, 199, 200, 624, 625, 5000, 2**31 - 1, -(2**31), 0xFFFF)
]


def mutate(rng: np.random.Generator, data: bytes, start: int = 5) -> bytes:
    """`data` changed once past its first `start` bytes (so past the magic, the format and the
    kind, which a reader checks first): a byte set or flipped, an aligned 8- or 4-byte slot
    overwritten with a NaN, an infinity or an edge integer, the bytes cut short or extended,
    a run deleted or inserted. Never `data` itself."""
    while True:
        out, n = bytearray(data), len(data)
        if n <= start:  # nothing past `start` to change: extend it
            return data + rng.bytes(int(rng.integers(1, 17)))
        pos = int(rng.integers(start, n))
        op = int(rng.integers(8))
        if op == 0:
            out[pos] = int(rng.integers(256))
        elif op == 1:
            out[pos] ^= 1 << int(rng.integers(8))
        elif op in (2, 3):
            width = 8 if op == 2 else 4
            at = max(pos - pos % width, start + -start % width)
            words = _WORDS8 if op == 2 else _WORDS4
            if at + width <= n:
                out[at : at + width] = words[int(rng.integers(len(words)))]
        elif op == 4:
            del out[pos:]
        elif op == 5:
            out += rng.bytes(int(rng.integers(1, 17)))
        elif op == 6:
            del out[pos : pos + int(rng.integers(1, 17))]
        else:
            out[pos:pos] = rng.bytes(int(rng.integers(1, 17)))
        if out != data:
            return bytes(out)
