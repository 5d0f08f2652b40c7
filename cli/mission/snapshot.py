"""What a running swarm looks like right now, read over Zenoh: for `coopsense watch` and `map`.

`query_swarm` asks every sensor for its maps (agent/*/map), the fusion centre for the
centralized map and the radio for its counts, all at once and each bounded by a timeout.
`Presence` follows the liveliness tokens (alive/<role>/<id>). `build_snapshot` is pure: it
turns what came back into one row per sensor. Nothing a peer sends can make these raise: a
reply that does not decode, or does not fit the scenario (another grid, another swarm size),
is counted under its reason in `Replies.malformed` and left out.
"""

from __future__ import annotations

import asyncio
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from functools import cache
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray
from pydantic import TypeAdapter

from coopsense.agents.fusion import pick_answer
from coopsense.broker_sim import metrics
from coopsense.protocol.bus import Bus, InboxClosed, LivelinessEvent, QueryError, Received
from coopsense.protocol.checks import Rejected
from coopsense.protocol.codec import decode
from coopsense.protocol.keys import KeyError_, Keys
from coopsense.protocol.messages import MapReply, Message, RadioStats
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
M = TypeVar("M", bound=Message)
PARTS = ("world", "radio", "fusion")


# -- reading one reply --------------------------------------------------------------------


def decode_reply(payload: bytes, cls: type[M]) -> M | str:
    """The message, or the reason it was refused (never raises)."""
    try:
        return decode(payload, cls)
    except Rejected as err:
        return err.reason
    except Exception:  # noqa: BLE001 - whatever a peer sends must not take the watcher down
        return "decoder-error"


def check_map(reply: MapReply, n_cells: int) -> str | None:
    """Why a decoded map reply does not fit a grid of `n_cells`, or None if it does."""
    if not reply.variants:
        return "no-variants"
    if len(set(reply.variants)) != len(reply.variants):
        return "duplicate-variants"
    if reply.estimate.shape[1] != n_cells:
        return "wrong-grid"
    return None


def pick_variant(scenario: Scenario, available: Sequence[str]) -> str | None:
    """The scenario's answer map (`agents.fusion.answer_map`), else the first one a sensor
    has."""
    return pick_answer(scenario.consensus, available)


def map_of(reply: MapReply, variant: str) -> tuple[FloatArray, FloatArray]:
    """(estimate, confidence) of one variant; the estimate is NaN where nothing is known."""
    row = reply.variants.index(variant)
    known = reply.known[row] > 0
    estimate = np.where(known, reply.estimate[row], np.nan)
    return estimate, np.array(reply.confidence[row], dtype=np.float64)


# -- asking the swarm ---------------------------------------------------------------------


@dataclass
class Replies:
    """What one round of queries brought back; what was refused, counted by reason."""

    maps: dict[int, MapReply] = field(default_factory=dict)
    fusion: MapReply | None = None
    radio: RadioStats | None = None
    malformed: Counter[str] = field(default_factory=Counter)


async def _get(bus: Bus, selector: str, timeout: float) -> tuple[list[Received], int]:  # noqa: ASYNC109
    """The replies to a query within `timeout`, and how many queryables answered an error."""
    try:
        return await bus.get(selector, timeout=timeout), 0
    except QueryError as err:
        return err.replies, len(err.errors)


def parse_map(payload: bytes, n_cells: int) -> MapReply | str:
    """A map reply that fits a grid of `n_cells`, or the reason it is refused."""
    reply = decode_reply(payload, MapReply)
    if isinstance(reply, str):
        return reply
    return check_map(reply, n_cells) or reply


def _sensor_of(keys: Keys, key: str, n: int) -> int | None:
    """The sensor id of an agent/<i>/map key, if it is one of the swarm's n sensors."""
    try:
        ident = keys.sensor_of(key)
    except KeyError_:
        return None
    return ident if ident < n else None


async def query_swarm(bus: Bus, keys: Keys, scenario: Scenario, timeout: float) -> Replies:  # noqa: ASYNC109
    """Every sensor's maps, the centralized map and the radio's counts, queried together."""
    n, n_cells = scenario.sensors.count, scenario.grid.n_cells
    (maps, map_errors), (fusion, fusion_errors), (radio, radio_errors) = await asyncio.gather(
        _get(bus, keys.agent_map("*"), timeout),
        _get(bus, keys.fusion_map, timeout),
        _get(bus, keys.radio_stats, timeout),
    )
    out = Replies()
    errors = map_errors + fusion_errors + radio_errors
    if errors:
        out.malformed["error-reply"] += errors
    for item in maps:
        ident = _sensor_of(keys, item.key, n)
        reply = parse_map(item.payload, n_cells) if ident is not None else "bad-key"
        if isinstance(reply, str):
            out.malformed[reply] += 1
        else:
            assert ident is not None
            out.maps[ident] = reply
    for item in fusion:
        reply = parse_map(item.payload, n_cells)
        if isinstance(reply, str):
            out.malformed[reply] += 1
        else:
            out.fusion = reply
    for item in radio:
        stats = decode_reply(item.payload, RadioStats)
        if isinstance(stats, str):
            out.malformed[stats] += 1
        elif len(stats.dropped) != n:
            out.malformed["wrong-swarm-size"] += 1
        else:
            out.radio = stats
    return out


class Presence:
    """Who holds a liveliness token in the swarm ("sensor/3", "world/0", ...), kept current.

    The watch is declared with history, so the tokens that exist already are reported too;
    zenoh does not say when that history is complete, hence `settle`.
    """

    def __init__(self, bus: Bus, keys: Keys) -> None:
        self._prefix = keys.alive("", "").rstrip("/") + "/"
        self._events = bus.watch_liveliness(keys.alive("*", "*"))
        self.present: set[str] = set()

    def _apply(self, events: list[LivelinessEvent]) -> None:
        for ev in events:
            who = ev.key.removeprefix(self._prefix)
            if ev.alive:
                self.present.add(who)
            else:
                self.present.discard(who)

    def update(self) -> set[str]:
        """Take in every event that has arrived; the tokens present now."""
        self._apply(self._events.get_nowait_all())
        return set(self.present)

    async def settle(self, expected: set[str], within: float) -> set[str]:
        """Wait until every token in `expected` is seen, at most `within` seconds."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + within
        self.update()
        while not expected <= self.present:
            remaining = deadline - loop.time()
            if remaining <= 0:
                break
            try:
                async with asyncio.timeout(remaining):
                    self._apply(await self._events.get_batch())
            except (TimeoutError, InboxClosed):
                break
        return set(self.present)

    def close(self) -> None:
        self._events.close()


def expected_tokens(n: int) -> set[str]:
    return {f"{p}/0" for p in PARTS} | {f"sensor/{i}" for i in range(n)}


# -- the snapshot -------------------------------------------------------------------------


@dataclass(frozen=True)
class SensorRow:
    """One sensor as the watcher sees it; None where it does not know (no reply, no gauge)."""

    id: int
    alive: bool
    tick: int | None = None
    neighbours: int | None = None
    known: float | None = None  # fraction of the centre's known cells this sensor knows
    map_error: float | None = None  # RMSE against the centralized map (unknown counts as 0)
    disagreement: float | None = None  # RMSE against the mean of all sensors' maps
    frames_in: int | None = None
    frames_out: int | None = None
    bytes_out: int | None = None  # the bytes of the frames it sent, as the radio took them
    dropped: int | None = None  # deliveries to this sensor the radio dropped (loss, partition)
    channel: int | None = None  # deliveries to this sensor its channel had no room for
    refused: int | None = None  # stale-* and rejected-* counts of the sensor


@dataclass(frozen=True)
class Snapshot:
    swarm: str
    n: int
    variant: str | None
    parts: dict[str, bool]
    fusion_tick: int | None
    fusion_known: int | None
    rows: list[SensorRow]
    malformed: dict[str, int]
    channel_bounded: bool = False  # the swarm's radio bounds its channel (radio.channel)

    @property
    def answered(self) -> bool:
        """Whether anything of the swarm showed up: a token, a reply, even a malformed one."""
        return (
            any(self.parts.values())
            or bool(self.malformed)
            or any(r.alive or r.tick is not None for r in self.rows)
        )

    def to_json(self, shown: ShownMap | None = None) -> dict[str, Any]:
        """The snapshot as a JSON document (`snapshot_schema`), with which sensor's map is
        shown beside it if one is."""
        doc = {
            "swarm": self.swarm,
            "n": self.n,
            "variant": self.variant,
            "parts": dict(self.parts),
            "fusion": {"tick": self.fusion_tick, "known_cells": self.fusion_known},
            "malformed": dict(self.malformed),
            "sensors": [asdict(r) for r in self.rows],
        }
        if shown is not None:
            doc["shown"] = asdict(shown)
        return doc


@dataclass(frozen=True)
class ShownMap:
    """Which map a view shows of one sensor (`foxglove/maps/shown`): the sensor, the map, and
    the tick its reply was of (None: no reply yet)."""

    sensor: int
    variant: str
    tick: int | None


def _counts() -> dict[str, Any]:
    return {"type": "object", "additionalProperties": {"type": "integer"}}


def _maybe(kind: str) -> dict[str, Any]:
    return {"type": [kind, "null"]}


@cache
def snapshot_schema() -> dict[str, Any]:
    """The JSON Schema of `Snapshot.to_json`'s document (what `watch --json` prints a line of,
    and the live view's and a recording's `foxglove/counters` carry, with `shown` beside it:
    which sensor's map `foxglove/maps/shown` holds, and of which tick)."""
    row = TypeAdapter(SensorRow).json_schema()
    row.pop("title", None)
    shown = {
        "type": "object",
        "properties": {
            "sensor": {"type": "integer"},
            "variant": {"type": "string"},
            "tick": _maybe("integer"),
        },
        "required": ["sensor", "variant", "tick"],
    }
    properties: dict[str, Any] = {
        "swarm": {"type": "string"},
        "n": {"type": "integer", "minimum": 0},
        "variant": _maybe("string"),
        "parts": {"type": "object", "additionalProperties": {"type": "boolean"}},
        "fusion": {
            "type": "object",
            "properties": {"tick": _maybe("integer"), "known_cells": _maybe("integer")},
            "required": ["tick", "known_cells"],
        },
        "malformed": _counts(),
        "sensors": {"type": "array", "items": row},
        "shown": shown,
    }
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "coopsense.WatchSnapshot",
        "description": "what coopsense watch shows of a swarm: per sensor its tick, neighbours, "
        "map error, frames, drops, alive or gone",
        "type": "object",
        "properties": properties,
        "required": [p for p in properties if p != "shown"],
        "additionalProperties": False,
    }


def _rmse(a: FloatArray, b: FloatArray, mask: NDArray[np.bool_]) -> float | None:
    if not mask.any():
        return None
    d = a[mask] - b[mask]
    return float(np.sqrt(np.mean(d * d)))


def _against_centre(
    est: FloatArray, centre: FloatArray, centre_known: NDArray[np.bool_]
) -> tuple[float | None, float | None]:
    """(fraction of the centre's cells known, map RMSE against the centre) of one map."""
    if not centre_known.any():
        return None, None
    known = float((~np.isnan(est[centre_known])).mean())
    return known, float(metrics.map_rmse(est, centre, centre_known))


def _mean_map(maps: Sequence[FloatArray]) -> FloatArray | None:
    """The mean of the maps cell by cell, over those that know the cell (NaN where none)."""
    if not maps:
        return None
    stack = np.vstack(list(maps))
    known = ~np.isnan(stack)
    count = known.sum(axis=0)
    total = np.where(known, stack, 0.0).sum(axis=0)
    mean = np.full(stack.shape[1], np.nan)
    np.divide(total, count, out=mean, where=count > 0)
    return mean


def _sensor_row(
    i: int,
    alive: bool,
    reply: MapReply,
    est: FloatArray | None,
    centre: tuple[FloatArray, NDArray[np.bool_]] | None,
    mean: FloatArray | None,
    radio: RadioStats | None,
) -> SensorRow:
    """The row of sensor i that replied: its map `est` (None without the variant) against
    the `centre`'s map (with the cells it knows) and the `mean` of all maps."""
    known_frac = map_error = disagreement = None
    if est is not None and centre is not None:
        known_frac, map_error = _against_centre(est, *centre)
    if est is not None and mean is not None:
        disagreement = _rmse(est, mean, ~np.isnan(est))
    counts = reply.counts
    refused = sum(v for k, v in counts.items() if k.startswith(("rejected-", "stale-")))
    return SensorRow(
        id=i,
        alive=alive,
        tick=reply.tick,
        neighbours=counts.get("neighbours"),
        known=known_frac,
        map_error=map_error,
        disagreement=disagreement,
        frames_in=counts.get("frames-in", 0),
        frames_out=counts.get("frames-out", 0),
        bytes_out=int(radio.sent_bytes[i]) if radio is not None else None,
        dropped=int(radio.dropped[i]) if radio is not None else None,
        channel=int(radio.channel[i]) if radio is not None else None,
        refused=refused,
    )


def build_snapshot(scenario: Scenario, swarm: str, replies: Replies, present: set[str]) -> Snapshot:
    """One row per sensor from the replies and the tokens present (pure)."""
    n = scenario.sensors.count
    first = next(iter(replies.maps.values()), None)
    variant = pick_variant(scenario, first.variants) if first is not None else None
    maps = {
        i: map_of(r, variant)[0]
        for i, r in replies.maps.items()
        if variant is not None and variant in r.variants
    }
    centre: tuple[FloatArray, NDArray[np.bool_]] | None = None
    if replies.fusion is not None:
        centre_map, _ = map_of(replies.fusion, replies.fusion.variants[0])
        centre = centre_map, ~np.isnan(centre_map)
    mean = _mean_map(list(maps.values()))
    rows = []
    for i in range(n):
        alive = f"sensor/{i}" in present
        reply = replies.maps.get(i)
        if reply is None:
            rows.append(SensorRow(id=i, alive=alive))
        else:
            rows.append(_sensor_row(i, alive, reply, maps.get(i), centre, mean, replies.radio))
    fusion = replies.fusion
    return Snapshot(
        swarm=swarm,
        n=n,
        variant=variant,
        parts={p: f"{p}/0" in present for p in PARTS},
        fusion_tick=fusion.tick if fusion is not None else None,
        fusion_known=int(centre[1].sum()) if centre is not None else None,
        rows=rows,
        malformed=dict(replies.malformed),
        channel_bounded=scenario.radio.channel.capacity is not None,
    )


async def take_snapshot(
    bus: Bus,
    keys: Keys,
    scenario: Scenario,
    presence: Presence,
    timeout: float,  # noqa: ASYNC109 - every query's own bound
    *,
    settle: float = 0.0,
) -> Snapshot:
    """Query the swarm; with `settle` > 0, wait that long at most for the tokens of the sensors
    that answered (and of the rest of the swarm) to be reported, as a first look must."""
    replies = await query_swarm(bus, keys, scenario, timeout)
    if settle > 0:
        present = await presence.settle(expected_tokens(scenario.sensors.count), settle)
    else:
        present = presence.update()
    return build_snapshot(scenario, keys.swarm, replies, present)
