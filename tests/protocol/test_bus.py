"""The zenoh bus over real sessions on loopback, and its Inbox as pure logic."""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from pydantic import ValidationError

from coopsense.protocol.bus import (
    Bus,
    BusClosedError,
    BusConfig,
    BusError,
    Inbox,
    InboxClosed,
    IncomingQuery,
    LivelinessEvent,
    QueryError,
    Received,
    free_tcp_endpoint,
)
from tests.conftest import OpenClient

WAIT = 5.0  # upper bound for anything that should take milliseconds on loopback
PROBE = b"probe"


def _feed(inbox: Inbox[int], items: range) -> threading.Thread:
    """A plain thread standing in for zenoh's callback thread."""

    def run() -> None:
        for item in items:
            inbox.push(item)

    thread = threading.Thread(target=run)
    thread.start()
    return thread


async def _connect(sender: Bus, inbox: Inbox[Received], key: str) -> int:
    """Publish probes on ``key`` until one arrives (before any other traffic); how many sent.

    A matching subscriber is not proof enough: on an overloaded machine the first put after
    ``wait_matched`` was seen to vanish (1 in 40 fresh session pairs).
    """
    await asyncio.wait_for(sender.publisher(key).wait_matched(), WAIT)
    sent = 0
    async with asyncio.timeout(WAIT):
        while True:
            sender.put(key, PROBE)
            sent += 1
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(inbox.get(), 0.05)
                return sent


async def _drain(inbox: Inbox[Received], count: int) -> list[Received]:
    """The next ``count`` messages that are not probes."""
    got: list[Received] = []
    async with asyncio.timeout(WAIT):
        while len(got) < count:
            got += [r for r in await inbox.get_batch() if r.payload != PROBE]
    return got


async def _event(inbox: Inbox[LivelinessEvent], wanted: LivelinessEvent) -> None:
    async with asyncio.timeout(WAIT):
        while await inbox.get() != wanted:
            pass


async def _answered(bus: Bus, selector: str, payload: bytes | None = None) -> list[Received]:
    """Query until the queryable's declaration has reached the router, then its replies."""
    async with asyncio.timeout(WAIT):
        while True:
            # An unanswered get returns as soon as the router knows no queryable matches.
            if replies := await bus.get(selector, timeout=1.0, payload=payload):
                return replies


# --- Inbox: pure logic, fed from a plain thread -------------------------------------------


@pytest.mark.asyncio
async def test_inbox_sheds_the_oldest_and_counts() -> None:
    inbox: Inbox[int] = Inbox(maxlen=3)
    _feed(inbox, range(10)).join()
    assert inbox.get_nowait_all() == [7, 8, 9]
    assert (inbox.received, inbox.shed, len(inbox)) == (10, 7, 0)


@pytest.mark.asyncio
async def test_one_wakeup_per_burst(monkeypatch: pytest.MonkeyPatch) -> None:
    loop = asyncio.get_running_loop()
    calls: list[object] = []
    real = loop.call_soon_threadsafe

    def counting(callback: Callable[..., object], *args: object) -> asyncio.Handle:
        calls.append(callback)
        return real(callback, *args)

    monkeypatch.setattr(loop, "call_soon_threadsafe", counting)
    inbox: Inbox[int] = Inbox()
    # Joining blocks the loop, so the whole burst lands before the loop can react.
    _feed(inbox, range(10_000)).join()
    assert await asyncio.wait_for(inbox.get_batch(), WAIT) == list(range(10_000))
    assert len(calls) == inbox.wakeups == 1


@pytest.mark.asyncio
async def test_concurrent_feed_loses_nothing_with_few_wakeups() -> None:
    count = 100_000
    inbox: Inbox[int] = Inbox(maxlen=count)
    thread = _feed(inbox, range(count))
    got: list[int] = []
    async with asyncio.timeout(WAIT):
        while len(got) < count:
            got += await inbox.get_batch(max_items=5_000)
    thread.join()
    assert got == list(range(count))
    assert inbox.shed == 0
    assert 1 <= inbox.wakeups < count // 10


@pytest.mark.asyncio
async def test_cancelled_get_takes_nothing() -> None:
    inbox: Inbox[str] = Inbox()
    with pytest.raises(TimeoutError):
        await asyncio.wait_for(inbox.get(), 0.01)
    waiter = asyncio.create_task(inbox.get())
    await asyncio.sleep(0)
    inbox.push("kept")
    inbox._wake()  # the waiter's wake-up is now scheduled: cancel it before it runs
    waiter.cancel()
    with pytest.raises(asyncio.CancelledError):
        await waiter
    assert len(inbox) == 1
    assert await asyncio.wait_for(inbox.get(), WAIT) == "kept"


@pytest.mark.asyncio
async def test_close_wakes_waiters_after_queued_items() -> None:
    inbox: Inbox[int] = Inbox()
    waiter = asyncio.create_task(inbox.get())
    await asyncio.sleep(0)
    inbox.close()
    with pytest.raises(InboxClosed):
        await asyncio.wait_for(waiter, WAIT)
    late: Inbox[int] = Inbox()
    late.push(1)
    late.close()
    late.push(2)  # ignored: closed
    assert [item async for item in late] == [1]


# --- Bus over a real router ---------------------------------------------------------------


@pytest.mark.asyncio
async def test_pubsub_round_trip_through_the_router(open_client: OpenClient) -> None:
    sender, receiver = await open_client(), await open_client()
    inbox = receiver.subscribe("coop/test/*")
    probes = await _connect(sender, inbox, "coop/test/a")
    for i in range(1000):
        sender.put("coop/test/a", i.to_bytes(4, "little"))
    got = await _drain(inbox, 1000)
    assert got == [Received("coop/test/a", i.to_bytes(4, "little")) for i in range(1000)]
    assert 1000 < inbox.received <= 1000 + probes
    assert inbox.shed == 0
    assert inbox.wakeups < 1000


@pytest.mark.asyncio
async def test_one_inbox_fed_by_two_subscriptions(open_client: OpenClient) -> None:
    sender, receiver = await open_client(), await open_client()
    inbox = receiver.subscribe("coop/test/tick/1")
    assert receiver.subscribe("coop/test/rx/1", into=inbox) is inbox
    keys = ("coop/test/tick/1", "coop/test/rx/1")
    for key in keys:
        await _connect(sender, inbox, key)
    for key in keys:
        sender.put(key, key.encode())
    got = await _drain(inbox, 2)
    assert sorted(got) == [Received(k, k.encode()) for k in ("coop/test/rx/1", "coop/test/tick/1")]
    inbox.close()  # undeclares both subscribers
    assert receiver._declared == []


@pytest.mark.asyncio
async def test_publisher_is_declared_once_per_key(open_client: OpenClient) -> None:
    sender, receiver = await open_client(), await open_client()
    inbox = receiver.subscribe("coop/test/**")
    probes = {key: await _connect(sender, inbox, key) for key in ("coop/test/a", "coop/test/b")}
    for _ in range(50):
        sender.put("coop/test/a", b"a")
    for _ in range(20):
        sender.put("coop/test/b", b"b")
    got = await _drain(inbox, 70)
    assert sorted({r.key for r in got}) == ["coop/test/a", "coop/test/b"]
    assert sender.publisher("coop/test/a") is sender.publisher("coop/test/a")
    assert sender.publisher_declarations == 2
    assert sender.published == {
        "coop/test/a": 50 + probes["coop/test/a"],
        "coop/test/b": 20 + probes["coop/test/b"],
    }
    with pytest.raises(ValueError, match="block"):
        sender.publisher("coop/test/a", block=True)


@pytest.mark.asyncio
async def test_queryable_get_round_trip(open_client: OpenClient) -> None:
    client, server = await open_client(), await open_client()
    queries = server.queryable("coop/test/map/*")
    seen: list[tuple[str, str, bytes | None]] = []

    ignored: list[IncomingQuery] = []

    async def serve() -> None:
        async for query in queries:
            seen.append((query.key, query.parameters, query.payload))
            if query.parameters == "fail=1":
                query.reply_err(b"no map yet")
            elif query.parameters == "ignore=1":
                ignored.append(query)
            else:
                query.reply(b"map:" + (query.payload or b""))

    server_task = asyncio.create_task(serve())
    replies = await _answered(client, "coop/test/map/3?round=7", payload=b"hi")
    assert replies == [Received("coop/test/map/3", b"map:hi")]
    assert ("coop/test/map/3", "round=7", b"hi") in seen
    # A finalised query releases the querier at once instead of at its timeout.
    started = time.monotonic()
    assert await client.get("coop/test/map/4", timeout=WAIT) == [
        Received("coop/test/map/4", b"map:")
    ]
    assert time.monotonic() - started < WAIT / 2
    with pytest.raises(QueryError, match="no map yet") as failed:
        await client.get("coop/test/map/3?fail=1", timeout=WAIT)
    assert failed.value.errors == [b"no map yet"]
    assert await client.get("coop/test/nobody/home", timeout=WAIT) == []
    assert await client.get("coop/test/map/3?ignore=1", timeout=0.2) == []  # timed out
    assert len(ignored) == 1
    await server.close()
    await asyncio.wait_for(server_task, WAIT)


@pytest.mark.asyncio
async def test_liveliness_token_appears_and_disappears(open_client: OpenClient) -> None:
    watcher, sensor = await open_client(), await open_client()
    events = watcher.watch_liveliness("coop/test/alive/**")
    token = sensor.token("coop/test/alive/sensor/1")
    await _event(events, LivelinessEvent("coop/test/alive/sensor/1", alive=True))
    token.undeclare()
    token.undeclare()
    await _event(events, LivelinessEvent("coop/test/alive/sensor/1", alive=False))
    assert not token.alive


@pytest.mark.asyncio
async def test_close_is_idempotent_bounded_and_final(open_client: OpenClient) -> None:
    bus = await open_client()
    inbox = bus.subscribe("coop/test/x")
    bus.queryable("coop/test/q")
    bus.token("coop/test/alive/x")
    bus.put("coop/test/x", b"before close")
    waiter = asyncio.create_task(_drain(inbox, 10))
    started = time.monotonic()
    await asyncio.wait_for(bus.close(), WAIT)
    await asyncio.wait_for(bus.close(), WAIT)
    assert time.monotonic() - started < WAIT
    assert bus.closed
    with pytest.raises(InboxClosed):
        await waiter
    with pytest.raises(BusClosedError):
        bus.put("coop/test/x", b"after close")
    with pytest.raises(BusClosedError):
        bus.subscribe("coop/test/y")
    with pytest.raises(BusClosedError):
        await bus.get("coop/test/q", timeout=0.1)


@pytest.mark.asyncio
async def test_open_fails_clearly_without_a_router() -> None:
    endpoint = free_tcp_endpoint()
    with pytest.raises(BusError, match="cannot open a zenoh client session") as caught:
        await Bus.open(BusConfig(mode="client", connect=[endpoint]))
    message = str(caught.value)
    assert f"connect {endpoint}" in message
    assert ".rs:" not in message  # no place in zenoh's Rust sources
    assert "Single(" not in message


# --- BusConfig ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("connect", ["localhost:7447"], "must look like 'proto/address'"),
        ("listen", ["tcp/127.0.0.1"], "host:port"),
        ("connect", ["tcp/127.0.0.1:70000"], "port in 0..65535"),
        ("overrides", ["mode"], "path/to/key=json5value"),
        ("config_file", "/nonexistent/zenoh.json5", "does not exist"),
        ("user", "alice", "user and password must be given together"),
    ],
)
def test_config_validation_names_the_problem(field: str, value: object, message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        BusConfig.model_validate({field: value})


def test_config_accepts_zenoh_endpoint_forms() -> None:
    config = BusConfig(
        connect=["tcp/[::1]:7447", "udp/10.0.0.1:7447#iface=eth0", "unixsock-stream//tmp/z"]
    )
    assert len(config.connect) == 3


def test_config_file_then_fields_then_overrides(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(
        '{ mode: "client", // json5: comments and unquoted keys\n'
        '  connect: { endpoints: ["tcp/127.0.0.1:7000"] }, scouting: { delay: 250 } }\n'
    )
    from_file = BusConfig(config_file=path, overrides=["scouting/delay=0"]).to_zenoh()
    assert json.loads(from_file.get_json("mode")) == "client"  # default mode did not override
    assert json.loads(from_file.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7000"]
    assert json.loads(from_file.get_json("scouting/delay")) == 0
    explicit = BusConfig(
        config_file=path, mode="peer", user="alice", password="s3cret", listen=["tcp/0.0.0.0:0"]
    ).to_zenoh()
    assert json.loads(explicit.get_json("mode")) == "peer"
    assert json.loads(explicit.get_json("listen/endpoints")) == ["tcp/0.0.0.0:0"]
    assert json.loads(explicit.get_json("transport/auth/usrpwd/user")) == "alice"
    with pytest.raises(ValueError, match="scouting/delay"):
        BusConfig(overrides=["scouting/delay={not json5"]).to_zenoh()


@pytest.mark.asyncio
async def test_config_file_reaches_the_router(tmp_path: Path, router_endpoint: str) -> None:
    path = tmp_path / "client.json5"
    path.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [router_endpoint]}}))
    async with (
        await Bus.open(BusConfig(config_file=path)) as a,
        await Bus.open(BusConfig(config_file=path)) as b,
    ):
        inbox = b.subscribe("coop/test/file")
        await _connect(a, inbox, "coop/test/file")
        a.put("coop/test/file", b"via file")
        assert await _drain(inbox, 1) == [Received("coop/test/file", b"via file")]


def test_the_lease_is_set_in_ms_and_a_users_cfg_still_wins() -> None:
    conf = BusConfig(mode="client", connect=["tcp/127.0.0.1:7447"])
    assert json.loads(conf.with_lease(1.5).to_zenoh().get_json("transport/link/tx/lease")) == 1500
    mine = BusConfig(mode="client", overrides=["transport/link/tx/lease=4000"]).with_lease(1.5)
    assert json.loads(mine.to_zenoh().get_json("transport/link/tx/lease")) == 4000
