"""A sweep's plan: the scenario values and the seeds to run, every point checked before any runs.

A sweep is the product of its axes, each a scenario field and the values it takes (`--set
FIELD=V1,V2,...`, or a sweep file's `[set]`), times its seeds. `plan_missions` builds every
point's scenario through the Scenario model, so an unknown field, a bad value or a value out
of range is one line naming what the user typed (`SweepError`) before a mission runs.

Sans-IO: plain values in, missions out. A mission is a plain picklable value (its scenario
validated), so it runs the same in this process, a worker process or on a cluster.
"""

from __future__ import annotations

import difflib
import itertools
import json
import re
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel

from coopsense.protocol.scenario import FILTERS, ConsensusSpec, Scenario, parse_scenario

# a value as JSON has it: what a scenario field takes
JsonValue = Any

# `radio.loss=P` is the loss probability: it sets radio.loss.p, and the model to bernoulli if
# the scenario loses nothing (as `coopsense run --loss P` does)
LOSS_ALIAS = "radio.loss"

# fields a sweep sets by options of its own, not by --set
RESERVED = {
    "seed": "the seeds are --seeds N, from --seed (the first)",
    "consensus.maps": "the filters that run are --maps",
    "consensus.user_filters": "filters of your own are --filter",
}

MAX_SEED = 2**63 - 1  # Scenario.seed's bound


class SweepError(ValueError):
    """A sweep that cannot run: the message is one line naming what the user typed (the
    command prints it after `coopsense: `)."""


@dataclass(frozen=True)
class Axis:
    """One swept field: its dotted name as typed, its values, and how the user gave it (for
    messages: `--set radio.loss=0,0.1` or `sweep file s.toml: set.radio.loss`)."""

    field: str
    values: tuple[JsonValue, ...]
    origin: str


@dataclass(frozen=True)
class Plan:
    """Everything a sweep runs: the base scenario, its axes, its seeds, the built-in filters
    that run (the scenario's user filters always run too) and whether the radio loses frames
    as the emulator's does (`coopsense.simulate`: yes; `coopsense reproduce`: no)."""

    scenario: Scenario
    axes: tuple[Axis, ...] = ()
    seeds: tuple[int, ...] = (0,)
    filters: tuple[str, ...] = FILTERS
    with_loss: bool = True

    def as_json(self) -> dict[str, Any]:
        """The plan as plain JSON (what `--resume` reads back and compares)."""
        return {
            "scenario": self.scenario.model_dump(mode="json"),
            "axes": [
                {"field": a.field, "values": list(a.values), "origin": a.origin} for a in self.axes
            ],
            "seeds": list(self.seeds),
            "filters": list(self.filters),
            "with_loss": self.with_loss,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Plan:
        """The plan `as_json` wrote (its scenario validated again)."""
        return cls(
            scenario=parse_scenario(data["scenario"], source="the sweep's scenario"),
            axes=tuple(Axis(a["field"], tuple(a["values"]), a["origin"]) for a in data["axes"]),
            seeds=tuple(int(s) for s in data["seeds"]),
            filters=tuple(data["filters"]),
            with_loss=bool(data["with_loss"]),
        )

    @property
    def fields(self) -> tuple[str, ...]:
        """The swept fields, as typed: the parameter columns of the tables."""
        return tuple(a.field for a in self.axes)


@dataclass(frozen=True)
class Mission:
    """One mission of a sweep: its index in the plan, its grid point (index and the value of
    each swept field, as the validated scenario has it), its seed and its scenario."""

    index: int
    point: int
    params: tuple[tuple[str, JsonValue], ...]
    seed: int
    scenario: Scenario
    filters: tuple[str, ...]
    with_loss: bool


def label(mission: Mission) -> str:
    """`mission 7 (radio.loss=0.3, seed 4)`: a mission as a message names it."""
    where = [f"{f}={shown(v)}" for f, v in mission.params]
    return f"mission {mission.index} ({', '.join([*where, f'seed {mission.seed}'])})"


def shown(value: JsonValue) -> str:
    """A value as the user would type it: strings bare, the rest as JSON."""
    return value if isinstance(value, str) else json.dumps(value)


# --------------------------------------------------------------------------- reading axes


def parse_set(text: str) -> Axis:
    """`FIELD=V1,V2,...` -> an Axis. Values are JSON where they parse as a list of JSON values
    (`0,0.1,0.3`; `[-6,-6],[-5,-5]`; `true,false`), else plain strings split at commas
    (`bernoulli,distance`)."""
    origin = f"--set {text}"
    field, equals, values = text.partition("=")
    field = field.strip()
    if not equals or not field or not values.strip():
        raise SweepError(f"{origin}: write FIELD=VALUE,VALUE,... (e.g. radio.loss=0,0.1,0.3)")
    try:
        parsed = json.loads(f"[{values}]")
    except json.JSONDecodeError:
        parsed = [v.strip() for v in values.split(",")]
    if any(v == "" for v in parsed):
        raise SweepError(f"{origin}: an empty value")
    return checked_axis(Axis(field, tuple(parsed), origin))


def axes_from_table(table: dict[str, Any], origin: str) -> list[Axis]:
    """A sweep file's `[set]` table (dotted keys, or nested tables, as TOML has them) -> axes;
    each value is the list of values to sweep (a single value is a one-value axis)."""
    axes: list[Axis] = []

    def walk(node: dict[str, Any], prefix: str) -> None:
        for key, value in node.items():
            field = f"{prefix}{key}"
            # a nested table names a deeper field, unless the field itself is a sub-model
            if isinstance(value, dict) and field_problem(field) is None and _is_model(field):
                walk(value, f"{field}.")
                continue
            values = tuple(value) if isinstance(value, list) else (value,)
            axes.append(checked_axis(Axis(field, values, f"{origin}.{field}")))

    walk(table, "")
    return axes


def checked_axis(axis: Axis) -> Axis:
    """`axis` if its field exists, may be swept and names no value twice."""
    reserved = RESERVED.get(axis.field)
    if reserved is not None:
        raise SweepError(f"{axis.origin}: {reserved}")
    problem = field_problem(axis.field)
    if problem is not None:
        raise SweepError(f"{axis.origin}: {problem}")
    if not axis.values:
        raise SweepError(f"{axis.origin}: give at least one value")
    seen: set[str] = set()
    for value in axis.values:
        key = json.dumps(value, sort_keys=True)
        if key in seen:
            raise SweepError(f"{axis.origin}: {shown(value)} is given twice")
        seen.add(key)
    return axis


def distinct_axes(axes: list[Axis]) -> tuple[Axis, ...]:
    """`axes`, if no field is swept twice (by a sweep file and a --set, say)."""
    fields: dict[str, str] = {}
    for axis in axes:
        if axis.field in fields:
            raise SweepError(f"{axis.origin}: {axis.field} is swept already ({fields[axis.field]})")
        fields[axis.field] = axis.origin
    return tuple(axes)


def field_problem(dotted: str) -> str | None:
    """None if `dotted` names a field of the Scenario model, else what is wrong (with the
    nearest name, for a typo)."""
    if dotted == LOSS_ALIAS:
        return None
    model: type[BaseModel] | None = Scenario
    walked: list[str] = []
    for part in dotted.split("."):
        if model is None:
            return f"{'.'.join(walked)} is a value, it has no field {part}"
        fields = model.model_fields
        if part not in fields:
            where = ".".join(walked) or "the scenario"
            close = difflib.get_close_matches(part, list(fields), n=1)
            hint = f" (did you mean {'.'.join([*walked, close[0]])}?)" if close else ""
            return f"{where} has no field {part}{hint}"
        walked.append(part)
        annotation = fields[part].annotation
        model = (
            annotation
            if isinstance(annotation, type) and issubclass(annotation, BaseModel)
            else None
        )
    return None


def _is_model(dotted: str) -> bool:
    """Whether `dotted` (a field) is a sub-model of the scenario, such as `radio.loss`."""
    model: Any = Scenario
    for part in dotted.split("."):
        model = model.model_fields[part].annotation
    return isinstance(model, type) and issubclass(model, BaseModel)


def parse_filters(text: str, origin: str = "--maps") -> tuple[str, ...]:
    """`--maps`: the built-in filters that run (stream, ratio, design1, design2, a list, all)."""
    try:
        return ConsensusSpec.model_validate({"maps": text}).maps
    except ValueError:
        raise SweepError(
            f"{origin} {text}: name stream, ratio, design1, design2, a comma-separated list "
            "of them, or all"
        ) from None


def seed_range(first: int, count: int, origin: str = "--seeds") -> tuple[int, ...]:
    """The seeds first, first + 1, ..., first + count - 1, each a valid scenario seed."""
    if count < 1:
        raise SweepError(f"{origin} {count}: run at least one seed")
    if first + count - 1 > MAX_SEED:
        raise SweepError(f"{origin} {count}: from seed {first} they pass the largest, {MAX_SEED}")
    return tuple(range(first, first + count))


# --------------------------------------------------------------------------- the missions


def plan_missions(plan: Plan) -> list[Mission]:
    """Every mission of `plan`: its points in the order of the product of its axes (the last
    axis fastest), each point's seeds in order. Raises SweepError naming the --set (or
    sweep-file entry) whose value the Scenario model refuses."""
    base = plan.scenario.model_dump(mode="json")
    missions: list[Mission] = []
    seen: dict[tuple[str, ...], int] = {}
    for point, values in enumerate(itertools.product(*(a.values for a in plan.axes))):
        scenario = _point_scenario(base, plan.axes, values)
        params = tuple(
            (a.field, _read_back(scenario, a.field, v))
            for a, v in zip(plan.axes, values, strict=True)
        )
        key = tuple(json.dumps(v, sort_keys=True) for _, v in params)
        if key in seen:
            said = ", ".join(f"{a.origin}" for a in plan.axes)
            raise SweepError(f"{said}: two values give the same scenario ({_said(params)})")
        seen[key] = point
        missions += [
            Mission(
                index=len(missions) + k,
                point=point,
                params=params,
                seed=seed,
                scenario=scenario.model_copy(update={"seed": seed}),
                filters=plan.filters,
                with_loss=plan.with_loss,
            )
            for k, seed in enumerate(plan.seeds)
        ]
    return missions


def _point_scenario(
    base: dict[str, Any], axes: tuple[Axis, ...], values: tuple[Any, ...]
) -> Scenario:
    data = json.loads(json.dumps(base))  # a deep copy of plain JSON
    for axis, value in zip(axes, values, strict=True):
        _assign(data, axis.field, value)
    try:
        return parse_scenario(data, source="the sweep's point")
    except ValueError as err:
        problems: list[tuple[str, str]] = getattr(err, "problems", [])
        for where, why in problems:
            for axis, value in zip(axes, values, strict=True):
                target = "radio.loss" if axis.field == LOSS_ALIAS else axis.field
                if (
                    where == target
                    or where.startswith(target + ".")
                    or target.startswith(where + ".")
                ):
                    raise SweepError(f"{axis.origin}: {shown(value)}: {why}") from None
        # a rule of the whole scenario (bound 24, say): the --sets its message names, else all
        why = "; ".join(m if w == "(scenario)" else f"{w}: {m}" for w, m in problems) or str(err)
        named = [(a, v) for a, v in zip(axes, values, strict=True) if _names(why, a.field)]
        together = " with ".join(_one(a, v) for a, v in named or zip(axes, values, strict=True))
        raise SweepError(f"{together}: {why}") from None


def _assign(data: dict[str, Any], dotted: str, value: JsonValue) -> None:
    """Set the field `dotted` of a scenario's JSON to `value` (`radio.loss` as LOSS_ALIAS)."""
    if dotted == LOSS_ALIAS and not isinstance(value, dict):
        loss = data["radio"]["loss"]
        if loss["model"] == "none":
            loss["model"] = "bernoulli"
        loss["p"] = value
        return
    *parents, leaf = dotted.split(".")
    node = data
    for part in parents:
        node = node[part]
    node[leaf] = value


def _read_back(scenario: Scenario, dotted: str, given: JsonValue) -> JsonValue:
    """The value of `dotted` in the validated scenario (LOSS_ALIAS given a number: the loss
    probability)."""
    node: Any = scenario.model_dump(mode="json")
    alias = dotted == LOSS_ALIAS and not isinstance(given, dict)
    for part in ("radio.loss.p" if alias else dotted).split("."):
        node = node[part]
    return node


def _names(message: str, dotted: str) -> bool:
    """Whether `message` names the field `dotted` (in full, or by its last part)."""
    leaf = dotted.rpartition(".")[2]
    return dotted in message or re.search(rf"\b{re.escape(leaf)}\b", message) is not None


def _one(axis: Axis, value: JsonValue) -> str:
    """One value of an axis, as the user gave it."""
    if axis.origin.startswith("--set "):
        return f"--set {axis.field}={shown(value)}"
    return f"{axis.origin} = {shown(value)}"


def _said(params: tuple[tuple[str, JsonValue], ...]) -> str:
    return ", ".join(f"{f}={shown(v)}" for f, v in params)
