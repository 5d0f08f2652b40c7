"""The scenario of a running swarm, learnt from the swarm itself, for the commands that attach to
one (`watch`, `map`, `view`, `fault`).

The world answers the scenario it runs on world/scenario (`messages.ScenarioReply`). A command
asks it first; what the user gave on its command line (`Given`) is then only checked against it:
a `--scenario` whose fields differ from the swarm's, or a `--seed` that is not the swarm's, is
refused naming the first field that differs (`settle`). Where no world answers (a swarm without
one, or of an older version), the given scenario stands, or the paper scenario if none was
given.
"""

from __future__ import annotations

import asyncio
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from coopsense.protocol.bus import Bus, QueryError
from coopsense.protocol.checks import Rejected
from coopsense.protocol.codec import decode
from coopsense.protocol.keys import Keys, spec_of
from coopsense.protocol.messages import ScenarioReply
from coopsense.protocol.scenario import Scenario, ScenarioError, parse_scenario

_RETRY = 0.25  # seconds between questions while waiting for a world


@dataclass(frozen=True)
class Given:
    """The scenario a command was given: `scenario` as read (the paper scenario with the
    options applied when no file was given), `said` the options as typed (e.g. "--scenario
    my.toml", "--seed 7"; empty when none was given) and `fields` the dotted fields they set
    (None: every field, as a file sets them)."""

    scenario: Scenario
    said: str = ""
    fields: tuple[str, ...] | None = ()

    @property
    def given(self) -> bool:
        return bool(self.said)


class ScenarioMismatchError(ValueError):
    """The scenario given disagrees with the swarm's; the message names the field."""


def first_difference(ours: Any, theirs: Any, where: str = "") -> str | None:
    """The dotted name of the first field in which two scenario documents differ (None if
    they are equal): a field one has and the other lacks counts as a difference."""
    if isinstance(ours, Mapping) and isinstance(theirs, Mapping):
        for name in sorted(set(ours) | set(theirs)):
            inner = f"{where}.{name}" if where else str(name)
            if name not in ours or name not in theirs:
                return inner
            found = first_difference(ours[name], theirs[name], inner)
            if found is not None:
                return found
        return None
    return None if ours == theirs else (where or "(scenario)")


def _value(doc: Mapping[str, Any], dotted: str) -> Any:
    node: Any = doc
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return "(none)"
        node = node[part]
    return node


def settle(given: Given, theirs: Scenario | None, swarm: str) -> Scenario:
    """The scenario to attach with: the swarm's (`theirs`, None if no world said it), checked
    against what was given; raises ScenarioMismatchError naming the first field that differs."""
    if theirs is None:
        return given.scenario
    if not given.given:
        return theirs
    ours_doc, theirs_doc = given.scenario.model_dump(mode="json"), theirs.model_dump(mode="json")
    if given.fields is None:
        field = first_difference(ours_doc, theirs_doc)
    else:
        differ = [f for f in given.fields if _value(ours_doc, f) != _value(theirs_doc, f)]
        field = differ[0] if differ else None
    if field is None:
        return theirs
    raise ScenarioMismatchError(
        f"{given.said}: {field} is {_value(ours_doc, field)!r} there, but swarm {swarm} runs "
        f"{field} = {_value(theirs_doc, field)!r} (leave it out: the swarm says its scenario)"
    )


async def swarm_scenario(bus: Bus, keys: Keys, timeout: float) -> Scenario | None:  # noqa: ASYNC109
    """The scenario the swarm's world says it runs, or None if no world answers well within
    `timeout` seconds."""
    try:
        replies = await bus.get(keys.world_scenario, timeout=timeout)
    except QueryError as err:
        replies = err.replies
    for item in replies:
        try:
            reply = decode(item.payload, ScenarioReply)
            if reply.swarm == keys.swarm:
                return parse_scenario(reply.scenario, source=f"swarm {keys.swarm}'s scenario")
        except (Rejected, ScenarioError):
            continue  # not an answer, or a world of another version: not ours to read
    return None


async def wait_for_scenario(bus: Bus, keys: Keys, stop: asyncio.Event) -> Scenario | None:
    """The swarm's scenario once its world answers (asking every _RETRY s); None once `stop`
    is set first."""
    while not stop.is_set():
        found = await swarm_scenario(bus, keys, _RETRY * 4)
        if found is not None:
            return found
        try:
            await asyncio.wait_for(stop.wait(), _RETRY)
        except TimeoutError:
            continue
    return None


def has_sensors(scenario: Scenario) -> str:
    """The sensors a swarm of `scenario` has, for a message: "sensors 0-7"."""
    return f"sensors {spec_of(range(scenario.sensors.count))}"
