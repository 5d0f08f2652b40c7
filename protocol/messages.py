"""The messages of the wire contract: pydantic models, each with a kind and a schema version.

Array fields are numpy arrays, declared with `Arr(dtype, ndim)`; they travel as raw
little-endian bytes (see `protocol.codec`), never as JSON. Every message is validated where it is
built and where it is decoded: array dtypes and ranks, finite floats, and consistent lengths.
`check(ctx)` adds what only the swarm knows: sensor ids below n, cell indices below C, the
motion's dimension.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Any, ClassVar, Literal, Self, get_args, get_origin, get_type_hints

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator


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
U8 = Annotated[NDArray[np.uint8], Arr("|u1", 1)]

NonNegInt = Annotated[int, Field(ge=0, lt=2**62)]


class Rejected(ValueError):  # noqa: N818 - a verdict on a message, not a program error
    """A message that is dropped; `reason` is the counter it is counted under."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(frozen=True)
class Context:
    """What a receiver knows about the swarm, to check a message's ranges against."""

    n_sensors: int
    n_cells: int
    dims: int


class Message(BaseModel):
    """Base of every message. Subclasses set KIND (unique) and VERSION (their schema)."""

    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=True)
    KIND: ClassVar[int] = 0
    VERSION: ClassVar[int] = 1
    ARRAYS: ClassVar[dict[str, Arr]] = {}
    # True for frames broadcast to many receivers: `codec.decode` may then hand every
    # receiver in a process the one message it validated from the same bytes.
    SHARED: ClassVar[bool] = False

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
            if spec.floating and not _all_finite(value):
                raise ValueError(f"{name} holds a NaN or an infinity")
        self._invariants()
        return self

    def _invariants(self) -> None:
        """Raise ValueError if the fields do not fit together; runs after the array checks."""

    def check(self, ctx: Context) -> None:
        """Raise Rejected('out-of-range') if an id or index is outside the swarm."""

    @staticmethod
    def _ids_in(name: str, ids: NDArray[Any] | int, bound: int) -> None:
        if type(ids) is int:
            if ids < 0 or ids >= bound:
                raise Rejected("out-of-range", f"{name} outside [0, {bound})")
            return
        arr = np.asarray(ids)
        if not arr.size:
            return
        unsigned = _UNSIGNED.get(arr.dtype)
        if unsigned is not None and 0 <= bound <= 2 ** (8 * arr.dtype.itemsize - 1):
            # seen as unsigned, a negative id is at least 2**(bits-1), so one max says both
            bad = bool(np.maximum.reduce(arr.view(unsigned), axis=None) >= bound)
        else:
            bad = bool(arr.min() < 0 or arr.max() >= bound)
        if bad:
            raise Rejected("out-of-range", f"{name} outside [0, {bound})")


_UNSIGNED: dict[np.dtype[Any], np.dtype[Any]] = {
    np.dtype(np.int32): np.dtype(np.uint32),
    np.dtype(np.int64): np.dtype(np.uint64),
}


def _all_finite(a: NDArray[Any]) -> bool:
    """No NaN or infinity in a float array (flat, `all` takes its quicker path)."""
    return bool(np.isfinite(a.ravel()).all())


def f64(values: Any) -> NDArray[np.float64]:
    return np.ascontiguousarray(values, dtype="<f8")


def i32(values: Any) -> NDArray[np.int32]:
    return np.ascontiguousarray(values, dtype="<i4")


def i64(values: Any) -> NDArray[np.int64]:
    return np.ascontiguousarray(values, dtype="<i8")


def _rows(width: int) -> NDArray[np.float64]:
    return np.zeros((0, width), dtype="<f8")


def _same_length(*arrays: NDArray[Any]) -> None:
    if len({len(a) for a in arrays}) > 1:
        raise ValueError("arrays of one message must have equal lengths")


def _increasing(name: str, cells: NDArray[Any]) -> None:
    # the smallest step, as np.diff computes steps (in the array's dtype)
    if len(cells) > 1 and np.minimum.reduce(cells[1:] - cells[:-1]) <= 0:
        raise ValueError(f"{name} must be strictly increasing")


class _FromSensor(Message):
    sender: NonNegInt
    incarnation: NonNegInt = 0

    def check(self, ctx: Context) -> None:
        self._ids_in("sender", self.sender, ctx.n_sensors)


class TickMsg(Message):
    """World -> sensor i: its true state at the start of tick t and its readings (eqs 3-5)."""

    KIND = 1
    sensor: NonNegInt
    tick: NonNegInt
    q: F64
    p: F64
    cells: I32
    values: F64
    variances: F64

    def _invariants(self) -> None:
        _same_length(self.cells, self.values, self.variances)
        _same_length(self.q, self.p)
        _increasing("cells", self.cells)
        if (self.variances <= 0).any():
            raise ValueError("variances must be positive")

    def check(self, ctx: Context) -> None:
        self._ids_in("sensor", self.sensor, ctx.n_sensors)
        self._ids_in("cells", self.cells, ctx.n_cells)
        if len(self.q) != ctx.dims:
            raise Rejected("out-of-range", f"q has {len(self.q)} dims, swarm has {ctx.dims}")


class ControlMsg(_FromSensor):
    """Sensor i -> world: the control u_i (eq 40) for tick t, held until the next one."""

    KIND = 2
    tick: NonNegInt
    u: F64

    def check(self, ctx: Context) -> None:
        super().check(ctx)
        if len(self.u) != ctx.dims:
            raise Rejected("out-of-range", f"u has {len(self.u)} dims, swarm has {ctx.dims}")


class Beacon(_FromSensor):
    """Round 0 of a tick: who I am, where I am, what I observe and how well (eq 5)."""

    KIND = 3
    SHARED = True
    tick: NonNegInt
    q: F64
    p: F64
    cells: I32
    variances: F64

    def _invariants(self) -> None:
        _same_length(self.cells, self.variances)
        _same_length(self.q, self.p)
        _increasing("cells", self.cells)
        if (self.variances <= 0).any():
            raise ValueError("variances must be positive")

    def check(self, ctx: Context) -> None:
        super().check(ctx)
        self._ids_in("cells", self.cells, ctx.n_cells)
        if len(self.q) != ctx.dims:
            raise Rejected("out-of-range", f"q has {len(self.q)} dims, swarm has {ctx.dims}")


class RoundFrame(_FromSensor):
    """Round l >= 1 of a tick: my consensus state after l - 1 iterations.

    `degree` is |N_j| (beacons I heard); `paper_*` are my observed cells with their per-cell
    degree |N_j^k| and the state (x1, y1, x2, y2) of the paper's filters; `ratio_*` are the
    cells where I hold ratio-filter mass, with (a, b).

    `stream_*` is the streaming filter (agents.streaming.StreamFrame): my running sum sigma
    on `stream_cells` (every cell where it is not zero), the receivers it is meant for with
    each link's epoch, the baselines of links not yet acknowledged (one block of
    len(stream_cells) rows per entry of `stream_baseline_of`, on the same cells), and my
    acknowledgements of the links into me; then the close handshake: per sender, the newest
    sequence number I took from it; the final rho of my dead in-links (one block of
    `stream_closed_sizes[k]` cells each, in `stream_closed_cells` / `stream_closed_rho`); and
    the dead out-links I took back.
    """

    KIND = 4
    VERSION = 2
    SHARED = True
    tick: NonNegInt
    round: Annotated[int, Field(ge=1, le=1000)]
    degree: NonNegInt
    paper_cells: I32
    paper_degree: F64
    paper_state: F64x2
    ratio_cells: I32
    ratio_state: F64x2
    # empty by default: a frame of a sensor that has nothing to stream yet
    stream_cells: I32 = Field(default_factory=lambda: i32([]))
    stream_sigma: F64x2 = Field(default_factory=lambda: _rows(2))
    stream_receivers: I32 = Field(default_factory=lambda: i32([]))
    stream_epochs: I64 = Field(default_factory=lambda: i64([]))
    stream_baseline_of: I32 = Field(default_factory=lambda: i32([]))
    stream_baselines: F64x2 = Field(default_factory=lambda: _rows(2))
    stream_acks_to: I32 = Field(default_factory=lambda: i32([]))
    stream_acks_epoch: I64 = Field(default_factory=lambda: i64([]))
    stream_seen_from: I32 = Field(default_factory=lambda: i32([]))
    stream_seen_seq: I64 = Field(default_factory=lambda: i64([]))
    stream_closed_to: I32 = Field(default_factory=lambda: i32([]))
    stream_closed_epoch: I64 = Field(default_factory=lambda: i64([]))
    stream_closed_sizes: I32 = Field(default_factory=lambda: i32([]))
    stream_closed_cells: I32 = Field(default_factory=lambda: i32([]))
    stream_closed_rho: F64x2 = Field(default_factory=lambda: _rows(2))
    stream_reclaimed_to: I32 = Field(default_factory=lambda: i32([]))
    stream_reclaimed_epoch: I64 = Field(default_factory=lambda: i64([]))

    def _invariants(self) -> None:
        _same_length(self.paper_cells, self.paper_degree, self.paper_state)
        _same_length(self.ratio_cells, self.ratio_state)
        _same_length(self.stream_cells, self.stream_sigma)
        _same_length(self.stream_receivers, self.stream_epochs)
        _same_length(self.stream_acks_to, self.stream_acks_epoch)
        for name in ("paper_cells", "ratio_cells", "stream_cells", "stream_receivers"):
            _increasing(name, getattr(self, name))
        _increasing("stream_baseline_of", self.stream_baseline_of)
        _increasing("stream_acks_to", self.stream_acks_to)
        if self.paper_state.shape[1:] != (4,) or self.ratio_state.shape[1:] != (2,):
            raise ValueError("paper_state is (k, 4) and ratio_state is (k, 2)")
        if self.stream_sigma.shape[1:] != (2,) or self.stream_baselines.shape[1:] != (2,):
            raise ValueError("stream_sigma and stream_baselines are (k, 2)")
        if len(self.stream_baselines) != len(self.stream_baseline_of) * len(self.stream_cells):
            raise ValueError("stream_baselines must hold one block of stream_cells per baseline")
        if len(self.stream_baseline_of) and not set(self.stream_baseline_of.tolist()) <= set(
            self.stream_receivers.tolist()
        ):
            raise ValueError("a baseline is attached only for a receiver")
        if len(self.stream_epochs) and self.stream_epochs.min() < 0:
            raise ValueError("stream_epochs must be non-negative")
        _same_length(self.stream_seen_from, self.stream_seen_seq)
        _increasing("stream_seen_from", self.stream_seen_from)
        _same_length(self.stream_closed_to, self.stream_closed_epoch, self.stream_closed_sizes)
        _same_length(self.stream_closed_cells, self.stream_closed_rho)
        _same_length(self.stream_reclaimed_to, self.stream_reclaimed_epoch)
        sizes = self.stream_closed_sizes
        if len(sizes) and (sizes.min() < 0 or int(sizes.sum()) != len(self.stream_closed_cells)):
            raise ValueError("stream_closed_sizes must split stream_closed_cells into blocks")
        if self.stream_closed_rho.shape[1:] != (2,):
            raise ValueError("stream_closed_rho is (k, 2)")

    def check(self, ctx: Context) -> None:
        super().check(ctx)
        self._ids_in("paper_cells", self.paper_cells, ctx.n_cells)
        self._ids_in("ratio_cells", self.ratio_cells, ctx.n_cells)
        self._ids_in("stream_cells", self.stream_cells, ctx.n_cells)
        self._ids_in("stream_receivers", self.stream_receivers, ctx.n_sensors)
        self._ids_in("stream_acks_to", self.stream_acks_to, ctx.n_sensors)
        self._ids_in("stream_seen_from", self.stream_seen_from, ctx.n_sensors)
        self._ids_in("stream_closed_to", self.stream_closed_to, ctx.n_sensors)
        self._ids_in("stream_closed_cells", self.stream_closed_cells, ctx.n_cells)
        self._ids_in("stream_reclaimed_to", self.stream_reclaimed_to, ctx.n_sensors)


class RxBundle(Message):
    """Radio -> sensor i, lockstep: every frame of (tick, round) delivered to it, maybe none.

    `frames` is the frames' bytes end to end, `offsets` their k + 1 boundaries, `senders` who
    sent each (the receiver checks each decoded frame against it).
    """

    KIND = 5
    receiver: NonNegInt
    tick: NonNegInt
    round: Annotated[int, Field(ge=0, le=1000)]
    senders: I32
    offsets: I64
    frames: U8

    def _invariants(self) -> None:
        off = self.offsets
        if len(off) != len(self.senders) + 1 or off[0] != 0 or off[-1] != len(self.frames):
            raise ValueError("offsets must run from 0 to len(frames), one more than senders")
        # the smallest step, as np.diff computes steps
        if len(off) > 1 and np.minimum.reduce(off[1:] - off[:-1]) < 0:
            raise ValueError("offsets must not decrease")

    def check(self, ctx: Context) -> None:
        self._ids_in("receiver", self.receiver, ctx.n_sensors)
        self._ids_in("senders", self.senders, ctx.n_sensors)

    def split(self) -> list[tuple[int, bytes]]:
        raw = self.frames.tobytes()
        off = self.offsets.tolist()
        return [(int(s), raw[off[k] : off[k + 1]]) for k, s in enumerate(self.senders.tolist())]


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
    past. The world logs every fault, with the tick and wall time it took effect, in the
    mission's history.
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

    def _invariants(self) -> None:
        if self.kind in ("kill", "restart", "pause") and not self.sensors:
            raise ValueError(f"a {self.kind} fault names at least one sensor")
        if self.kind == "loss":
            if self.loss is None:
                raise ValueError("a loss fault gives the loss model")
            from protocol.scenario import LossSpec  # noqa: PLC0415 - scenario imports no message

            LossSpec.model_validate(self.loss)
        if self.kind == "partition" and len(self.groups) < 2:
            raise ValueError("a partition has at least two groups")
        members = [i for g in self.groups for i in g]
        if len(members) != len(set(members)):
            raise ValueError("a sensor is in one group at most")

    def check(self, ctx: Context) -> None:
        for i in [*self.sensors, *(i for g in self.groups for i in g)]:
            self._ids_in("sensor", i, ctx.n_sensors)


class HistoryReply(Message):
    """World -> whoever asks: the mission so far. trajectory is (ticks + 1, n * dims);
    `faults` the faults it heard, each with the tick and wall time (s from the start) it came
    at."""

    KIND = 10
    ticks: NonNegInt
    n: NonNegInt
    dims: Annotated[int, Field(ge=2, le=3)]
    trajectory: F64x2
    leader: F64x2
    late: I64
    wall_seconds: Annotated[float, Field(ge=0, allow_inf_nan=False)]
    faults: list[dict[str, Any]] = Field(default_factory=list)

    def _invariants(self) -> None:
        if self.trajectory.shape != (self.ticks + 1, self.n * self.dims):
            raise ValueError("trajectory must be (ticks + 1, n * dims)")
        if self.leader.shape != (self.ticks, self.dims) or len(self.late) != self.n:
            raise ValueError("leader must be (ticks, dims) and late one per sensor")


class RadioStats(Message):
    """Radio -> whoever asks: frames per sensor, and what was rejected, by reason."""

    KIND = 11
    sent: I64
    delivered: I64
    dropped: I64
    rejected: dict[str, int]

    def _invariants(self) -> None:
        _same_length(self.sent, self.delivered, self.dropped)


ALL_MESSAGES: tuple[type[Message], ...] = (
    TickMsg,
    ControlMsg,
    Beacon,
    RoundFrame,
    RxBundle,
    WorldState,
    ReadingsMsg,
    MapReply,
    Stop,
    HistoryReply,
    RadioStats,
    Fault,
)
