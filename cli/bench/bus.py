"""Receive throughput of `protocol.bus` against raw zenoh-python, measured in the same run.

A publisher process (multiprocessing spawn) publishes as fast as it can, with congestion control
BLOCK so that zenoh drops nothing, through a router embedded in this process on loopback to a
client session here, where the messages are received by

- raw: a zenoh subscriber whose callback only counts (`Bus.meter`), or
- ours: `Bus.subscribe`, drained by an asyncio task with ``Inbox.get_batch``.

A rate is messages received per second, from the publisher's first put until the receiver has
counted the last (perf_counter is CLOCK_MONOTONIC, shared by processes on Linux). Raw and ours
alternate ``rounds`` times per size and the best round of each is kept, which filters out
interference from other processes more than it flatters either side. ``pub_msg_s`` is the
publisher's own rate in our best round: messages buffered in zenoh let it run ahead of the
receiver. Run with ``python -m coopsense.cli.bench.bus``.
"""

from __future__ import annotations

import asyncio
import multiprocessing as mp
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection

from coopsense.protocol.bus import Bus, BusConfig, Router

_POLL = 0.002
_STALL = 10.0  # seconds without progress after which a round counts what it got


def _publisher(endpoint: str, commands: Connection) -> None:
    """Child process: for each (key, count, size) command, publish and report (start, end)."""

    async def serve() -> None:
        async with await Bus.open(BusConfig(mode="client", connect=[endpoint])) as bus:
            while (command := await asyncio.to_thread(commands.recv)) is not None:
                key, count, size = command
                pub = bus.publisher(key, block=True)
                await asyncio.wait_for(pub.wait_matched(), 30)
                payload = bytes(size)
                start = time.perf_counter()
                for _ in range(count):
                    pub.put(payload)
                commands.send((start, time.perf_counter()))

    asyncio.run(serve())


def _wait_until_done(progress: Callable[[], int], target: int) -> float:
    """Poll ``progress`` from a thread (the event loop stays free); the time it completed."""
    last, changed = -1, time.perf_counter()
    while True:
        # Progress is read before the stall test, so that a poller starved of CPU for a while
        # does not mistake its own absence for a stall.
        now, at = progress(), time.perf_counter()
        if now != last:
            last, changed = now, at
        if last >= target:
            return at
        # The publisher needs a while to see the subscription before the first message.
        if at - changed > (_STALL if last > 0 else 30.0):
            return changed
        time.sleep(_POLL)


@dataclass(frozen=True)
class _Round:
    rate: float
    publish_rate: float
    delivered: int
    shed: int


async def _round(
    bus: Bus, commands: Connection, key: str, messages: int, size: int, *, ours: bool
) -> _Round:
    delivered = [0]
    drainer: asyncio.Task[None] | None = None
    if ours:
        inbox = bus.subscribe(key)

        async def drain() -> None:
            while delivered[0] + inbox.shed < messages:
                delivered[0] += len(await inbox.get_batch())

        drainer = asyncio.create_task(drain())

        def progress() -> int:
            return delivered[0] + inbox.shed
    else:
        meter = bus.meter(key)

        def progress() -> int:
            return meter.count

    done = asyncio.ensure_future(asyncio.to_thread(_wait_until_done, progress, messages))
    commands.send((key, messages, size))
    start, published = await asyncio.to_thread(commands.recv)
    end = await done
    shed = 0
    if drainer is not None:
        drainer.cancel()
        inbox.close()
        shed = inbox.shed
    else:
        delivered[0] = meter.count
    return _Round(delivered[0] / (end - start), messages / (published - start), delivered[0], shed)


async def _bench(messages: int, sizes: tuple[int, ...], rounds: int) -> list[dict[str, float]]:
    rows: list[dict[str, float]] = []
    ctx = mp.get_context("spawn")
    with Router() as router:
        parent_end, child_end = ctx.Pipe()
        child = ctx.Process(target=_publisher, args=(router.endpoint, child_end), daemon=True)
        child.start()
        try:
            config = BusConfig(mode="client", connect=[router.endpoint])
            async with await Bus.open(config) as bus:
                for size in sizes:
                    raw: list[_Round] = []
                    ours: list[_Round] = []
                    for i in range(rounds):
                        for results, is_ours in ((raw, False), (ours, True)):
                            key = f"bench/{size}/{'ours' if is_ours else 'raw'}/{i}"
                            results.append(
                                await _round(bus, parent_end, key, messages, size, ours=is_ours)
                            )
                    best_raw = max(raw, key=lambda r: r.rate)
                    best_ours = max(ours, key=lambda r: r.rate)
                    rows.append(
                        {
                            "size": float(size),
                            "messages": float(messages),
                            "raw_msg_s": best_raw.rate,
                            "ours_msg_s": best_ours.rate,
                            "ratio": best_ours.rate / best_raw.rate,
                            "pub_msg_s": best_ours.publish_rate,
                            "raw_lost": float(messages - min(r.delivered for r in raw)),
                            "ours_lost": float(messages - min(r.delivered for r in ours)),
                            "ours_shed": float(max(r.shed for r in ours)),
                        }
                    )
        finally:
            parent_end.send(None)
            child.join(10)
            if child.is_alive():
                child.kill()
    return rows


def bench_bus(
    messages: int = 200_000, sizes: tuple[int, ...] = (64, 10_240), rounds: int = 2
) -> list[dict[str, float]]:
    """One row per payload size: raw and our receive rates (msg/s) and their ratio."""
    return asyncio.run(_bench(messages, sizes, rounds))


def main() -> None:
    rows = bench_bus()
    header = ("size B", "raw msg/s", "ours msg/s", "ours/raw", "pub msg/s", "lost r/o", "shed")
    print(" ".join(f"{h:>11}" for h in header))
    for row in rows:
        lost = f"{row['raw_lost']:.0f}/{row['ours_lost']:.0f}"
        print(
            f"{row['size']:>11.0f} {row['raw_msg_s']:>11,.0f} {row['ours_msg_s']:>11,.0f} "
            f"{row['ratio']:>11.2f} {row['pub_msg_s']:>11,.0f} {lost:>11} {row['ours_shed']:>11.0f}"
        )


if __name__ == "__main__":
    main()
