"""Access control over real Zenoh sessions on loopback: the router enforces protocol.access."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from pathlib import Path

import pytest
import pytest_asyncio

from coopsense.cli.mission.secrets import write_users
from coopsense.protocol.access import AccessPlan, acl, router_settings
from coopsense.protocol.bus import (
    Bus,
    BusConfig,
    BusError,
    Inbox,
    LivelinessEvent,
    Received,
    Router,
    free_tcp_endpoint,
)
from coopsense.protocol.keys import Keys

KEYS = Keys("acl")
HOSTS = ["0-1", "2-3"]  # the hosts of batches sensors-0 and sensors-1
WAIT = 10.0  # seconds: bound on a delivery that must come
SETTLE = 0.5  # the token test's: declarations reach the router


@pytest_asyncio.fixture
async def swarm(tmp_path: Path) -> AsyncIterator[tuple[AccessPlan, str]]:
    plan = AccessPlan.create("acl", [[0, 1], [2, 3]])
    settings = ["scouting/delay=0", *router_settings(plan, write_users(plan, tmp_path / "u"))]
    with Router(BusConfig(mode="router", listen=[free_tcp_endpoint()], overrides=settings)) as r:
        yield plan, r.endpoint


async def login(plan: AccessPlan, endpoint: str, user: str, password: str | None = None) -> Bus:
    secret = plan.passwords[user] if password is None else password
    return await Bus.open(BusConfig(mode="client", connect=[endpoint], user=user, password=secret))


async def heard_until(
    inbox: Inbox[Received], send: Callable[[bytes], None], marks: set[str]
) -> set[str]:
    """Call `send(tag)` (whose last puts are the markers, one on each key of `marks`, with
    payload `tag`) every 0.1 s until every key of `marks` has come into `inbox`, then once more
    with a tag of its own, and wait for that round's markers too; the keys of all it received.

    The positive control of a negative assertion: the first markers show the subscriptions
    live, so the last round went to live ones; once its markers, put after the rest of it on
    the same session, have come through the router, so has anything of it that was going to
    (one session, one router: the order holds)."""
    keys: set[str] = set()
    async with asyncio.timeout(WAIT):
        while not marks <= keys:
            send(b"marker")
            await asyncio.sleep(0.1)
            keys |= {item.key for item in inbox.get_nowait_all()}
        send(b"last marker")
        last: set[str] = set()
        while not marks <= last:
            for item in await inbox.get_batch():
                keys.add(item.key)
                if item.payload == b"last marker":
                    last.add(item.key)
    return keys


@pytest.mark.asyncio
async def test_a_sensor_batch_sends_only_on_its_own_hosts_keys(
    swarm: tuple[AccessPlan, str],
) -> None:
    plan, endpoint = swarm
    async with await login(plan, endpoint, "broker") as broker:
        heard = broker.subscribe(KEYS.tx("*"))  # the radio's
        broker.subscribe(KEYS.control("*"), into=heard)  # and the world's
        async with await login(plan, endpoint, "sensors-0") as batch:

            def send(tag: bytes) -> None:
                for host in [*HOSTS, "0-3"]:
                    batch.put(KEYS.tx(host), b"frames")
                    batch.put(KEYS.control(host), b"controls")
                batch.put(KEYS.tx("0-1"), tag)  # the markers: on its own host's keys
                batch.put(KEYS.control("0-1"), tag)

            own = {KEYS.tx("0-1"), KEYS.control("0-1")}
            keys = await heard_until(heard, send, own)
    assert keys == own  # what it may send came through, and nothing else


@pytest.mark.asyncio
async def test_a_sensor_batch_hears_only_its_own_hosts_traffic(
    swarm: tuple[AccessPlan, str],
) -> None:
    plan, endpoint = swarm
    async with (
        await login(plan, endpoint, "broker") as broker,
        await login(plan, endpoint, "sensors-0") as batch,
    ):
        heard = batch.subscribe(KEYS.rx("*"))
        for host in HOSTS:
            batch.subscribe(KEYS.rx(host), into=heard)
            batch.subscribe(KEYS.tick(host), into=heard)

        def send(tag: bytes) -> None:
            for host in HOSTS:
                broker.put(KEYS.rx(host), b"delivery")
                broker.put(KEYS.tick(host), b"ticks")
            broker.put(KEYS.rx("0-1"), tag)  # the markers: on its own host's keys
            broker.put(KEYS.tick("0-1"), tag)

        own = {KEYS.rx("0-1"), KEYS.tick("0-1")}
        keys = await heard_until(heard, send, own)
    assert keys == own  # its own traffic came (two subscriptions match rx), and none else


async def tokens(inbox: Inbox[LivelinessEvent], count: int) -> list[tuple[str, bool]]:
    """The next `count` token events of `inbox` (bounded by SETTLE * 10)."""
    got: list[tuple[str, bool]] = []
    async with asyncio.timeout(SETTLE * 10):
        while len(got) < count:
            got += [(e.key, e.alive) for e in await inbox.get_batch()]
    return got


@pytest.mark.asyncio
async def test_a_sensor_batch_sees_its_world_the_sensors_and_the_claims_come_and_go(
    swarm: tuple[AccessPlan, str],
) -> None:
    # a batch ends when its world goes, sends a gone sensor nothing more, and yields its ids
    # to an older claim: each needs the tokens of others
    plan, endpoint = swarm
    async with (
        await login(plan, endpoint, "broker") as broker,
        await login(plan, endpoint, "sensors-1") as other,
        await login(plan, endpoint, "sensors-0") as batch,
    ):
        world = broker.token(KEYS.alive("world", 0))
        sensor = other.token(KEYS.alive("sensor", 2))
        claim = other.token(KEYS.claim("17/2-3"))
        forged = other.token(KEYS.claim("16/0-1"))  # a claim on ids not its own
        await asyncio.sleep(SETTLE)
        watched = [KEYS.alive("world", 0), KEYS.alive("sensor", "*"), KEYS.claims]
        seen = [await tokens(batch.watch_liveliness(key), 1) for key in watched]
        assert seen == [
            [(KEYS.alive("world", 0), True)],
            [(KEYS.alive("sensor", 2), True)],
            [(KEYS.claim("17/2-3"), True)],  # not the forged one: the router refused it
        ]
        going = batch.watch_liveliness(KEYS.alive("*", "*"), history=False)
        await asyncio.sleep(SETTLE)
        world.undeclare()
        sensor.undeclare()
        assert sorted(await tokens(going, 2)) == [
            (KEYS.alive("sensor", 2), False),
            (KEYS.alive("world", 0), False),
        ]
        claim.undeclare()
        forged.undeclare()


@pytest.mark.asyncio
@pytest.mark.parametrize("who", ["nobody", "wrong password", "unknown user"])
async def test_a_stranger_cannot_even_connect(swarm: tuple[AccessPlan, str], who: str) -> None:
    _, endpoint = swarm
    config = {
        "nobody": BusConfig(mode="client", connect=[endpoint]),
        "wrong password": BusConfig(
            mode="client", connect=[endpoint], user="sensors-0", password="guess"
        ),
        "unknown user": BusConfig(mode="client", connect=[endpoint], user="eve", password="x"),
    }[who]
    with pytest.raises(BusError):
        await Bus.open(config)


def test_the_rules_deny_by_default_and_name_every_batch() -> None:
    plan = AccessPlan.create("acl", [[0, 1], [2, 3]])
    block = acl(plan)
    assert block["default_permission"] == "deny"
    users = {u for s in block["subjects"] for u in s["usernames"]}
    assert users == {"broker", "admin", "sensors-0", "sensors-1"}
    sends = next(r for r in block["rules"] if r["id"] == "sensors-1-send")
    assert sorted(sends["key_exprs"]) == sorted(
        [KEYS.tx("2-3"), KEYS.control("2-3"), KEYS.fault_ack("sensors-2-3")]
    )


def test_the_users_file_is_readable_by_its_owner_only(tmp_path: Path) -> None:
    plan = AccessPlan.create("acl", [[0]])
    path = write_users(plan, tmp_path / "users.txt")
    assert path.stat().st_mode & 0o077 == 0
    assert len(path.read_text().splitlines()) == 3
