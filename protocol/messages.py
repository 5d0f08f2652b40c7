"""The control plane's messages: pydantic models, each with a kind and a schema version.

These are the messages sent once a tick or less (world state, readings for the fusion centre,
faults, stop) and the answers to queries (maps, history, radio counts); the hot path's
messages (ticks, controls, frames, bundles) are `protocol.frames`, without pydantic. Array
fields are numpy arrays, declared with `Arr(dtype, ndim)`; they travel as raw little-endian
bytes in the binary form and as nested lists of exact numbers in the JSON form
(`protocol.codec`). Every message is validated where it is built and
where it is decoded: array dtypes and ranks, finite floats, and consistent lengths.
`check(ctx)` adds what only the swarm knows: sensor ids below n, cell indices below C, the
motion's dimension.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Any, ClassVar, Literal, Self, get_args, get_origin, get_type_hints

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from coopsense.protocol.checks import Context, Rejected, all_finite, ids_in


@dataclass(frozen=True)
class Arr:
    """Marks an array field: its little-endian dtype and its rank."""

    dtype: str
    ndim: int
    np_dtype: np.dtype[Any] = field(init=False, repr=False, compare=False)
    floating: bool = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "np_dtype", np.dtype(self.dtype))
        object.__setattr__(self, "floating", self.np_dtype.kind == "f")


F64 = Annotated[NDArray[np.float64], Arr("<f8", 1)]
F64x2 = Annotated[NDArray[np.float64], Arr("<f8", 2)]
I32 = Annotated[NDArray[np.int32], Arr("<i4", 1)]
I64 = Annotated[NDArray[np.int64], Arr("<i8", 1)]
U8x2 = Annotated[NDArray[np.uint8], Arr("<u1", 2)]

NonNegInt = Annotated[int, Field(ge=0, lt=2**62)]


class Message(BaseModel):
    """Base of every message. Subclasses set KIND (unique) and VERSION (their schema)."""

    model_config = ConfigDict(
        frozen=True, extra="forbid", arbitrary_types_allowed=True, allow_inf_nan=False
    )
    KIND: ClassVar[int] = 0
    VERSION: ClassVar[int] = 1
    ARRAYS: ClassVar[dict[str, Arr]] = {}

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs: Any) -> None:
        hints = get_type_hints(cls, include_extras=True)
        arrays: dict[str, Arr] = {}
        for name in cls.model_fields:
            hint = hints.get(name)
            if get_origin(hint) is Annotated:
                marks = [a for a in get_args(hint)[1:] if isinstance(a, Arr)]
                if marks:
                    arrays[name] = marks[0]
        cls.ARRAYS = arrays

    @model_validator(mode="after")
    def _arrays_well_formed(self) -> Self:
        values = self.__dict__
        for name, spec in self.ARRAYS.items():
            value = values[name]
            if not isinstance(value, np.ndarray):
                raise ValueError(f"{name} must be a numpy array")
            if value.ndim != spec.ndim or value.dtype != spec.np_dtype:
                raise ValueError(f"{name} must be {spec.dtype} of rank {spec.ndim}")
            if spec.floating and not all_finite(value):
                raise ValueError(f"{name} holds a NaN or an infinity")
        self._invariants()
        return self

    def _invariants(self) -> None:
        """Raise ValueError if the fields do not fit together; runs after the array checks."""

    def check(self, ctx: Context) -> None:
        """Raise Rejected('out-of-range') if an id or index is outside the swarm."""

    @staticmethod
    def _ids_in(name: str, ids: NDArray[Any] | int, bound: int) -> None:
        ids_in(name, ids, bound)


def f64(values: Any) -> NDArray[np.float64]:
    return np.ascontiguousarray(values, dtype="<f8")


def i32(values: Any) -> NDArray[np.int32]:
    return np.ascontiguousarray(values, dtype="<i4")


def i64(values: Any) -> NDArray[np.int64]:
    return np.ascontiguousarray(values, dtype="<i8")


def _same_length(*arrays: NDArray[Any]) -> None:
    if len({len(a) for a in arrays}) > 1:
        raise ValueError("arrays of one message must have equal lengths")


class WorldState(Message):
    """World -> radio and watchers: positions of the live sensors at the start of a tick."""

    KIND = 6
    tick: NonNegInt
    ids: I32
    q: F64x2
    final: bool = False

    def check(self, ctx: Context) -> None:
        self._ids_in("ids", self.ids, ctx.n_sensors)
        if len(self.ids) != len(self.q) or self.q.shape[1:] != (ctx.dims,):
            raise Rejected("out-of-range", "positions do not match ids and dims")


class ReadingsMsg(Message):
    """World -> fusion centre: every reading of one tick (not through the radio)."""

    KIND = 7
    tick: NonNegInt
    sensors: I32
    cells: I32
    values: F64
    variances: F64

    def _invariants(self) -> None:
        _same_length(self.sensors, self.cells, self.values, self.variances)
        if (self.variances <= 0).any():
            raise ValueError("variances must be positive")

    def check(self, ctx: Context) -> None:
        self._ids_in("sensors", self.sensors, ctx.n_sensors)
        self._ids_in("cells", self.cells, ctx.n_cells)


class MapReply(Message):
    """A sensor's (or the fusion centre's) maps: one row per variant; NaN-free (see `known`)."""

    KIND = 8
    source: str
    tick: NonNegInt
    variants: list[str]
    estimate: F64x2
    confidence: F64x2
    known: F64x2
    counts: dict[str, int] = Field(default_factory=dict)
    # a sensor's share of the streaming filter's books, and its links' ends
    # (agents.streaming.RunningSumSensor.books and .link_books)
    books: dict[str, float] = Field(default_factory=dict)
    links: dict[str, list[list[float]]] = Field(default_factory=dict)

    def _invariants(self) -> None:
        shape = (len(self.variants), self.estimate.shape[1] if self.estimate.ndim == 2 else 0)
        if not (self.estimate.shape == self.confidence.shape == self.known.shape == shape):
            raise ValueError("estimate, confidence and known must be (variants, cells)")


class Stop(Message):
    """End the mission: everyone who hears it finishes what it is doing and exits."""

    KIND = 9
    reason: Annotated[str, Field(max_length=200)] = "stop"


FaultKind = Literal["kill", "restart", "pause", "loss", "latency", "partition", "heal"]


class Fault(Message):
    """Anyone -> the swarm, on admin/fault: a fault to inject now.

    kill / restart / pause name `sensors` (pause for `seconds`) and are applied by the process
    that runs them; loss (`loss`, a LossSpec as a dict), latency (`latency_ms` +- `jitter_ms`),
    partition (`groups`: sensors in different groups hear nothing of each other; a sensor in
    no group hears no one) and heal (no partition) by the radio; the world takes a killed
    sensor out of the mission and a restarted one back in. `at_tick` applies it from that
    tick on (so a lockstep run with faults is still reproducible), or at once if it is None or
    past (`protocol.fault_schedule` holds that rule for every part). The world logs every
    fault, with the tick and wall time it took effect, in the mission's history.
    """

    KIND = 12
    kind: FaultKind
    sensors: list[Annotated[int, Field(ge=0, lt=2**31)]] = Field(default_factory=list)
    seconds: Annotated[float, Field(ge=0, le=3600, allow_inf_nan=False)] = 0.0
    loss: dict[str, Any] | None = None
    latency_ms: Annotated[float, Field(ge=0, le=60_000, allow_inf_nan=False)] = 0.0
    jitter_ms: Annotated[float, Field(ge=0, le=60_000, allow_inf_nan=False)] = 0.0
    groups: list[list[Annotated[int, Field(ge=0, lt=2**31)]]] = Field(default_factory=list)
    at_tick: NonNegInt | None = None
    note: Annotated[str, Field(max_length=200)] = ""
    # the sender's name for it, which the parts' acknowledgements (FaultAck) carry back
    ident: Annotated[str, Field(max_length=64, pattern=r"^[A-Za-z0-9_-]*$")] = ""

    def _invariants(self) -> None:
        if self.kind in ("kill", "restart", "pause") and not self.sensors:
            raise ValueError(f"a {self.kind} fault names at least one sensor")
        if self.kind == "pause" and self.seconds <= 0:
            raise ValueError("a pause lasts more than 0 seconds")
        if self.kind == "loss":
            if self.loss is None:
                raise ValueError("a loss fault gives the loss model")
            from coopsense.protocol.scenario import LossSpec  # noqa: PLC0415 - scenario imports no message

            LossSpec.model_validate(self.loss)
        if self.kind == "partition" and len(self.groups) < 2:
            raise ValueError("a partition has at least two groups")
        members = [i for g in self.groups for i in g]
        if len(members) != len(set(members)):
            raise ValueError("a sensor is in one group at most")

    def check(self, ctx: Context) -> None:
        for i in [*self.sensors, *(i for g in self.groups for i in g)]:
            self._ids_in("sensor", i, ctx.n_sensors)


class FaultAck(Message):
    """A part of the swarm -> whoever sent a Fault, on admin/fault/ack/<part>: that it took
    the fault (`detail` says what it does with it, and from which tick) or refused it
    (`detail` says why). The world answers every fault; the radio those of the network
    (loss, latency, partition, heal); a sensor batch those that name its sensors."""

    KIND = 14
    ident: Annotated[str, Field(max_length=64)]
    part: Annotated[str, Field(min_length=1, max_length=80)]
    taken: bool
    detail: Annotated[str, Field(max_length=300)]

    @classmethod
    def of(cls, fault: Fault, part: str, detail: str, *, taken: bool = True) -> FaultAck:
        return cls(ident=fault.ident, part=part, taken=taken, detail=detail)


class HistoryReply(Message):
    """World -> whoever asks: the mission so far. trajectory is (ticks + 1, n * dims);
    `alive` (ticks, n) is 1 where a sensor was in the mission during a tick, 0 where it was
    out (killed or gone, crash-stopped where it was); `faults` the faults it heard, each with
    the tick and wall time (s from the start) it came at. Version 2 added `alive`."""

    KIND = 10
    VERSION = 2
    ticks: NonNegInt
    n: NonNegInt
    dims: Annotated[int, Field(ge=2, le=3)]
    trajectory: F64x2
    leader: F64x2
    late: I64
    alive: U8x2
    wall_seconds: Annotated[float, Field(ge=0, allow_inf_nan=False)]
    faults: list[dict[str, Any]] = Field(default_factory=list)
    published_bytes: NonNegInt = 0  # payload bytes the world published in the mission

    def _invariants(self) -> None:
        if self.trajectory.shape != (self.ticks + 1, self.n * self.dims):
            raise ValueError("trajectory must be (ticks + 1, n * dims)")
        if self.leader.shape != (self.ticks, self.dims) or len(self.late) != self.n:
            raise ValueError("leader must be (ticks, dims) and late one per sensor")
        if self.alive.shape != (self.ticks, self.n) or bool((self.alive > 1).any()):
            raise ValueError("alive must be (ticks, n) of 0 and 1")


class RadioStats(Message):
    """Radio -> whoever asks: frames per sensor (sent by it, and their bytes; delivered to it,
    dropped on the way to it by loss or a partition, and lost to its channel), what was
    rejected, by reason, and the payload bytes the radio published (its bundles). Version 2
    added `sent_bytes` and `channel`."""

    KIND = 11
    VERSION = 2
    sent: I64
    sent_bytes: I64
    delivered: I64
    dropped: I64
    channel: I64
    rejected: dict[str, int]
    published_bytes: NonNegInt = 0

    def _invariants(self) -> None:
        _same_length(self.sent, self.sent_bytes, self.delivered, self.dropped, self.channel)


class HostStats(Message):
    """A host -> whoever asks: what it refused, by reason, and what it published (payload
    bytes, messages); its sensors' own counts are in their map replies.

    `crashed` has one entry per sensor this process killed (a `kill` fault: crash-stop), the
    streaming filter's books it held at that moment, which went with it: {"sensor": id,
    "incarnation": n, "tick": its last completed tick, "books": `RunningSumSensor.books()`,
    "links": `.link_books()`} (empty books without the streaming filter).
    `agents.streaming.swarm_mass_error` counts them, the mass held then as lost. A process
    that dies (SIGKILL) takes its own sensors' books, and this list, with it."""

    KIND = 13
    host: Annotated[str, Field(max_length=200)]
    rejected: dict[str, int] = Field(default_factory=dict)
    published_bytes: NonNegInt = 0
    published: NonNegInt = 0
    crashed: list[dict[str, Any]] = Field(default_factory=list)


class Recorded(Message):
    """The recorder -> whoever waits for it, on record/done: the mission's recording is whole
    (its end written and the file closed) at `path`, `messages` messages in `size` bytes."""

    KIND = 15
    path: Annotated[str, Field(max_length=4096)]
    messages: NonNegInt
    size: NonNegInt


class ScenarioReply(Message):
    """The world -> whoever asks, on world/scenario: the scenario the swarm runs, as its
    fields (`Scenario.model_dump(mode="json")`: every field, defaults filled in), so that a
    command attaching to a running swarm (`watch`, `map`, `view`, `fault`) needs no
    `--scenario` of its own."""

    KIND = 16
    swarm: Annotated[str, Field(max_length=64)]
    scenario: dict[str, Any]


ALL_MESSAGES: tuple[type[Message], ...] = (
    WorldState,
    ReadingsMsg,
    MapReply,
    Stop,
    HistoryReply,
    RadioStats,
    Fault,
    FaultAck,
    HostStats,
    Recorded,
    ScenarioReply,
)
