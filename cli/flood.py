"""Bad traffic for a running swarm: malformed, oversized, NaN, wrong-version and impersonating
frames, on the keys sensors and the radio listen to. Nothing it sends is a valid message for
the key it goes on, so a swarm that validates at its edges must reject and count every one.
"""

from __future__ import annotations

import asyncio
import json
import struct
from collections import Counter
from collections.abc import Iterator

import numpy as np

from protocol.bus import Bus, BusConfig
from protocol.codec import encode
from protocol.keys import Keys
from protocol.messages import Beacon, RxBundle, TickMsg, f64, i32

NAN = struct.pack("<d", float("nan"))


def _beacon(sender: int, cells: int = 3) -> bytes:
    return encode(
        Beacon(
            sender=sender,
            tick=1,
            q=f64([0.0, 0.0]),
            p=f64([0.0, 0.0]),
            cells=i32(np.arange(cells)),
            variances=f64(np.ones(cells)),
        )
    )


def _tick(sensor: int) -> bytes:
    return encode(
        TickMsg(
            sensor=sensor,
            tick=10**9,
            q=f64([0.0, 0.0]),
            p=f64([0.0, 0.0]),
            cells=i32([]),
            values=f64([]),
            variances=f64([]),
        )
    )


def _huge_claim(kind: int) -> bytes:
    """A header that claims an array of a billion items over a few bytes."""
    header = json.dumps({"s": {}, "a": [["cells", [10**9]]]}).encode()
    return struct.pack("<2sBBBBI", b"CS", 1, kind, 1, 0, len(header)) + header + b"\0" * 8


def bad_frames(n: int, seed: int = 0) -> Iterator[tuple[str, int, str, bytes]]:
    """(target, sensor, what, payload) of bad frames, round the sensors: the payload goes on
    that sensor's key of kind `target` (tx, rx or tick)."""
    rng = np.random.default_rng(seed)
    k = 0
    while True:
        i = k % n
        other = (i + 1) % n
        good = _beacon(i)
        choices: list[tuple[str, str, bytes]] = [
            ("tx", "garbage", rng.bytes(int(rng.integers(1, 200)))),
            ("tx", "truncated", good[: len(good) // 2]),
            ("tx", "wrong-version", good[:4] + bytes([good[4] + 7]) + good[5:]),
            ("tx", "nan", good[:-8] + NAN),
            ("tx", "impersonation", _beacon(other)),
            ("tx", "huge-claim", _huge_claim(Beacon.KIND)),
            ("tx", "wrong-kind", _tick(i)),
            ("rx", "garbage", rng.bytes(int(rng.integers(1, 200)))),
            ("rx", "wrong-receiver", _bundle_for(other, good)),
            ("tick", "garbage", rng.bytes(int(rng.integers(1, 200)))),
            ("tick", "impersonation", _tick(other)),
            ("tick", "nan", _nan_tick(i)),
        ]
        target, what, payload = choices[k % len(choices)]
        yield target, i, what, payload
        k += 1


def _nan_tick(sensor: int) -> bytes:
    """A TickMsg whose position holds a NaN (q is the first array)."""
    data = bytearray(_tick(sensor))
    head = struct.unpack_from("<2sBBBBI", data)
    start = struct.calcsize("<2sBBBBI") + head[5]
    data[start : start + 8] = NAN
    return bytes(data)


def _bundle_for(receiver: int, frame: bytes) -> bytes:
    return encode(
        RxBundle(
            receiver=receiver,
            tick=1,
            round=0,
            senders=i32([0]),
            offsets=np.array([0, len(frame)], dtype="<i8"),
            frames=np.frombuffer(frame, dtype=np.uint8),
        )
    )


OVERSIZED_BYTES = 17 * 1024 * 1024  # over the decoder's 16 MiB limit
_START_TIMEOUT = 120.0


async def flood(
    endpoint: str,
    swarm: str,
    n: int,
    count: int,
    sent: Counter[str],
    rate: float = 1000.0,
    oversized: int = 3,
) -> None:
    """Once the mission runs, send `count` bad frames (plus `oversized` frames over the size
    limit) into the swarm at about `rate` per second, counting in `sent` what went, by key
    kind and by what it was."""
    keys = Keys(swarm)
    async with await Bus.open(BusConfig(mode="client", connect=[endpoint])) as bus:
        # only once the mission runs is everyone subscribed: what came earlier would be lost
        states = bus.subscribe(keys.world_state, maxlen=4)
        await asyncio.wait_for(states.get(), _START_TIMEOUT)
        states.close()

        # blocking publishers: a full queue waits rather than drops, so every frame counted
        # here is one the swarm must count too
        def put(key: str, payload: bytes) -> None:
            bus.publisher(key, block=True).put(payload)

        for k in range(oversized):
            put(keys.tx(k % n), b"CS" + b"\0" * OVERSIZED_BYTES)
            sent["tx/oversized"] += 1
        frames = bad_frames(n)
        batch = max(1, int(rate / 50))
        for k in range(count):
            target, i, what, payload = next(frames)
            key = {"tx": keys.tx, "rx": keys.rx, "tick": keys.tick}[target](i)
            put(key, payload)
            sent[f"{target}/{what}"] += 1
            if k % batch == batch - 1:
                await asyncio.sleep(batch / rate)
        await asyncio.sleep(0.5)  # let the last ones leave before the session closes
