"""The user filters' section of a beacon or a round frame: named float64 arrays over cells.

A user filter (`agents.filter_api`) sends, each round (and in the beacon, if it declares
BEACON arrays), the cells it speaks of and named arrays of one row per cell. A beacon or a
round frame carries every user filter's part as one generic section of five blocks
(docs/WIRE.md):

    user.sections  i4 x 3   per filter present: (slot, cells, arrays); slots strictly increasing
    user.cells     i4       each section's cells, strictly increasing within the section
    user.arrays    i4 x 2   per array: (bytes of its name, columns >= 1)
    user.names     u1       the names, end to end: ASCII letters, digits and _
    user.values    f8       each array's rows x columns, row-major, end to end

`slot` is the filter's index in `scenario.consensus.user_filters`. `check` is the structure,
against the swarm (cells below C, slots below the number of user filters, sizes that add up;
finiteness is the frame's float tail check); whether the names and columns are the ones the
filter declares is its receiver's check (`agents.user_filter`), which knows the filter.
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
BLOCKS = ("user.sections", "user.cells", "user.arrays", "user.names", "user.values")
_NAME_BYTES = frozenset(b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_")


class Section:
    """One filter's part of a frame: its cells and its arrays (name -> (cells, columns),
    a width-1 array as (cells,))."""

    __slots__ = ("arrays", "cells")

    def __init__(self, cells: NDArray[np.integer[Any]], arrays: Mapping[str, FloatArray]) -> None:
        self.cells = cells
        self.arrays = dict(arrays)


def pack(sections: Mapping[int, Section]) -> dict[str, AnyArray]:
    """The blocks of `sections` (slot -> Section, each array with one row per cell)."""
    slots = sorted(sections)
    heads, cells, shapes, names, values = [], [], [], [], []
    for slot in slots:
        sec = sections[slot]
        heads.append((slot, len(sec.cells), len(sec.arrays)))
        cells.append(np.asarray(sec.cells, dtype="<i4"))
        for name, arr in sec.arrays.items():
            raw = name.encode("ascii")
            shapes.append((len(raw), 1 if arr.ndim == 1 else arr.shape[1]))
            names.append(raw)
            values.append(np.ascontiguousarray(arr, dtype="<f8").ravel())
    return {
        "user.sections": np.array(heads, dtype="<i4").reshape(-1, 3),
        "user.cells": np.concatenate(cells) if cells else np.zeros(0, "<i4"),
        "user.arrays": np.array(shapes, dtype="<i4").reshape(-1, 2),
        "user.names": np.frombuffer(b"".join(names), dtype=np.uint8),
        "user.values": np.concatenate(values) if values else np.zeros(0),
    }


def check(blocks: Mapping[str, AnyArray], empty: Mapping[str, AnyArray], ctx: Context) -> None:
    """Raise Rejected unless the section's blocks fit together and the swarm (`empty`: each
    block's empty array, for the absent ones)."""
    sections, cells, shapes, names, values = (blocks.get(b, empty[b]) for b in BLOCKS)
    if len(sections):
        strictly_increasing("user.sections slots", sections[:, 0])
        ids_in("user.sections slots", sections[:, 0], ctx.user_filters)
        at_least("user.sections", sections[:, 1:], 0)
    if int(sections[:, 1].sum()) != len(cells) or int(sections[:, 2].sum()) != len(shapes):
        raise Rejected("invalid", "user.sections must split user.cells and user.arrays")
    ids_in("user.cells", cells, ctx.n_cells)
    increasing_in_blocks("user.cells", cells, sections[:, 1])
    if len(shapes):
        at_least("user.arrays", shapes, 1)
    if int(shapes[:, 0].sum()) != len(names):
        raise Rejected("invalid", "user.arrays must split user.names")
    if not set(names.tobytes()) <= _NAME_BYTES:
        raise Rejected("invalid", "user.names: ASCII letters, digits and _ only")
    rows = np.repeat(sections[:, 1].astype(np.int64), sections[:, 2])
    if int((rows * shapes[:, 1]).sum()) != len(values):
        raise Rejected("invalid", "user.values must hold every array's rows x columns")


def unpack(blocks: Mapping[str, AnyArray]) -> dict[int, Section]:
    """The sections of a checked frame (`check`), as views into its blocks."""
    sections = blocks.get("user.sections")
    if sections is None:
        return {}
    cells, shapes = blocks["user.cells"], blocks.get("user.arrays", np.zeros((0, 2), "<i4"))
    names = blocks.get("user.names", np.zeros(0, np.uint8)).tobytes()
    values = blocks.get("user.values", np.zeros(0))
    out, c_at, a_at, n_at, v_at = {}, 0, 0, 0, 0
    for slot, n_cells, n_arrays in sections.tolist():
        arrays: dict[str, FloatArray] = {}
        for name_len, cols in shapes[a_at : a_at + n_arrays].tolist():
            name = names[n_at : n_at + name_len].decode("ascii")
            flat = values[v_at : v_at + n_cells * cols]
            arrays[name] = flat if cols == 1 else flat.reshape(n_cells, cols)
            n_at, v_at = n_at + name_len, v_at + n_cells * cols
        out[slot] = Section(cells[c_at : c_at + n_cells], arrays)
        c_at, a_at = c_at + n_cells, a_at + n_arrays
    return out


def declared(section: Section, arrays: Sequence[tuple[str, int]]) -> bool:
    """Whether `section` carries exactly the `arrays` (name, columns) declared, in order."""
    if list(section.arrays) != [name for name, _ in arrays]:
        return False
    rows = len(section.cells)
    for (_, cols), arr in zip(arrays, section.arrays.values(), strict=True):
        want = (rows,) if cols == 1 else (rows, cols)
        if arr.shape != want:
            return False
    return True
