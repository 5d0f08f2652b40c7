"""The control plane's codec (docs/WIRE.md, format 1, and the JSON form).

Generated messages of every kind round trip field by field (arrays bit for bit) and are laid
out byte by byte as WIRE.md says; each field of a valid message corrupted on its own is
refused, through `inbound.accept`, and counted under the reason that names it; random changes
to valid messages never make the decoder raise anything but a verdict. The same holds of the
JSON form, which `encode` gives what is published.
"""

from __future__ import annotations

import contextlib
import json
import struct
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from coopsense.protocol.checks import Context, Rejected
from coopsense.protocol.codec import PUBLISHED, as_json, decode, encode, encode_binary, encode_json
from coopsense.protocol.inbound import RejectLog, accept
from coopsense.protocol.messages import (
    ALL_MESSAGES,
    Fault,
    FaultAck,
    HistoryReply,
    HostStats,
    MapReply,
    Message,
    RadioStats,
    ReadingsMsg,
    Recorded,
    ScenarioReply,
    Stop,
    WorldState,
    f64,
    i32,
    i64,
)
from coopsense.protocol.wire import DEFAULT_LIMITS, Limits
from tests.protocol.support import DOCUMENTED, SPECIAL, Counts, Verdicts, mutate

CTX = Context(n_sensors=20, n_cells=625, dims=2)
HEAD = "<2sBBBBI"  # magic, format, kind, schema, reserved, JSON length
FIELDS = ("magic", "format", "kind", "schema", "reserved", "length")
TEXT = ["", "s", 'quote " and \\ backslash', "héllo ✓ 世界", "x" * 60]


class Draw:
    """Seeded values for the messages' fields: finite doubles from every exponent, ints up
    to the fields' limits, text with quotes, escapes and non-ASCII characters."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def integer(self, low: int, high: int) -> int:
        return int(self.rng.integers(low, high, endpoint=True))

    def floats(self, *shape: int, positive: bool = False) -> np.ndarray:
        values = self.rng.integers(0, 2**64, size=shape, dtype=np.uint64).view("<f8").copy()
        values[~np.isfinite(values)] = 1.0
        special = self.rng.random(shape) < 0.2
        values[special] = self.rng.choice(SPECIAL, size=int(special.sum()))
        if positive:
            values = np.abs(values)
            values[values == 0] = 5e-324
        return values

    def real(self) -> float:
        return float(self.floats(1)[0])

    def text(self) -> str:
        return TEXT[self.integer(0, len(TEXT) - 1)]

    def ids(self, k: int, bound: int = CTX.n_sensors) -> np.ndarray:
        return self.rng.integers(0, bound, size=k)


def world_state(d: Draw) -> WorldState:
    k = d.integer(0, 12)
    return WorldState(tick=d.integer(0, 2**62 - 1), ids=i32(d.ids(k)), q=f64(d.floats(k, 2)))


def readings(d: Draw) -> ReadingsMsg:
    k = d.integer(1, 12)
    return ReadingsMsg(
        tick=d.integer(0, 2**40),
        sensors=i32(d.ids(k)),
        cells=i32(d.ids(k, CTX.n_cells)),
        values=f64(d.floats(k)),
        variances=f64(d.floats(k, positive=True)),
    )


def map_reply(d: Draw) -> MapReply:
    v, c = d.integer(1, 3), d.integer(0, 9)
    return MapReply(
        source=d.text(),
        tick=d.integer(0, 10**6),
        variants=[d.text() for _ in range(v)],
        estimate=f64(d.floats(v, c)),
        confidence=f64(d.floats(v, c)),
        known=f64(d.floats(v, c)),
        counts={d.text(): d.integer(-(2**40), 2**40) for _ in range(3)},
        books={d.text(): d.real() for _ in range(3)},
        links={d.text(): [[d.real(), d.real()] for _ in range(2)]},
    )


def history(d: Draw) -> HistoryReply:
    ticks, n = d.integer(0, 6), d.integer(1, 4)
    return HistoryReply(
        ticks=ticks,
        n=n,
        dims=2,
        trajectory=f64(d.floats(ticks + 1, n * 2)),
        leader=f64(d.floats(ticks, 2)),
        late=i64(d.rng.integers(-(2**63), 2**63 - 1, size=n, endpoint=True)),
        alive=d.rng.integers(0, 1, size=(ticks, n), endpoint=True).astype("<u1"),
        wall_seconds=abs(d.real()),
        faults=[{"tick": d.integer(0, 99), "wall": d.real(), "note": d.text()}],
        published_bytes=d.integer(0, 2**62 - 1),
    )


def radio_stats(d: Draw) -> RadioStats:
    n = d.integer(0, 8)
    big = (-(2**63), 2**63 - 1)
    return RadioStats(
        sent=i64(d.rng.integers(*big, size=n, endpoint=True)),
        sent_bytes=i64(d.rng.integers(*big, size=n, endpoint=True)),
        delivered=i64(d.rng.integers(*big, size=n, endpoint=True)),
        dropped=i64(d.rng.integers(*big, size=n, endpoint=True)),
        channel=i64(d.rng.integers(*big, size=n, endpoint=True)),
        rejected={"invalid": d.integer(0, 9), d.text(): d.integer(0, 2**50)},
        published_bytes=d.integer(0, 2**62 - 1),
    )


def fault(d: Draw) -> Fault:
    choice = d.integer(0, 4)
    common: dict[str, Any] = {
        "at_tick": d.integer(0, 10**6),
        "note": d.text(),
        "ident": "f-" + str(d.integer(0, 99)),
    }
    if choice == 0:
        return Fault(kind="pause", sensors=[1, 4], seconds=d.integer(1, 3600) / 7, **common)
    if choice == 1:
        return Fault(kind="latency", latency_ms=d.integer(0, 60_000) / 3, jitter_ms=0.5, **common)
    if choice == 2:
        return Fault(kind="partition", groups=[[0, 2], [5], []], **common)
    if choice == 3:
        loss = {"model": "gilbert_elliott", "p_good_to_bad": 0.25, "loss_bad": 0.75}
        return Fault(kind="loss", loss=loss, **common)
    return Fault(kind="kill", sensors=[d.integer(0, 19)], **common)


def fault_ack(d: Draw) -> FaultAck:
    return FaultAck(ident=d.text(), part="radio", taken=bool(d.integer(0, 1)), detail=d.text())


def stop(d: Draw) -> Stop:
    return Stop(reason=d.text())


def host_stats(d: Draw) -> HostStats:
    return HostStats(
        host=d.text(),
        rejected={"invalid": d.integer(0, 9), "non-finite": d.integer(0, 2**40)},
        published_bytes=d.integer(0, 2**62 - 1),
        published=d.integer(0, 2**62 - 1),
    )


def recorded(d: Draw) -> Recorded:
    return Recorded(path=d.text(), messages=d.integer(0, 2**40), size=d.integer(0, 2**62 - 1))


def scenario_reply(d: Draw) -> ScenarioReply:
    from coopsense.protocol.scenario import Scenario

    sc = Scenario.model_validate({"seed": d.integer(0, 2**40), "sensors": {"count": 7}})
    return ScenarioReply(swarm=d.text()[:64], scenario=sc.model_dump(mode="json"))


MAKERS: dict[type[Message], Callable[[Draw], Message]] = {
    WorldState: world_state,
    ReadingsMsg: readings,
    MapReply: map_reply,
    Stop: stop,
    HistoryReply: history,
    RadioStats: radio_stats,
    Fault: fault,
    FaultAck: fault_ack,
    HostStats: host_stats,
    Recorded: recorded,
    ScenarioReply: scenario_reply,
}


def by_hand(scalars: dict[str, Any], arrays: dict[str, np.ndarray], kind: int) -> bytes:
    """The bytes WIRE.md's format 1 describes: the preamble (with the schema version of the
    kind's message), the JSON, the raw arrays."""
    head = {"s": scalars, "a": [[name, list(a.shape)] for name, a in arrays.items()]}
    text = json.dumps(head, separators=(",", ":")).encode()
    raw = b"".join(a.tobytes() for a in arrays.values())
    version = CLASSES[kind].VERSION
    return struct.pack(HEAD, b"CS", 1, kind, version, 0, len(text)) + text + raw


def parts(msg: Message) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """A message's scalar fields (as JSON has them) and its arrays, little-endian."""
    cls = type(msg)
    scalars = msg.model_dump(mode="json", exclude=set(cls.ARRAYS))
    arrays = {n: np.asarray(getattr(msg, n), dtype=s.np_dtype) for n, s in cls.ARRAYS.items()}
    return scalars, arrays


def test_kinds_are_unique_and_every_kind_is_generated() -> None:
    assert len({m.KIND for m in ALL_MESSAGES}) == len(ALL_MESSAGES)
    assert set(MAKERS) == set(ALL_MESSAGES)


@pytest.mark.parametrize("cls", MAKERS, ids=lambda c: c.__name__)
def test_generated_messages_of_every_kind_round_trip_field_by_field(cls: type[Message]) -> None:
    for seed in range(15):
        msg = MAKERS[cls](Draw(seed))
        data = encode_binary(msg)
        scalars, arrays = parts(msg)
        assert data == by_hand(scalars, arrays, cls.KIND), seed
        log = RejectLog("t")
        back = accept(data, cls, CTX, log)  # decoded, validated and checked
        assert back is not None, dict(log.counts)
        assert type(back) is cls
        same_fields(msg, back)
        for name in set(cls.model_fields) - set(cls.ARRAYS):
            assert getattr(back, name) == getattr(msg, name), name
        assert encode_binary(back) == data


def test_arrays_travel_as_raw_little_endian_bytes() -> None:
    data = encode_binary(WorldState(tick=0, ids=i32([0]), q=f64([[1.5, -2.0]])))
    assert struct.pack("<2d", 1.5, -2.0) in data
    assert b"1.5" not in data  # not as JSON text


def test_a_message_with_a_nan_cannot_even_be_built() -> None:
    with pytest.raises(ValueError, match="NaN"):
        WorldState(tick=0, ids=i32([1]), q=f64([[np.nan, 0.0]]))


# -- one field corrupted at a time ------------------------------------------------------------

Corrupt = Callable[[bytes], bytes]


def split(data: bytes) -> tuple[list[Any], dict[str, Any], bytes]:
    """(preamble fields, JSON header, array bytes) of a valid message."""
    fields = list(struct.unpack_from(HEAD, data))
    head: dict[str, Any] = json.loads(data[10 : 10 + fields[5]])
    return fields, head, data[10 + fields[5] :]


def header(name: str, value: int | bytes | Callable[[int], int]) -> Corrupt:
    def corrupt(data: bytes) -> bytes:
        fields = list(struct.unpack_from(HEAD, data))
        at = FIELDS.index(name)
        fields[at] = value(fields[at]) if callable(value) else value
        return struct.pack(HEAD, *fields) + data[10:]

    return corrupt


def text(change: Callable[[bytes], bytes]) -> Corrupt:
    """The JSON header's text changed, its length field set to match."""

    def corrupt(data: bytes) -> bytes:
        fields, _, rest = split(data)
        new = change(data[10 : 10 + fields[5]])
        fields[5] = len(new)
        return struct.pack(HEAD, *fields) + new + rest

    return corrupt


def head(change: Callable[[dict[str, Any]], None]) -> Corrupt:
    """The JSON header changed as an object (in place), written back compact."""

    def edit(raw: bytes) -> bytes:
        obj = json.loads(raw)
        change(obj)
        return json.dumps(obj, separators=(",", ":")).encode()

    return text(edit)


def scalar(name: str, value: Any) -> Corrupt:
    def change(obj: dict[str, Any]) -> None:
        obj["s"][name] = value

    return head(change)


def literal(name: str, value: str) -> Corrupt:
    """A scalar set to JSON text json.dumps will not write (NaN, Infinity, deep nesting)."""

    def change(raw: bytes) -> bytes:
        obj = json.loads(raw)
        obj["s"][name] = "@@"
        return json.dumps(obj, separators=(",", ":")).encode().replace(b'"@@"', value.encode())

    return text(change)


def shape(at: int, value: Any) -> Corrupt:
    def change(obj: dict[str, Any]) -> None:
        obj["a"][at][1] = value

    return head(change)


def array(name: str, change: Callable[[np.ndarray], np.ndarray]) -> Corrupt:
    """One array's bytes (and its shape in the header) changed; everything else as it was."""

    def corrupt(data: bytes) -> bytes:
        fields, obj, rest = split(data)
        arrays: dict[str, np.ndarray] = {}
        for (n, dims), spec in zip(obj["a"], CLASSES[fields[2]].ARRAYS.values(), strict=True):
            count = int(np.prod(dims))
            arrays[n] = np.frombuffer(rest, spec.np_dtype, count).reshape(dims).copy()
            rest = rest[count * spec.np_dtype.itemsize :]
        arrays[name] = change(arrays[name])
        return by_hand(obj["s"], arrays, fields[2])

    return corrupt


def put(index: Any, value: float) -> Callable[[np.ndarray], np.ndarray]:
    def change(a: np.ndarray) -> np.ndarray:
        a[index] = value
        return a

    return change


CLASSES = {cls.KIND: cls for cls in ALL_MESSAGES}
SAMPLES: dict[str, Message] = {
    "world": WorldState(tick=5, ids=i32([0, 3, 7, 19]), q=f64(Draw(1).floats(4, 2)), final=False),
    "readings": ReadingsMsg(
        tick=9,
        sensors=i32([0, 0, 4, 19]),
        cells=i32([3, 624, 10, 0]),
        values=f64([1.5, -0.0, 2e300, 5e-324]),
        variances=f64([0.25, 1.0, 1e-300, 7.0]),
    ),
    "fault": Fault(kind="pause", sensors=[1, 4], seconds=2.5, ident="f1"),
    "map": map_reply(Draw(1)),  # 2 variants, 5 cells
    "history": history(Draw(4)),
}


@dataclass(frozen=True)
class Case:
    name: str  # the test id: the field, then how it is broken
    sample: str
    corrupt: Corrupt
    reason: str
    says: str = ""  # what the verdict's detail names
    limits: Limits = DEFAULT_LIMITS


WORLD = "world"
CASES = [
    Case("magic[0]", WORLD, lambda d: b"X" + d[1:], "bad-magic"),
    Case("magic[1]", WORLD, lambda d: d[:1] + b"X" + d[2:], "bad-magic"),
    Case("format=2", WORLD, header("format", 2), "wrong-version", "format"),
    Case("format=0", WORLD, header("format", 0), "wrong-version", "format"),
    Case("kind=0", WORLD, header("kind", 0), "unknown-kind"),
    Case("kind=200", WORLD, header("kind", 200), "unknown-kind"),
    Case("kind=another", WORLD, header("kind", ReadingsMsg.KIND), "unexpected-kind"),
    Case("schema=0", WORLD, header("schema", 0), "wrong-version", "schema"),
    Case("schema=2", WORLD, header("schema", 2), "wrong-version", "schema"),
    Case("reserved=1", WORLD, header("reserved", 1), "malformed", "byte 5"),
    Case("length+1", WORLD, header("length", lambda n: n + 1), "malformed", "not JSON"),
    Case("length-1", WORLD, header("length", lambda n: n - 1), "malformed", "not JSON"),
    Case("length=0", WORLD, header("length", 0), "malformed", "not JSON"),
    Case("length=past-the-end", WORLD, header("length", 10**4), "truncated", "header"),
    Case(
        "length>max_header",
        WORLD,
        header("length", DEFAULT_LIMITS.max_header_bytes + 1),
        "oversized",
        "header",
    ),
    Case("length=2**32-1", WORLD, header("length", 2**32 - 1), "oversized", "header"),
    Case("json:not-json", WORLD, text(lambda t: t[:-1]), "malformed", "not JSON"),
    Case("json:not-utf8", WORLD, text(lambda t: t[:-2] + b"\xff}"), "malformed", "not JSON"),
    Case("json:a-list", WORLD, text(lambda t: b"[" + t + b"]"), "malformed", "scalar section"),
    Case("json:deep", WORLD, literal("final", "[" * 10**4 + "]" * 10**4), "malformed", "nested"),
    Case("s:missing", WORLD, head(lambda o: o.pop("s")), "malformed", "scalar section"),
    Case("s:a-list", WORLD, head(lambda o: o.update(s=[])), "malformed", "scalar section"),
    Case("s:array-as-scalar", WORLD, scalar("ids", [1]), "malformed", "array sent as a scalar"),
    Case("s:unknown-field", WORLD, scalar("color", 1), "invalid", "color"),
    Case("s.tick:missing", WORLD, head(lambda o: o["s"].pop("tick")), "invalid", "tick"),
    Case("s.tick:-1", WORLD, scalar("tick", -1), "invalid", "tick"),
    Case("s.tick:2**62", WORLD, scalar("tick", 2**62), "invalid", "tick"),
    Case("s.tick:text", WORLD, scalar("tick", "x"), "invalid", "tick"),
    Case("s.final:text", WORLD, scalar("final", "maybe"), "invalid", "final"),
    Case("a:missing", WORLD, head(lambda o: o.pop("a")), "malformed", "array list"),
    Case("a:one-short", WORLD, head(lambda o: o["a"].pop()), "malformed", "array list"),
    Case("a:one-more", WORLD, head(lambda o: o["a"].append(["x", [0]])), "malformed", "array"),
    Case(
        "a[0].name",
        WORLD,
        head(lambda o: o["a"][0].__setitem__(0, "sensors")),
        "malformed",
        "descriptor for array ids",
    ),
    Case("a[0]:not-a-pair", WORLD, head(lambda o: o["a"].__setitem__(0, "ids")), "malformed"),
    Case("a[1].rank", WORLD, shape(1, [8]), "malformed", "descriptor for array q"),
    Case("a[1].dim:negative", WORLD, shape(1, [-4, -2]), "malformed", "descriptor for array q"),
    Case("a[1].dim:bool", WORLD, shape(1, [True, 2]), "malformed", "descriptor for array q"),
    Case("a[1].dim:float", WORLD, shape(1, [4.0, 2]), "malformed", "descriptor for array q"),
    Case("a[1].dim:text", WORLD, shape(1, ["4", 2]), "malformed", "descriptor for array q"),
    Case("a[1].dims>max_rows", WORLD, shape(1, [2**24, 2]), "oversized", "array q"),
    Case("a[1].dims>bytes", WORLD, shape(1, [5, 2]), "truncated", "array q"),
    Case("a[1].dims<bytes", WORLD, shape(1, [3, 2]), "malformed", "trailing"),
    Case("ids:=n", WORLD, array("ids", put(-1, 20)), "out-of-range", "ids"),
    Case("ids:negative", WORLD, array("ids", put(0, -1)), "out-of-range", "ids"),
    Case("ids:row-short", WORLD, array("ids", lambda a: a[:-1]), "out-of-range", "positions"),
    Case("q:nan", WORLD, array("q", put((1, 1), np.nan)), "non-finite", "NaN"),
    Case("q:-inf", WORLD, array("q", put((0, 0), -np.inf)), "non-finite", "NaN"),
    Case(
        "q:dims=3",
        WORLD,
        array("q", lambda a: np.zeros((4, 3))),
        "out-of-range",
        "positions",
    ),
    Case("bytes-cut-to-9", WORLD, lambda d: d[:9], "truncated", "header"),
    Case("bytes-cut-1", WORLD, lambda d: d[:-1], "truncated", "array q"),
    Case("bytes-cut-in-json", WORLD, lambda d: d[:20], "truncated", "header"),
    Case("bytes-trailing-1", WORLD, lambda d: d + b"\x00", "malformed", "trailing"),
    Case(
        "bytes>max_bytes",
        WORLD,
        lambda d: d + bytes(8),
        "oversized",
        limits=Limits(max_bytes=len(encode_binary(SAMPLES[WORLD]))),
    ),
    Case("variances:0", "readings", array("variances", put(0, 0.0)), "invalid", "positive"),
    Case("variances:-0.0", "readings", array("variances", put(1, -0.0)), "invalid", "positive"),
    Case("variances:negative", "readings", array("variances", put(3, -1.0)), "invalid"),
    Case("variances:nan", "readings", array("variances", put(2, np.nan)), "non-finite", "NaN"),
    Case("variances:+inf", "readings", array("variances", put(2, np.inf)), "non-finite", "NaN"),
    Case("values:nan", "readings", array("values", put(0, np.nan)), "non-finite", "NaN"),
    Case("values:row-short", "readings", array("values", lambda a: a[:-1]), "invalid", "equal"),
    Case("cells:=C", "readings", array("cells", put(0, 625)), "out-of-range", "cells"),
    Case("cells:negative", "readings", array("cells", put(2, -1)), "out-of-range", "cells"),
    Case("sensors:=n", "readings", array("sensors", put(1, 20)), "out-of-range", "sensors"),
    Case("s.kind:unknown", "fault", scalar("kind", "explode"), "invalid", "kind"),
    Case("s.sensors:=n", "fault", scalar("sensors", [1, 20]), "out-of-range", "sensor"),
    Case("s.sensors:empty", "fault", scalar("sensors", []), "invalid", "at least one"),
    Case("s.seconds:negative", "fault", scalar("seconds", -1.0), "invalid", "seconds"),
    Case("s.ident:pattern", "fault", scalar("ident", "a b"), "invalid", "ident"),
    Case("s.seconds:nan", "fault", literal("seconds", "NaN"), "non-finite", "NaN"),
    Case(
        "s.wall_seconds:+inf",
        "history",
        literal("wall_seconds", "Infinity"),
        "non-finite",
        "Infinity",
    ),
    Case("s.books:nan", "map", literal("books", '{"x":NaN}'), "non-finite", "NaN"),
    Case(
        "s.links:-inf",
        "map",
        literal("links", '{"1":[[-Infinity,0.0]]}'),
        "non-finite",
        "Infinity",
    ),
    Case(
        "s.faults:nan",
        "history",
        literal("faults", '[{"wall":NaN}]'),
        "non-finite",
        "NaN",
    ),
    # a float scalar declared finite, as text pydantic reads as a float: refused by pydantic
    Case("s.seconds:'NaN'", "fault", scalar("seconds", "NaN"), "non-finite", "finite number"),
    Case("s.seconds:'-inf'", "fault", scalar("seconds", "-inf"), "non-finite", "finite number"),
    # a JSON number too large for a float, which json.loads would read as an infinity
    Case("s.seconds:1e400", "fault", literal("seconds", "1e400"), "non-finite", "overflows"),
    Case("s.books:1e999", "map", literal("books", '{"x":1e999}'), "non-finite", "overflows"),
    Case("estimate:nan", "map", array("estimate", put((0, 0), np.nan)), "non-finite", "NaN"),
    Case("known:shape", "map", array("known", lambda a: a[:, :-1]), "invalid", "known"),
    Case("late:row-short", "history", array("late", lambda a: a[:-1]), "invalid", "late"),
]


def test_the_cases_have_unique_names() -> None:
    names = [f"{c.sample}/{c.name}" for c in CASES]
    assert len(names) == len(set(names))


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c.sample}/{c.name}")
def test_each_field_corrupted_alone_is_refused_for_its_reason(case: Case) -> None:
    msg = SAMPLES[case.sample]
    cls = type(msg)
    good = encode_binary(msg)
    log = Verdicts()
    # the same decoder, with the same limits, takes the message as it was ...
    assert accept(good, cls, CTX, log, limits=case.limits) is not None, log.details
    bad = case.corrupt(good)
    assert bad != good
    # ... and refuses it with one field broken, counted under the reason that names it
    assert accept(bad, cls, CTX, log, limits=case.limits) is None
    assert dict(log.counts) == {case.reason: 1}, log.details
    assert case.says in log.details[0]


def fuzzed(
    rng: np.random.Generator, encoder: Callable[[Message], bytes], first_seed: int, start: int
) -> Counter[str]:
    """Verdicts on 50 random changes (from byte `start` on) to each of three messages of every
    kind, encoded by `encoder`; each is a documented reason, and the decoder raises nothing
    but Rejected."""
    seen: Counter[str] = Counter()
    for cls, make in MAKERS.items():
        for seed in range(3):
            good = encoder(make(Draw(first_seed + seed)))
            for _ in range(50):
                data = mutate(rng, good, start=start)
                log = Counts("fuzz")
                with contextlib.suppress(Rejected):  # the decoder raises nothing else
                    decode(data, cls)
                if accept(data, cls, CTX, log) is not None:
                    seen["accepted"] += 1
                assert set(log.counts) <= DOCUMENTED, dict(log.counts)
                seen.update(log.counts)
    return seen


def test_random_changes_to_valid_messages_get_a_documented_verdict_and_reach_every_check() -> None:
    # past the magic, format, kind, schema
    seen = fuzzed(np.random.default_rng(21), encode_binary, 100, start=6)
    # the changes get past the preamble: the JSON, its descriptors and the values are reached
    for reason in ["malformed", "truncated", "invalid"]:
        assert seen[reason] >= 20, seen
    assert seen["out-of-range"] >= 10, seen
    assert seen["non-finite"] >= 3, seen
    assert seen["accepted"] >= 20, seen  # a changed float or digit is still a valid message


def test_a_long_missions_history_with_its_whole_fault_log_round_trips() -> None:
    """A 30-minute nemesis logs about a thousand faults; its history must still be read."""
    n, ticks = 10, 7248
    faults = [
        {"kind": "kill", "tick": t, "wall": t / 4.0, "sensors": [t % n, (t + 3) % n]}
        for t in range(0, 3000, 2)
    ]
    msg = HistoryReply(
        ticks=ticks,
        n=n,
        dims=2,
        trajectory=f64(np.zeros((ticks + 1, n * 2))),
        leader=f64(np.zeros((ticks, 2))),
        late=i64(np.zeros(n, dtype=np.int64)),
        alive=np.ones((ticks, n), dtype="<u1"),
        wall_seconds=1800.0,
        faults=faults,
    )
    data = encode_binary(msg)
    assert len(json.dumps(faults)) > 64 * 1024  # the old limit's worth, and more
    assert decode(data, HistoryReply).faults == faults


@pytest.mark.parametrize("bad", ["NaN", "Infinity", "-inf", float("nan"), float("inf")])
def test_a_scalar_nan_or_infinity_is_refused_even_spelled_as_a_string(bad: object) -> None:
    fields = {"source": "s", "tick": 1, "variants": ["stream"]}
    arrays = {k: np.zeros((1, 2)) for k in ("estimate", "confidence", "known")}
    MapReply(**fields, **arrays, books={"held": 1.0})  # the same message, finite: taken
    with pytest.raises(ValidationError, match="finite number"):
        MapReply.model_validate({**fields, **arrays, "books": {"held": bad}})
    with pytest.raises(ValidationError, match="finite number"):
        MapReply.model_validate({**fields, **arrays, "links": {"0": [[0.0, bad]]}})


# -- the JSON form -----------------------------------------------------------------------------


def test_what_is_published_travels_as_json_and_query_replies_in_the_binary_form() -> None:
    for cls, make in MAKERS.items():
        msg = make(Draw(3))
        want = encode_json(msg) if cls in PUBLISHED else encode_binary(msg)
        assert encode(msg) == want, cls.__name__
    assert {m.__name__ for m in PUBLISHED} == {
        "WorldState",
        "Stop",
        "Fault",
        "FaultAck",
        "Recorded",
    }


@pytest.mark.parametrize("cls", MAKERS, ids=lambda c: c.__name__)
def test_every_kind_round_trips_through_its_json_form_bit_for_bit(cls: type[Message]) -> None:
    for seed in range(15):
        msg = MAKERS[cls](Draw(seed))
        data = encode_json(msg)
        opening = b'{"message":"%s","version":%d' % (cls.__name__.encode(), cls.VERSION)
        assert data.startswith(opening)
        log = RejectLog("t")
        back = accept(data, cls, CTX, log)  # decoded, validated and checked
        assert back is not None, dict(log.counts)
        same_fields(msg, back)
        assert encode_binary(back) == encode_binary(msg)  # the two forms say the same
        assert as_json(encode_binary(msg)) == data


def test_the_json_form_is_the_plain_document_the_readme_describes() -> None:
    msg = WorldState(tick=4, ids=i32([0, 3]), q=f64([[1.5, -0.0], [5e-324, 2.0]]))
    assert json.loads(encode_json(msg)) == {
        "message": "WorldState",
        "version": 1,
        "tick": 4,
        "final": False,
        "ids": [0, 3],
        "q": [[1.5, -0.0], [5e-324, 2.0]],
        "shapes": {"ids": [2], "q": [2, 2]},
    }
    assert json.loads(encode_json(Stop(reason="over"))) == {
        "message": "Stop",
        "version": 1,
        "reason": "over",
    }


def test_a_document_written_by_hand_in_any_member_order_is_read() -> None:
    """What a sensor in another language writes: no shapes, ints for floats, any order."""
    text = b'{"reason":"low battery","version":1,"message":"Stop"}'
    assert decode(text, Stop) == Stop(reason="low battery")
    doc = {"q": [[1, 2.5]], "ids": [7], "message": "WorldState", "tick": 3, "version": 1}
    got = decode(json.dumps(doc).encode(), WorldState)
    assert got.q.tolist() == [[1.0, 2.5]]
    assert got.q.dtype == np.dtype("<f8")
    assert got.final is False


def test_an_empty_array_keeps_its_width_through_shapes() -> None:
    empty = WorldState(tick=0, ids=i32([]), q=f64(np.zeros((0, 2))))
    assert decode(encode_json(empty), WorldState).q.shape == (0, 2)
    bare = b'{"message":"WorldState","version":1,"tick":0,"ids":[],"q":[]}'
    log = RejectLog("t")
    assert accept(bare, WorldState, CTX, log) is None  # (0, 0): not this swarm's dims
    assert dict(log.counts) == {"out-of-range": 1}


GOOD_JSON = encode_json(SAMPLES[WORLD])


def json_case(change: Callable[[dict[str, Any]], None]) -> bytes:
    doc = json.loads(GOOD_JSON)
    change(doc)
    return json.dumps(doc).encode()


def _set(name: str, value: Any) -> Callable[[dict[str, Any]], None]:
    return lambda doc: doc.__setitem__(name, value)


def _drop(name: str) -> Callable[[dict[str, Any]], None]:
    return lambda doc: doc.pop(name)


JSON_CASES: dict[str, tuple[bytes, str]] = {
    "not JSON": (b"{not json", "malformed"),
    "a list": (b"[1, 2, 3, 4, 5, 6]", "bad-magic"),  # not the JSON opening: a binary form
    "not an object": (b'{"message"}', "malformed"),
    "no name": (json_case(_drop("message")), "malformed"),
    "a name not ours": (json_case(_set("message", "Telemetry")), "unknown-kind"),
    "another kind": (json_case(_set("message", "Stop")), "unexpected-kind"),
    "version 2": (json_case(_set("version", 2)), "wrong-version"),
    "version as text": (json_case(_set("version", "1")), "wrong-version"),
    "version true": (json_case(_set("version", True)), "wrong-version"),
    "no version": (json_case(_drop("version")), "wrong-version"),
    "a member not ours": (json_case(_set("colour", "red")), "invalid"),
    "a field missing": (json_case(_drop("tick")), "invalid"),
    "an array missing": (json_case(_drop("q")), "invalid"),
    "a bool in an int array": (json_case(_set("ids", [0, True, 7, 19])), "malformed"),
    "a float in an int array": (json_case(_set("ids", [0, 3.0, 7, 19])), "malformed"),
    "text in a float array": (json_case(_set("q", [["1", 2.0]] * 4)), "malformed"),
    "null in a float array": (json_case(_set("q", [[None, 2.0]] * 4)), "malformed"),
    "a ragged array": (json_case(_set("q", [[1.0, 2.0]] * 3 + [[1.0]])), "malformed"),
    "a flat array of rank 2": (json_case(_set("q", [1.0] * 8)), "malformed"),
    "an array of rank 2 for 1": (json_case(_set("ids", [[0], [3], [7], [19]])), "malformed"),
    "an array as an object": (json_case(_set("ids", {"0": 1})), "malformed"),
    "an id beyond int32": (json_case(_set("ids", [0, 2**31, 7, 19])), "invalid"),
    "an id beyond every int": (json_case(_set("ids", [0, 2**64, 7, 19])), "invalid"),
    "an id beyond the swarm": (json_case(_set("ids", [0, 3, 7, 20])), "out-of-range"),
    "shapes not fitting": (json_case(_set("shapes", {"q": [2, 4]})), "malformed"),
    "shapes of no array": (json_case(_set("shapes", {"tick": [1]})), "malformed"),
    "shapes as a list": (json_case(_set("shapes", [[4]])), "malformed"),
    "NaN": (GOOD_JSON.replace(b'"tick":5', b'"tick":NaN'), "non-finite"),
    "NaN in an array": (
        json_case(_set("q", [[0.5, "@"]] * 4)).replace(b'"@"', b"NaN"),
        "non-finite",
    ),
    "1e400": (GOOD_JSON.replace(b'"tick":5', b'"tick":1e400'), "non-finite"),
    "an integer of 5000 digits": (
        GOOD_JSON.replace(b'"tick":5', b'"tick":' + b"9" * 5000),
        "malformed",
    ),
    "nested too deep": (
        GOOD_JSON.replace(b'"final":false', b'"final":' + b"[" * 100_000 + b"]" * 100_000),
        "malformed",
    ),
    "not UTF-8": (GOOD_JSON.replace(b'"tick"', b'"t\xffck"'), "malformed"),
}


@pytest.mark.parametrize("name", JSON_CASES)
def test_a_bad_json_form_is_refused_for_its_reason(name: str) -> None:
    bad, reason = JSON_CASES[name]
    log = Verdicts()
    assert accept(GOOD_JSON, WorldState, CTX, log) is not None, log.details
    assert accept(bad, WorldState, CTX, log) is None
    assert dict(log.counts) == {reason: 1}, log.details


def test_a_json_form_over_the_limits_is_refused() -> None:
    log = Verdicts()
    small = Limits(max_bytes=len(GOOD_JSON) - 1)
    assert accept(GOOD_JSON, WorldState, CTX, log, limits=small) is None
    few_rows = Limits(max_rows=7)  # the sample's q has 8 values
    assert accept(GOOD_JSON, WorldState, CTX, log, limits=few_rows) is None
    assert dict(log.counts) == {"oversized": 2}, log.details


def test_random_changes_to_json_forms_get_a_documented_verdict() -> None:
    seen = fuzzed(np.random.default_rng(22), encode_json, 200, start=1)  # past the brace
    assert seen["malformed"] >= 50, seen
    assert seen["accepted"] >= 10, seen


def same_fields(msg: Message, back: Message) -> None:
    """`back` carries every field of `msg`: arrays of the declared dtype and shape with the very
    bytes (-0.0 and all), scalars the same JSON (floats bit for bit too)."""
    cls = type(msg)
    for name in cls.model_fields:
        want, got = getattr(msg, name), getattr(back, name)
        if name in cls.ARRAYS:
            assert got.dtype == cls.ARRAYS[name].np_dtype, name
            assert got.shape == want.shape, name
            assert got.tobytes() == want.tobytes(), name
        else:
            assert json.dumps(got) == json.dumps(want), name
