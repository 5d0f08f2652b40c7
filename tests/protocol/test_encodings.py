"""Every payload's Zenoh encoding (protocol/encodings.py), as the README documents it, and as a
plain zenoh session that knows nothing of ours sees it on a put and on a query's reply."""

from __future__ import annotations

import asyncio
import json
import queue

import numpy as np
import pytest
import zenoh

from coopsense.protocol.bus import Bus, BusConfig
from coopsense.protocol.codec import encode
from coopsense.protocol.encodings import encoding_of
from coopsense.protocol.frames import HOT_KINDS
from coopsense.protocol.messages import ALL_MESSAGES, MapReply, Stop

WAIT = 5.0


def documented(fmt: str, name: str, version: int) -> str:
    """The encoding as the README writes it."""
    return f"application/octet-stream;coopsense/{fmt}/{name}/v{version}"


def test_each_control_message_and_frame_is_named_with_its_format_and_version() -> None:
    for m in ALL_MESSAGES:
        opening = b"CS" + bytes([1, m.KIND, m.VERSION])
        assert encoding_of(opening + b"rest") == documented("control", m.__name__, m.VERSION)
    for c in HOT_KINDS:
        opening = b"CS" + bytes([2, c.LAYOUT.kind, c.LAYOUT.version])
        assert encoding_of(opening) == documented("wire", c.__name__, c.LAYOUT.version)
    assert encoding_of(encode(Stop(reason="over"))) == documented("control", "Stop", 1)


@pytest.mark.parametrize("payload", [b"", b"CS", b"CS\x01\xff\x01", b"XX\x01\x07\x01", b"probe"])
def test_a_payload_not_ours_is_unknown(payload: bytes) -> None:
    assert encoding_of(payload) == "application/octet-stream;coopsense/unknown"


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
    payload = encode(Stop(reason="over"))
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
            assert str(sample.encoding) == documented("control", "Stop", 1)
        sub.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stubs leave it untyped
    finally:
        plain.close()  # type: ignore[no-untyped-call]


@pytest.mark.asyncio
async def test_a_query_asking_format_json_gets_the_message_as_plain_json(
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
                binary = await asyncio.wait_for(_first_reply(plain, "enc/agent/3/map"), WAIT)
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
    }
    assert str(binary.encoding) == documented("control", "MapReply", 1)  # no parameter: ours
    assert binary.payload.to_bytes() == encode(reply)


async def _first_reply(plain: zenoh.Session, selector: str) -> zenoh.Sample:
    """Query `selector` until the queryable answers (bounded by the caller)."""
    while True:
        replies = await asyncio.to_thread(lambda: list(plain.get(selector, timeout=1.0)))
        for r in replies:
            if r.ok is not None:
                return r.ok
