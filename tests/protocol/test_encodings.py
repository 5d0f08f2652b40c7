"""Every payload's Zenoh encoding (protocol/encodings.py), as the README documents it, and as a
plain zenoh session that knows nothing of ours sees it on a put and on a query's reply; what is
published on the control plane is JSON such a session reads, and writes."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import queue

import numpy as np
import pytest
import zenoh

from coopsense.protocol.bus import Bus, BusConfig
from coopsense.protocol.codec import decode, encode, encode_binary
from coopsense.protocol.encodings import encoding_of
from coopsense.protocol.frames import HOT_KINDS
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import ALL_MESSAGES, Fault, MapReply, Stop, WorldState, f64, i32

WAIT = 5.0


def documented(fmt: str, name: str, version: int) -> str:
    """The encoding of a binary payload as the README writes it."""
    return f"application/octet-stream;coopsense/{fmt}/{name}/v{version}"


def documented_json(name: str, version: int) -> str:
    """The encoding of a control-plane message in its JSON form as the README writes it."""
    return f"application/json;coopsense/control/{name}/v{version}"


def test_each_control_message_and_frame_is_named_with_its_format_and_version() -> None:
    for m in ALL_MESSAGES:
        opening = b"CS" + bytes([1, m.KIND, m.VERSION])
        assert encoding_of(opening + b"rest") == documented("control", m.__name__, m.VERSION)
    for c in HOT_KINDS:
        opening = b"CS" + bytes([2, c.LAYOUT.kind, c.LAYOUT.version])
        assert encoding_of(opening) == documented("wire", c.__name__, c.LAYOUT.version)
    assert encoding_of(encode_binary(Stop(reason="over"))) == documented("control", "Stop", 1)
    for m in ALL_MESSAGES:
        opening = b'{"message":"%s","version":%d,' % (m.__name__.encode(), m.VERSION)
        assert encoding_of(opening + b'"rest":1}') == documented_json(m.__name__, m.VERSION)
    assert encoding_of(encode(Stop(reason="over"))) == documented_json("Stop", 1)


@pytest.mark.parametrize("payload", [b"", b"CS", b"CS\x01\xff\x01", b"XX\x01\x07\x01", b"probe"])
def test_a_payload_not_ours_is_unknown(payload: bytes) -> None:
    assert encoding_of(payload) == "application/octet-stream;coopsense/unknown"


@pytest.mark.parametrize("payload", [b"{}", b'{"message":"Telemetry","version":1}', b"{" * 3])
def test_json_not_ours_is_unknown(payload: bytes) -> None:
    assert encoding_of(payload) == "application/json;coopsense/unknown"


def plain_session(endpoint: str) -> zenoh.Session:
    """A zenoh session set up only from what the README says: client mode, our endpoint."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("client"))
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


@pytest.mark.asyncio
async def test_a_plain_zenoh_session_reads_the_encoding_of_a_put_and_of_a_reply(
    router_endpoint: str,
) -> None:
    payload = encode_binary(Stop(reason="over"))  # as a part of an older version sends it
    heard: queue.Queue[str] = queue.Queue()
    plain = await asyncio.to_thread(plain_session, router_endpoint)
    try:
        sub = plain.declare_subscriber("enc/stop", lambda s: heard.put(str(s.encoding)))
        async with await Bus.open(BusConfig(mode="client", connect=[router_endpoint])) as bus:
            await asyncio.wait_for(bus.publisher("enc/stop").wait_matched(), WAIT)
            async with asyncio.timeout(WAIT):
                while heard.empty():
                    bus.put("enc/stop", payload)
                    await asyncio.sleep(0.05)
            assert heard.get_nowait() == documented("control", "Stop", 1)

            queries = bus.queryable("enc/map")

            async def answer() -> None:
                while True:
                    for q in await queries.get_batch():
                        q.reply(payload)

            answering = asyncio.create_task(answer())
            try:
                async with asyncio.timeout(WAIT):
                    while True:
                        replies = await asyncio.to_thread(
                            lambda: list(plain.get("enc/map", timeout=1.0))
                        )
                        if replies:
                            break
            finally:
                answering.cancel()
            sample = replies[0].ok
            assert sample is not None, "the reply was an error"
            # a plain query gets the JSON form, which a generic tool prints
            assert str(sample.encoding) == "application/json;coopsense/control/Stop/v1"
            assert json.loads(sample.payload.to_bytes())["reason"] == "over"
        sub.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stubs leave it untyped
    finally:
        plain.close()  # type: ignore[no-untyped-call]


@pytest.mark.asyncio
async def test_a_plain_query_gets_json_and_ours_or_one_asking_format_binary_the_binary_form(
    router_endpoint: str,
) -> None:
    reply = MapReply(
        source="agent/3",
        tick=7,
        variants=["stream"],
        estimate=np.array([[1.5, 2.0]]),
        confidence=np.array([[3.0, 0.0]]),
        known=np.array([[1.0, 0.0]]),
        books={"held": 4.25},
    )
    plain = await asyncio.to_thread(plain_session, router_endpoint)
    try:
        async with await Bus.open(BusConfig(mode="client", connect=[router_endpoint])) as bus:
            queries = bus.queryable("enc/agent/3/map")

            async def answer() -> None:
                while True:
                    for q in await queries.get_batch():
                        q.reply(encode(reply))

            answering = asyncio.create_task(answer())
            try:
                got = await asyncio.wait_for(
                    _first_reply(plain, "enc/agent/3/map?format=json"), WAIT
                )
                plain_get = await asyncio.wait_for(_first_reply(plain, "enc/agent/3/map"), WAIT)
                binary = await asyncio.wait_for(
                    _first_reply(plain, "enc/agent/3/map?format=binary"), WAIT
                )
                ours = await bus.get("enc/agent/3/map", timeout=WAIT)
            finally:
                answering.cancel()
    finally:
        plain.close()  # type: ignore[no-untyped-call]
    assert str(got.encoding) == "application/json;coopsense/control/MapReply/v1"
    doc = json.loads(got.payload.to_bytes())
    assert doc == {
        "message": "MapReply",
        "version": 1,
        "source": "agent/3",
        "tick": 7,
        "variants": ["stream"],
        "counts": {},
        "books": {"held": 4.25},
        "links": {},
        "estimate": [[1.5, 2.0]],
        "confidence": [[3.0, 0.0]],
        "known": [[1.0, 0.0]],
        "shapes": {"estimate": [1, 2], "confidence": [1, 2], "known": [1, 2]},
    }
    # no parameter: the same JSON, as zenoh's z_get prints it
    assert str(plain_get.encoding) == str(got.encoding)
    assert plain_get.payload.to_bytes() == got.payload.to_bytes()
    assert str(binary.encoding) == documented("control", "MapReply", 1)
    assert binary.payload.to_bytes() == encode(reply)
    assert [r.payload for r in ours] == [encode(reply)]  # our own parts read the binary form


async def _first_reply(plain: zenoh.Session, selector: str) -> zenoh.Sample:
    """Query `selector` until the queryable answers (bounded by the caller)."""
    while True:
        replies = await asyncio.to_thread(lambda: list(plain.get(selector, timeout=1.0)))
        for r in replies:
            if r.ok is not None:
                return r.ok


@pytest.mark.asyncio
async def test_a_plain_zenoh_session_reads_published_control_messages_and_writes_one(
    router_endpoint: str,
) -> None:
    """What a tool, or a sensor in another language, does knowing only the README: subscribe to
    the swarm's keys and read each control-plane sample as the JSON its encoding names; put a
    Stop written by hand, which the swarm's parts take."""
    keys = Keys("enc")
    state = WorldState(tick=12, ids=i32([0, 4]), q=f64([[0.1, -0.0], [1e-300, 2.5]]))
    fault = Fault(kind="kill", sensors=[4], at_tick=20, ident="f1")
    heard: queue.Queue[tuple[str, str, bytes]] = queue.Queue()
    plain = await asyncio.to_thread(plain_session, router_endpoint)
    try:
        sub = plain.declare_subscriber(
            "coopsense/enc/**",
            lambda s: heard.put((str(s.key_expr), str(s.encoding), s.payload.to_bytes())),
        )
        async with await Bus.open(BusConfig(mode="client", connect=[router_endpoint])) as bus:
            stops = bus.subscribe(keys.stop)
            got: dict[str, tuple[str, bytes]] = {}
            async with asyncio.timeout(WAIT):
                while len(got) < 2:
                    bus.put(keys.world_state, encode(state))
                    bus.put(keys.fault, encode(fault))
                    await asyncio.sleep(0.05)
                    while not heard.empty():
                        key, encoding, payload = heard.get_nowait()
                        got[key] = (encoding, payload)
            by_hand = b'{"message": "Stop", "version": 1, "reason": "battery low"}'
            taken: list[Stop] = []
            async with asyncio.timeout(WAIT):
                while not taken:
                    plain.put(keys.stop, by_hand, encoding=documented_json("Stop", 1))
                    with contextlib.suppress(TimeoutError):
                        items = await asyncio.wait_for(stops.get_batch(), 0.2)
                        taken = [decode(item.payload, Stop) for item in items]
        sub.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stubs leave it untyped
    finally:
        plain.close()  # type: ignore[no-untyped-call]
    encoding, payload = got["coopsense/enc/world/state"]
    assert encoding == documented_json("WorldState", 1)
    doc = json.loads(payload)  # fails on a binary payload
    assert doc == {
        "message": "WorldState",
        "version": 1,
        "tick": 12,
        "final": False,
        "ids": [0, 4],
        "q": [[0.1, -0.0], [1e-300, 2.5]],
        "shapes": {"ids": [2], "q": [2, 2]},
    }
    assert math.copysign(1.0, doc["q"][0][1]) == -1.0  # every float as it was sent
    encoding, payload = got["coopsense/enc/admin/fault"]
    assert encoding == documented_json("Fault", 1)
    doc = json.loads(payload)
    assert (doc["message"], doc["kind"], doc["sensors"], doc["at_tick"], doc["ident"]) == (
        "Fault",
        "kill",
        [4],
        20,
        "f1",
    )
    assert taken[0] == Stop(reason="battery low")
