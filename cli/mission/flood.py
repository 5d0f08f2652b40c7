"""Bad traffic for a running swarm: malformed, oversized, NaN, wrong-version and impersonating
messages, on the keys the sensor hosts and the radio listen to. Nothing it sends is valid for
the key it goes on, and each bad message is bad in one place only (the container, or one frame
or tick inside a good container), so a swarm that checks at its edges must reject and count
every one, once.
"""

from __future__ import annotations

import asyncio
import struct
from collections import Counter
from collections.abc import Iterator

import numpy as np

from coopsense.protocol.bus import Bus, BusConfig
from coopsense.protocol.frames import Batch, Beacon, TickMsg, batch, delivery
from coopsense.protocol.keys import Keys, spec_of
from coopsense.protocol.wire import FORMAT, HEADER, MAGIC

NAN = struct.pack("<d", float("nan"))


def _beacon(sender: int) -> bytes:
    return Beacon(sender, 1, {"q": np.zeros(2), "p": np.zeros(2)}).encode()


def _tick(sensor: int, q: tuple[float, float] = (0.0, 0.0)) -> bytes:
    empty = np.zeros(0)
    blocks = {"q": np.array(q), "p": np.zeros(2), "values": empty, "variances": empty}
    return TickMsg(sensor, 10**9, blocks).encode()


def _huge_claim(kind: int) -> bytes:
    """A header whose directory claims a block of a billion rows over a few bytes."""
    head = HEADER.pack(MAGIC, FORMAT, kind, 1, 0, 1, 0, 0, 1, 0, 0)
    return head + struct.pack("<HHI", 3, 0, 10**9) + b"\0" * 8


def bad_frames(hosts: list[list[int]], seed: int = 0) -> Iterator[tuple[str, str, str, bytes]]:
    """(target, host, what, payload) of bad messages, round the hosts: the payload goes on
    that host's key of kind `target` (tx, rx or tick)."""
    rng = np.random.default_rng(seed)
    n = max(max(ids) for ids in hosts) + 1
    k = 0
    while True:
        ids = hosts[k % len(hosts)]
        i = ids[k % len(ids)]
        stranger = next(j for j in range(n + 1) if j not in ids)  # a sensor of another host
        good = _beacon(i)
        choices: list[tuple[str, str, bytes]] = [
            ("tx", "garbage", rng.bytes(int(rng.integers(1, 200)))),
            ("tx", "truncated", batch([(i, good)])[:-8]),
            ("tx", "wrong-version", batch([(i, good[:4] + bytes([good[4] + 7]) + good[5:])])),
            ("tx", "nan", batch([(i, good[:-8] + NAN)])),
            ("tx", "impersonation", batch([(stranger, _beacon(stranger))])),
            ("tx", "huge-claim", _huge_claim(Batch.LAYOUT.kind)),
            ("tx", "wrong-kind", batch([(i, _tick(i))])),
            ("rx", "garbage", rng.bytes(int(rng.integers(1, 200)))),
            ("rx", "wrong-receiver", delivery(1, 0, {i: good}, {stranger: [i]})),
            ("tick", "garbage", rng.bytes(int(rng.integers(1, 200)))),
            ("tick", "impersonation", batch([(i, _tick(stranger))])),
            ("tick", "nan", batch([(i, _tick(i, (float("nan"), 0.0)))])),
        ]
        target, what, payload = choices[k % len(choices)]
        yield target, spec_of(ids), what, payload
        k += 1


OVERSIZED_BYTES = 17 * 1024 * 1024  # over the decoder's 16 MiB limit
_START_TIMEOUT = 120.0


async def flood(
    endpoint: str,
    swarm: str,
    hosts: list[list[int]],
    count: int,
    sent: Counter[str],
    rate: float = 1000.0,
    oversized: int = 3,
) -> None:
    """Once the mission runs, send `count` bad messages (plus `oversized` ones over the size
    limit) into the swarm of these sensor `hosts` at about `rate` per second, counting in
    `sent` what went, by key kind and by what it was."""
    keys = Keys(swarm)
    names = [spec_of(ids) for ids in hosts]
    async with await Bus.open(BusConfig(mode="client", connect=[endpoint])) as bus:
        # only once the mission runs is everyone subscribed: what came earlier would be lost
        states = bus.subscribe(keys.world_state, maxlen=4)
        await asyncio.wait_for(states.get(), _START_TIMEOUT)
        states.close()

        # blocking publishers: a full queue waits rather than drops, so every message counted
        # here is one the swarm must count too
        def put(key: str, payload: bytes) -> None:
            bus.publisher(key, block=True).put(payload)

        for k in range(oversized):
            put(keys.tx(names[k % len(names)]), b"CS" + b"\0" * OVERSIZED_BYTES)
            sent["tx/oversized"] += 1
        frames = bad_frames(hosts)
        batch_size = max(1, int(rate / 50))
        for k in range(count):
            target, host, what, payload = next(frames)
            key = {"tx": keys.tx, "rx": keys.rx, "tick": keys.tick}[target](host)
            put(key, payload)
            sent[f"{target}/{what}"] += 1
            if k % batch_size == batch_size - 1:
                await asyncio.sleep(batch_size / rate)
        await asyncio.sleep(0.5)  # let the last ones leave before the session closes
