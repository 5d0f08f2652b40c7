"""The user filters' section of a beacon or a round frame: named arrays, over cells or free.

A user filter (`agents.filter_api`) sends, each round (and in the beacon, if it declares
BEACON arrays), the cells it speaks of and named arrays: float64 ones of one row per cell
(its ARRAYS), and in a round frame free-form ones of any rows, float64 or int64 (its LISTS:
receivers, sequence numbers, whatever its protocol needs). A beacon or a round frame carries
every user filter's part as one generic section of six blocks (docs/WIRE.md):

    user.sections  i4 x 3   per filter present: (slot, cells, arrays); slots strictly increasing
    user.cells     i4       each section's cells, strictly increasing within the section
    user.arrays    i4 x 4   per array: (bytes of its name, columns >= 1, rows >= 0, kind)
    user.names     u1       the names, end to end: ASCII letters, digits and _
    user.ints      i8       each int64 array's rows x columns (kind 1), row-major, end to end
    user.values    f8       each float64 array's rows x columns (kind 0), the same way

`slot` is the filter's index in `scenario.consensus.user_filters`. `check` is the structure,
against the swarm (cells below C, slots below the number of user filters, sizes that add up;
finiteness is the frame's float tail check); whether the names, kinds, columns and rows are
the ones the filter declares is its receiver's check (`declared`, by `agents.user_filter`),
which knows the filter.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.protocol.checks import (
    Context,
    Rejected,
    at_least,
    ids_in,
    increasing_in_blocks,
    strictly_increasing,
)

AnyArray = NDArray[Any]
FloatArray = NDArray[np.float64]
BLOCKS = (
    "user.sections",
    "user.cells",
    "user.arrays",
    "user.names",
    "user.ints",
    "user.values",
)
FLOAT, INT = 0, 1  # an array's kind: float64 (user.values) or int64 (user.ints)
KINDS = {FLOAT: np.dtype(np.float64), INT: np.dtype(np.int64)}
_WIRE_DTYPE = {FLOAT: "<f8", INT: "<i8"}
_NAME_BYTES = frozenset(b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_")


class Section:
    """One filter's part of a frame: its cells and its named arrays, float64 or int64, each
    (rows, columns), a width-1 array as (rows,)."""

    __slots__ = ("arrays", "cells")

    def __init__(self, cells: NDArray[np.integer[Any]], arrays: Mapping[str, AnyArray]) -> None:
        self.cells = cells
        self.arrays = dict(arrays)


def _kind(arr: AnyArray) -> int:
    return INT if arr.dtype.kind in "iu" else FLOAT


def pack(sections: Mapping[int, Section]) -> dict[str, AnyArray]:
    """The blocks of `sections` (slot -> Section): integer arrays as int64, the rest float64."""
    slots = sorted(sections)
    heads, cells, shapes, names = [], [], [], []
    values: dict[int, list[AnyArray]] = {FLOAT: [], INT: []}
    for slot in slots:
        sec = sections[slot]
        heads.append((slot, len(sec.cells), len(sec.arrays)))
        cells.append(np.asarray(sec.cells, dtype="<i4"))
        for name, arr in sec.arrays.items():
            raw, kind = name.encode("ascii"), _kind(arr)
            shapes.append((len(raw), 1 if arr.ndim == 1 else arr.shape[1], len(arr), kind))
            names.append(raw)
            values[kind].append(np.ascontiguousarray(arr, dtype=_WIRE_DTYPE[kind]))
    blocks = {
        "user.sections": np.array(heads, dtype="<i4").reshape(-1, 3),
        "user.cells": np.concatenate(cells) if cells else np.zeros(0, "<i4"),
        "user.arrays": np.array(shapes, dtype="<i4").reshape(-1, 4),
        "user.names": np.frombuffer(b"".join(names), dtype=np.uint8),
        "user.values": _joined(values[FLOAT], "<f8"),
    }
    if values[INT]:  # left out when no filter sends integers
        blocks["user.ints"] = _joined(values[INT], "<i8")
    return blocks


def _joined(arrays: list[AnyArray], dtype: str) -> AnyArray:
    return np.concatenate([a.ravel() for a in arrays]) if arrays else np.zeros(0, dtype)


def check(blocks: Mapping[str, AnyArray], empty: Mapping[str, AnyArray], ctx: Context) -> None:
    """Raise Rejected unless the section's blocks fit together and the swarm (`empty`: each
    block's empty array, for the absent ones)."""
    sections, cells, shapes, names, ints, values = (blocks.get(b, empty[b]) for b in BLOCKS)
    if len(sections):
        strictly_increasing("user.sections slots", sections[:, 0])
        ids_in("user.sections slots", sections[:, 0], ctx.user_filters)
        at_least("user.sections", sections[:, 1:], 0)
    heads = sections.tolist()  # a few rows, one a filter: Python ints, which cannot wrap around
    if sum(h[1] for h in heads) != len(cells) or sum(h[2] for h in heads) != len(shapes):
        raise Rejected("invalid", "user.sections must split user.cells and user.arrays")
    ids_in("user.cells", cells, ctx.n_cells)
    increasing_in_blocks("user.cells", cells, sections[:, 1])
    per_array = shapes.tolist()
    if any(n < 1 or c < 1 or r < 0 or kind not in KINDS for n, c, r, kind in per_array):
        raise Rejected("invalid", "user.arrays: name bytes >= 1, columns >= 1, rows >= 0, kind 0/1")
    if sum(name_bytes for name_bytes, _, _, _ in per_array) != len(names):
        raise Rejected("invalid", "user.arrays must split user.names")
    raw = names.tobytes()
    if not set(raw) <= _NAME_BYTES:
        raise Rejected("invalid", "user.names: ASCII letters, digits and _ only")
    _names_once(raw, [h[2] for h in heads], [a[0] for a in per_array])
    for kind, block, got in ((FLOAT, "user.values", values), (INT, "user.ints", ints)):
        if sum(c * r for _, c, r, k in per_array if k == kind) != len(got):
            raise Rejected("invalid", f"{block} must hold its arrays' rows x columns")


def _names_once(raw: bytes, arrays: list[int], name_bytes: list[int]) -> None:
    """Raise Rejected unless each section names each of its arrays once (`arrays`: per
    section, how many; `name_bytes`: per array, its name's length in `raw`)."""
    at, k = 0, 0
    for count in arrays:
        seen = set()
        for size in name_bytes[k : k + count]:
            seen.add(raw[at : at + size])
            at += size
        if len(seen) != count:
            raise Rejected("invalid", "user.names: a section names an array twice")
        k += count


def unpack(blocks: Mapping[str, AnyArray]) -> dict[int, Section]:
    """The sections of a checked frame (`check`), as views into its blocks."""
    sections = blocks.get("user.sections")
    if sections is None:
        return {}
    cells = blocks.get("user.cells", np.zeros(0, "<i4"))
    shapes = blocks.get("user.arrays", np.zeros((0, 4), "<i4"))
    names = blocks.get("user.names", np.zeros(0, np.uint8)).tobytes()
    values = {
        FLOAT: blocks.get("user.values", np.zeros(0)),
        INT: blocks.get("user.ints", np.zeros(0, np.int64)),
    }
    at = {FLOAT: 0, INT: 0}
    out, c_at, a_at, n_at = {}, 0, 0, 0
    for slot, n_cells, n_arrays in sections.tolist():
        arrays: dict[str, AnyArray] = {}
        for name_len, cols, rows, kind in shapes[a_at : a_at + n_arrays].tolist():
            name = names[n_at : n_at + name_len].decode("ascii")
            flat = values[kind][at[kind] : at[kind] + rows * cols]
            arrays[name] = flat if cols == 1 else flat.reshape(rows, cols)
            n_at, at[kind] = n_at + name_len, at[kind] + rows * cols
        out[slot] = Section(cells[c_at : c_at + n_cells], arrays)
        c_at, a_at = c_at + n_cells, a_at + n_arrays
    return out


Declared = Sequence[tuple[str, int]]  # per-cell float64 arrays: (name, columns)
DeclaredLists = Sequence[tuple[str, tuple[str, int]]]  # free ones: (name, (dtype, columns))


def declared(section: Section, arrays: Declared, lists: DeclaredLists = ()) -> bool:
    """Whether `section` carries exactly the `arrays` (name, columns) declared, one float64 row
    per cell, then the `lists` (name, (dtype name, columns)), any rows, in that order."""
    if list(section.arrays) != [name for name, _ in arrays] + [name for name, _ in lists]:
        return False
    rows = len(section.cells)
    given = list(section.arrays.values())
    for (_, cols), arr in zip(arrays, given, strict=False):
        if arr.dtype != np.float64 or arr.shape != ((rows,) if cols == 1 else (rows, cols)):
            return False
    for (_, (dtype, cols)), arr in zip(lists, given[len(arrays) :], strict=True):
        if arr.dtype != np.dtype(dtype) or not _shaped(arr, cols):
            return False
    return True


def _shaped(arr: AnyArray, cols: int) -> bool:
    return arr.ndim == 1 if cols == 1 else (arr.ndim == 2 and arr.shape[1] == cols)
