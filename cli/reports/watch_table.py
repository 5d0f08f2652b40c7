"""The table of `coopsense watch`: one row per sensor of a swarm's snapshot."""

from __future__ import annotations

from rich import box
from rich.table import Table
from rich.text import Text

from coopsense.cli.mission.snapshot import Snapshot

# Reasons a reply is refused that mean the scenario given is not the swarm's.
MISMATCH = frozenset({"wrong-grid", "wrong-swarm-size", "bad-key"})


def _num(x: float | int | None, spec: str = ".2g") -> str:
    if x is None:
        return "-"
    return format(x, spec) if isinstance(x, float) else str(x)


def render(snap: Snapshot) -> Table:
    """The snapshot as a rich table."""
    table = Table(
        title=f"swarm {snap.swarm}: {snap.variant or 'no'} maps of {snap.n} sensors",
        box=box.SIMPLE_HEAD,
        caption=_caption(snap),
        pad_edge=False,
        collapse_padding=True,
        show_edge=False,
    )
    # short headers, so that the table fits 80 columns
    for name in ("id", "alive", "tick", "nbrs", "known", "map err", "disagree"):
        table.add_column(name, justify="left" if name == "alive" else "right")
    # a bounded channel adds what it is about: the kilobytes sent, the deliveries it lost
    channel = ("kB out", "drops", "chan") if snap.channel_bounded else ("drops",)
    for name in ("in", "out", *channel, "refused"):
        table.add_column(name, justify="right")
    for r in snap.rows:
        sent = _num(None if r.bytes_out is None else r.bytes_out // 1000)
        channel_cells = (
            [sent, _num(r.dropped), _num(r.channel)] if snap.channel_bounded else [_num(r.dropped)]
        )
        table.add_row(
            str(r.id),
            Text("alive", style="green") if r.alive else Text("gone", style="red"),
            _num(r.tick),
            _num(r.neighbours),
            _num(r.known, ".0%"),
            _num(r.map_error),
            _num(r.disagreement),
            _num(r.frames_in),
            _num(r.frames_out),
            *channel_cells,
            _num(r.refused),
        )
    return table


def _caption(snap: Snapshot) -> str:
    parts = ", ".join(f"{p} {'up' if up else 'down'}" for p, up in snap.parts.items())
    centre = (
        f"centre at tick {snap.fusion_tick} knows {snap.fusion_known} cells"
        if snap.fusion_tick is not None
        else "no centralized map"
    )
    text = f"{parts}; {centre}"
    bad = sum(snap.malformed.values())
    if bad:
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(snap.malformed.items()))
        text += f"; {bad} malformed replies skipped ({reasons})"
        if MISMATCH & snap.malformed.keys():
            text += "; is --scenario the one the swarm runs?"
    return text
