"""`coopsense world`: what the mission is doing, said on stderr as it goes.

A world started by hand (two machines, a router per site) may have no `--out` and no `run`
around it: these lines are how its user learns that the mission began, how far it is and that
it is over. A part beside the world in its process, reading the world's own state (no message
of its own): a line when the first tick begins, one at every tenth of the mission, and one at
its end, with how long it took and how many sensors were in it then.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Sequence

from coopsense.broker_sim.world import WorldActor
from coopsense.protocol.lifecycle import Part

POLL = 0.25  # seconds between looks at the world's tick

Say = Callable[[str], None]


class MissionNotices:
    """The lines `world` says of its mission (see the module docstring), through `say`."""

    def __init__(self, world: WorldActor, swarm: str, say: Say) -> None:
        self.world, self.swarm, self.say = world, swarm, say
        self.stopped = asyncio.Event()

    async def run(self) -> None:
        saying = asyncio.create_task(self._say_all())
        await self.stopped.wait()
        saying.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await saying

    async def _say_all(self) -> None:
        world, model = self.world, self.world.model
        total = model.total_ticks
        tenth = max(1, total // 10)
        await world.under_way.wait()
        self.say(f"the mission is under way ({model.n} sensors, {total} ticks)")
        said = 0
        while not world.done.is_set():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(world.done.wait(), POLL)
            if model.tick // tenth > said // tenth and model.tick < total:
                said = model.tick
                self.say(f"tick {said} of {total}")
        self.say(
            f"the mission is over after {model.tick} ticks ({world.wall_seconds:.1f} s), "
            f"{len(model.live_ids)} of {model.n} sensors in it at the end; the parts answer "
            "for their maps until stopped (Ctrl-C)"
        )

    def stop(self) -> None:
        self.stopped.set()


def notices_beside(swarm: str, say: Say) -> Callable[[object, Sequence[Part]], Part]:
    """What `world` puts beside its parts: the notices of its world (nothing without one)."""

    def make(_bus: object, parts: Sequence[Part]) -> Part:
        world = next(p for p in parts if isinstance(p, WorldActor))
        return MissionNotices(world, swarm, lambda line: say(f"swarm {swarm}: {line}"))

    return make
