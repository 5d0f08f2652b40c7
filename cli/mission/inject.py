"""A fault sent to a running swarm (admin/fault), and the answers of the parts that heard it.

The fault is built against the swarm's own scenario, which its world says
(`cli.mission.attach`), so that a fault naming a sensor the swarm does not have is refused
before it is sent."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any

from pydantic import ValidationError

from coopsense.cli.mission.attach import Given, settle, swarm_scenario
from coopsense.protocol.bus import Bus, BusConfig
from coopsense.protocol.checks import Context, Rejected
from coopsense.protocol.codec import decode, encode
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import Fault, FaultAck, FaultKind
from coopsense.protocol.scenario import Scenario

ANSWER_WITHIN = 3.0  # seconds the parts have to answer


_QUIET = 0.5  # once the world has answered, seconds without another answer that end the wait


async def build_and_send(
    conf: BusConfig, keys: Keys, given: Given, build: Callable[[Scenario], Fault]
) -> list[FaultAck]:
    """Learn the swarm's scenario (the `given` one if no world says it; ScenarioMismatchError
    if they differ), build the fault for it with `build` (whose errors go through), send it,
    and hear the answers (`send_and_hear`)."""
    async with await Bus.open(conf) as bus:
        scenario = settle(given, await swarm_scenario(bus, keys, ANSWER_WITHIN), keys.swarm)
        return await send_and_hear(bus, keys, build(scenario))


async def send_and_hear(bus: Bus, keys: Keys, fault: Fault) -> list[FaultAck]:
    """Send the fault; the parts' answers to it, the world's first. Waits at most
    ANSWER_WITHIN seconds, and _QUIET seconds after the last answer once the world's came."""
    heard = bus.subscribe(keys.fault_acks)
    bus.put(keys.fault, encode(fault))
    acks: dict[str, FaultAck] = {}
    deadline = last = time.monotonic() + ANSWER_WITHIN
    while True:
        end = min(deadline, last) if "world" in acks else deadline
        try:
            async with asyncio.timeout(max(0.0, end - time.monotonic())):
                items = await heard.get_batch()
        except TimeoutError:
            break
        for item in items:
            try:
                ack = decode(item.payload, FaultAck)
            except Rejected:
                continue  # not an answer we can read: not counted as one
            if ack.ident == fault.ident:
                acks[ack.part] = ack
                last = time.monotonic() + _QUIET
    order = {"world": 0, "radio": 1}
    return sorted(acks.values(), key=lambda a: (order.get(a.part, 2), a.part))


def build_fault(kind: FaultKind, n: int, **given: Any) -> Fault:
    """The Fault, checked against a swarm of n sensors; raises ValueError with the reason."""
    try:
        fault = Fault(kind=kind, **{k: v for k, v in given.items() if v is not None})
        fault.check(Context(n, 1, 2))
    except ValidationError as err:
        lines = "; ".join(e["msg"].removeprefix("Value error, ") for e in err.errors())
        raise ValueError(lines) from None
    except Rejected as err:
        raise ValueError(str(err)) from None
    return fault
