"""A whole mission, as one validated pydantic model.

Every parameter has its default here, and the defaults are the paper scenario (DESIGN.md §2.1,
§2.10): four Gaussians over [-6, 6]^2 on a 25 x 25 grid, 20 sensors starting in a cluster at one
corner, Olfati-Saber flocking behind a virtual leader that mows the area. The scenario travels to
every process (world, radio, sensors) so they all agree on it; it is part of the wire contract,
which is why it lives in `protocol`.

Bounds that the paper states are enforced where the value is set, and the error names the field
and the rule, e.g. ``consensus.c2w = 0.01 is outside bound (24): 0 < c_2^w < c_v/r_s^2 = 0.0025``.
"""

from __future__ import annotations

import json
import math
import os
import re
import tomllib
from pathlib import Path
from typing import Annotated, Literal, Self

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Probability = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class GaussianComponent(_Model):
    """One term theta_j * N(z; mu_j, C_j) of the field (eq 2)."""

    weight: FiniteFloat = Field(description="theta_j, the weight of the density (eq 2)")
    mean: tuple[FiniteFloat, FiniteFloat] = Field(description="mu_j, the centre")
    cov: tuple[tuple[FiniteFloat, FiniteFloat], tuple[FiniteFloat, FiniteFloat]] = Field(
        description="C_j, symmetric positive definite 2x2 covariance"
    )

    @model_validator(mode="after")
    def _positive_definite(self) -> Self:
        (a, b), (c, d) = self.cov
        if not math.isclose(b, c, rel_tol=1e-12, abs_tol=1e-12):
            raise ValueError(f"cov must be symmetric, got off-diagonals {b} and {c}")
        if a <= 0 or a * d - b * c <= 0:
            raise ValueError(f"cov must be positive definite, got {self.cov}")
        return self


def _paper_components() -> list[GaussianComponent]:
    narrow = ((1.25, 0.1666), (0.1666, 1.25))
    return [
        GaussianComponent(weight=30.0, mean=(3.0, 2.0), cov=((2.25, 0.2999), (0.2999, 2.25))),
        GaussianComponent(weight=10.0, mean=(1.0, 4.5), cov=narrow),
        GaussianComponent(weight=8.0, mean=(-2.0, 3.0), cov=narrow),
        GaussianComponent(weight=20.0, mean=(4.0, -4.0), cov=narrow),
    ]


class FieldSpec(_Model):
    """The unknown scalar field F (eqs 1-2): any number K >= 1 of weighted Gaussians."""

    components: list[GaussianComponent] = Field(default_factory=_paper_components, min_length=1)


class GridSpec(_Model):
    """The area and its cells. Cell centres include the edges: x_min, x_min + h, ..., x_max."""

    x_min: FiniteFloat = -6.0
    x_max: FiniteFloat = 6.0
    y_min: FiniteFloat = -6.0
    y_max: FiniteFloat = 6.0
    cells_x: Annotated[int, Field(ge=2, le=2000)] = 25
    cells_y: Annotated[int, Field(ge=2, le=2000)] = 25

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise ValueError("grid needs x_min < x_max and y_min < y_max")
        return self

    @property
    def n_cells(self) -> int:
        return self.cells_x * self.cells_y

    @property
    def spacing(self) -> tuple[float, float]:
        return (
            (self.x_max - self.x_min) / (self.cells_x - 1),
            (self.y_max - self.y_min) / (self.cells_y - 1),
        )


class SensorSpec(_Model):
    """The sensors: how many, where they start, and their ranges (eqs 4-6)."""

    count: Annotated[int, Field(ge=1, le=100_000)] = Field(20, description="n, number of sensors")
    dims: Literal[2, 3] = Field(2, description="m, dimension of the motion (eq 31)")
    start_corner: tuple[FiniteFloat, FiniteFloat] = Field(
        (-6.0, -6.0), description="lower-left corner of the cluster the sensors start in"
    )
    start_spacing: PositiveFloat = Field(
        0.8, description="spacing of the square start lattice, filled row by row"
    )
    start_jitter: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(
        0.15, description="each start coordinate is moved by up to this much, at random"
    )
    comm_range: PositiveFloat = Field(1.2, description="r, communication range (eq 6)")
    sensing_range: PositiveFloat = Field(2.0, description="r_s, sensing range (eq 4)")
    c_v: Annotated[float, Field(gt=0, lt=1)] = Field(
        0.01, description="c_v in the variance V = (dist^2 + c_v) / r_s^2 (eq 5)"
    )


class FlockingSpec(_Model):
    """Olfati-Saber flocking with leader and local-centroid tracking (eqs 33-40).

    The lattice distance is d = r / k_c (eq 33). Each velocity gain defaults to 2*sqrt of
    its position gain (critical damping), as the paper's common choice.

    The gains are the paper's, for its n = 20 sensors in 2-D; `agents/flocking.py` resolves
    them for any n (its module docstring derives both rules): the tracking gains c_1^t, c_1^mc
    scale by beta = min(1, 20 / n) and their velocity gains by sqrt(beta), holding the pressure
    at the flock's centre, ~ (c_1^t + c_1^mc) n, at the paper's; a default c_2^alpha is capped
    at the step's stability bound (2 / dt - c_2^t - c_2^mc) / (a(d) lambda_m), lambda_m = 9 in
    2-D, 16 in 3-D. At n <= 20 in 2-D both leave the values exactly as given.
    """

    k_c: Annotated[float, Field(gt=1)] = Field(1.2, description="k_c, r = k_c * d (eq 33)")
    eps: PositiveFloat = Field(0.1, description="epsilon of the sigma-norm (eq 33)")
    a: PositiveFloat = Field(5.0, description="a of the sigmoid phi, 0 < a <= b (eq 35)")
    b: PositiveFloat = Field(5.0, description="b of the sigmoid phi (eq 35)")
    h: Annotated[float, Field(gt=0, lt=1)] = Field(0.2, description="h of the bump rho_h (36)")
    c1_alpha: PositiveFloat = Field(30.0, description="c_1^alpha, lattice gain (eq 34)")
    c2_alpha: PositiveFloat | None = Field(None, description="c_2^alpha; None: 2*sqrt(c1)")
    c1_t: PositiveFloat = Field(0.5, description="c_1^t, leader gain (eq 39), x min(1, 20/n)")
    c2_t: PositiveFloat | None = Field(None, description="c_2^t; None: 2*sqrt(c1_t)")
    c1_mc: PositiveFloat = Field(1.0, description="c_1^mc, centroid gain (39), x min(1,20/n)")
    c2_mc: PositiveFloat | None = Field(None, description="c_2^mc; None: 2*sqrt(c1_mc)")

    @model_validator(mode="after")
    def _a_le_b(self) -> Self:
        if self.a > self.b:
            raise ValueError(f"phi needs 0 < a <= b (eq 35), got a={self.a} > b={self.b}")
        return self

    @staticmethod
    def _damping(c1: float, c2: float | None) -> float:
        return 2.0 * math.sqrt(c1) if c2 is None else c2

    @property
    def gains(self) -> tuple[float, float, float, float, float, float]:
        """(c1_alpha, c2_alpha, c1_t, c2_t, c1_mc, c2_mc) with the defaults resolved."""
        return (
            self.c1_alpha,
            self._damping(self.c1_alpha, self.c2_alpha),
            self.c1_t,
            self._damping(self.c1_t, self.c2_t),
            self.c1_mc,
            self._damping(self.c1_mc, self.c2_mc),
        )


class CoverageSpec(_Model):
    """The virtual leader's boustrophedon path (DESIGN.md §2.5): sweeps along x, steps along y."""

    speed: PositiveFloat = Field(
        1.0,
        description="leader speed along the path for n <= 20; for more sensors it is "
        "slowed by sqrt(20 / n), as the flock's tracking is (agents/coverage.py)",
    )
    line_spacing: PositiveFloat = Field(
        3.0, description="distance between sweep lines; at most the flock's sensing swath"
    )
    margin: FiniteFloat | None = Field(
        None, description="inset of the path from the area's edge; None: line_spacing / 2"
    )
    settle_ticks: Annotated[int, Field(ge=0)] = Field(
        40, description="ticks the leader holds still at the end of the path"
    )


ConsensusVariant = Literal["design1", "design2", "ratio", "stream"]
TemporalUpdate = Literal["weighted", "normal"]
# Every filter a sensor can run, in the order maps are listed everywhere (summary, JSON).
FILTERS: tuple[ConsensusVariant, ...] = ("stream", "ratio", "design1", "design2")


_MAP_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_BUILT_IN_MAPS = frozenset(
    (*FILTERS, *(f"{f}-{u}" for f in FILTERS for u in ("weighted", "normal")), "centralized")
)


def user_map_name(spec: str) -> str:
    """The map name of a user filter's spec: the class of `path.py:Class`, or the entry
    point's name."""
    return spec.rpartition(":")[2].strip() if ":" in spec else spec.strip()


class ConsensusSpec(_Model):
    """The spatial consensus filters (eqs 7-27), the ratio filter and the streaming filter.

    c1w and c2w default to 0.9 of the paper's bounds: (19) taken at the worst case
    |N_i| = n - 1, so it holds whatever the neighbourhood, and (24).
    """

    iterations: Annotated[int, Field(ge=1, le=1000)] = Field(
        5, description="L, consensus iterations per tick"
    )
    c1w: PositiveFloat | None = Field(None, description="c_1^w of design 1 (eq 16), bound (19)")
    c2w: PositiveFloat | None = Field(None, description="c_2^w of design 2 (eq 22), bound (24)")
    maps: tuple[ConsensusVariant, ...] = Field(
        ("stream",),
        description="the filters every sensor runs (the fusion centre always runs): stream "
        "(the streaming running-sums filter), ratio (per-tick ratio consensus), design1 and "
        "design2 (the paper's filters); 'all' runs every one, for comparison",
    )
    default_variant: ConsensusVariant | None = Field(
        None,
        description="the filter whose map is the product's answer (its weighted update); "
        "one of `maps`; None: stream if it runs, else the first of `maps`",
    )
    link_hold_ticks: Annotated[int, Field(ge=1, le=1000)] = Field(
        5,
        description="streaming filter: a sensor keeps sending to a neighbour whose beacon it "
        "missed for up to this many ticks, if that link lost frames lately and the "
        "neighbour's last beacon puts it well within range (a lost beacon then does not kill "
        "the link and strand what is in flight on it)",
    )
    push_tolerance: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = Field(
        1e-5,
        description="streaming filter: a sensor pushes a cell (shares its mass there) only "
        "if its estimate of the cell moved by more than this share of the spread of its "
        "estimates since the cell's last push, or the cell was never pushed, or its refresh "
        "is due; elsewhere it keeps the cell's mass, so converged regions go quiet. "
        "0: every cell with mass, every round",
    )
    push_refresh: Annotated[int, Field(ge=1, le=1_000_000)] = Field(
        50,
        description="streaming filter: rounds between two pushes of a cell however little "
        "it moved (staggered over cells and sensors), so held mass keeps mixing",
    )
    frame_bytes: Annotated[int, Field(ge=256, le=16 * 1024 * 1024)] | None = Field(
        5300,
        description="streaming filter: the largest round frame in bytes (its header and "
        "every stream block: cells, baselines, links and acknowledgements); a sender carries "
        "its oldest changes first, as many as fit, and the rest stay in its running sums for "
        "a later frame (DESIGN.md §3.7). The default is the smallest budget whose paper "
        "mission maps within 1.001x of whole frames (`coopsense bench budget`). "
        "'unbounded' (or None): every frame whole",
    )
    quiet_ticks: Annotated[int, Field(ge=0)] = Field(
        0, description="last ticks of the mission with sensing off, so the consensus settles"
    )
    user_filters: tuple[str, ...] = Field(
        (),
        description="filters of your own that every sensor runs beside `maps` "
        "(agents/filter_api.py): each `path/to/file.py:ClassName` or the name of an installed "
        "entry point of the group coopsense.filters; its map is named by the class (or the "
        "entry point); every part loads the same ones",
    )

    @field_validator("maps", mode="before")
    @classmethod
    def _all_maps(cls, value: object) -> object:
        if value in ("all", ["all"]):
            return FILTERS
        if isinstance(value, str):
            return [part.strip() for part in value.split(",")]
        return value

    @field_validator("maps")
    @classmethod
    def _canonical(cls, value: tuple[ConsensusVariant, ...]) -> tuple[ConsensusVariant, ...]:
        if not value:
            raise ValueError("name at least one map: stream, ratio, design1, design2 or all")
        return tuple(f for f in FILTERS if f in value)

    @field_validator("frame_bytes", mode="before")
    @classmethod
    def _unbounded(cls, value: object) -> object:
        return None if value == "unbounded" else value

    @field_validator("user_filters")
    @classmethod
    def _user_names(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        names = [user_map_name(spec) for spec in value]
        for spec, name in zip(value, names, strict=True):
            if not _MAP_NAME.fullmatch(name):
                raise ValueError(f"{spec!r}: name a class (path.py:ClassName) or an entry point")
            if name in _BUILT_IN_MAPS:
                raise ValueError(f"{spec!r}: {name} is the name of a built-in map")
        if len(set(names)) != len(names):
            raise ValueError(f"two user filters have one name: {', '.join(names)}")
        return value

    @property
    def user_maps(self) -> tuple[str, ...]:
        """The maps of the user filters (`user_map_name` of each), in their order."""
        return tuple(user_map_name(spec) for spec in self.user_filters)

    @model_validator(mode="after")
    def _answer_runs(self) -> Self:
        if self.default_variant is not None and self.default_variant not in self.maps:
            raise ValueError(
                f"default_variant {self.default_variant} is not among the maps that run "
                f"({', '.join(self.maps)})"
            )
        return self

    @property
    def answer(self) -> ConsensusVariant:
        """The filter whose map is the answer (`default_variant`, resolved)."""
        if self.default_variant is not None:
            return self.default_variant
        return "stream" if "stream" in self.maps else self.maps[0]

    @property
    def paper(self) -> bool:
        """Whether the paper's filters run (design 1 and 2 advance together)."""
        return "design1" in self.maps or "design2" in self.maps


class LossSpec(_Model):
    """How the radio loses frames. Every draw is a pure function of (seed, tick, round, link).

    - none: nothing is lost.
    - bernoulli: each delivery is lost with probability p.
    - distance: lost with probability p * (dist / r) ** exponent.
    - gilbert_elliott: each directed link is a two-state Markov chain advanced once per
      transmission on it; loss probability loss_good or loss_bad by state.
    """

    model: Literal["none", "bernoulli", "distance", "gilbert_elliott"] = "none"
    p: Probability = Field(0.0, description="loss probability (bernoulli, distance)")
    exponent: PositiveFloat = Field(2.0, description="distance model exponent")
    p_good_to_bad: Probability = Field(0.1, description="Gilbert-Elliott: P(good -> bad)")
    p_bad_to_good: Probability = Field(0.3, description="Gilbert-Elliott: P(bad -> good)")
    loss_good: Probability = Field(0.0, description="Gilbert-Elliott: loss in good state")
    loss_bad: Probability = Field(1.0, description="Gilbert-Elliott: loss in bad state")


class ChannelSpec(_Model):
    """What the medium carries in a second (DESIGN.md §4.5). Off by default: any frame of any
    size gets through, as before.

    Every receiver is a collision domain of its own: the frames of the senders it hears in a
    phase (the beacon, or a round) share its airtime, capacity / (emulator.tick_rate * (1 +
    consensus.iterations)) bytes, in lockstep and in the reference as in real time. Of them it
    gets those that end within the phase, in a seeded order of transmission (a draw of (seed,
    tick, round, link), as the loss models draw); the rest are lost to the channel, counted
    apart from loss (`channel`). A frame larger than a phase's airtime reaches no one. In real
    time a frame also takes its airtime, bytes / capacity, on top of the latency."""

    capacity: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = Field(
        None,
        description="bytes per second a receiver's channel carries, shared by every sender it "
        "hears (an IEEE 802.15.4 radio: 31250); None: unlimited",
    )


class RadioSpec(_Model):
    """The simulated medium between sensors."""

    loss: LossSpec = Field(default_factory=LossSpec)
    channel: ChannelSpec = Field(default_factory=ChannelSpec)
    latency_ms: Annotated[float, Field(ge=0, le=60_000)] = Field(
        0.0, description="realtime: delay of every delivery (lockstep ignores it)"
    )
    jitter_ms: Annotated[float, Field(ge=0, le=60_000)] = Field(
        0.0,
        description="realtime: each delivery's delay is latency +- jitter, uniform, drawn "
        "from (seed, tick, round, link), and never below 0",
    )


class EmulatorSpec(_Model):
    """How the distributed emulator paces itself (DESIGN.md §6). The reference ignores this."""

    timing: Literal["lockstep", "realtime"] = Field(
        "lockstep", description="lockstep: wait for every live sensor; realtime: wall clock"
    )
    round_timeout: Annotated[float, Field(gt=0, le=3600)] = Field(
        10.0, description="seconds a sensor waits for one round's delivered frames"
    )
    control_timeout: Annotated[float, Field(gt=0, le=3600)] = Field(
        10.0, description="seconds the world waits for the sensors' controls of a tick"
    )
    start_timeout: Annotated[float, Field(gt=0, le=3600)] = Field(
        60.0, description="seconds the world waits for every sensor, radio and fusion centre"
    )
    lease: Annotated[float, Field(gt=0, le=3600)] = Field(
        10.0,
        description="seconds of silence after which the router drops a part's session, and its "
        "liveliness tokens with it (zenoh's transport lease, its default): a frozen process "
        "or a cut link is declared gone after this long; a killed process at once",
    )
    checkpoint_every: Annotated[int, Field(ge=1, le=1_000_000)] = Field(
        20, description="ticks between a sensor's checkpoints (what a restart restores)"
    )
    tick_rate: PositiveFloat = Field(
        10.0, description="realtime: world ticks per wall second at time_scale 1"
    )
    time_scale: PositiveFloat = Field(
        1.0,
        description="realtime: speed-up of the wall clock; a tick lasts "
        "1 / (tick_rate * time_scale) wall seconds, and its L + 1 phases (beacon, rounds) "
        "equal shares of that",
    )

    @property
    def tick_seconds(self) -> float:
        """Real time: the wall-clock length of one tick."""
        return 1.0 / (self.tick_rate * self.time_scale)


class Scenario(_Model):
    """A whole mission. The defaults are the paper scenario."""

    name: str = "paper"
    seed: Annotated[int, Field(ge=0, lt=2**63)] = Field(0, description="the one seed")
    dt: PositiveFloat = Field(0.05, description="integration step of eq 31, seconds")
    ticks: Annotated[int, Field(ge=1, le=10_000_000)] | None = Field(
        None, description="mission length; None: the whole coverage path plus settle_ticks"
    )
    collision_distance: PositiveFloat = Field(
        0.1, description="two sensors closer than this have collided"
    )
    field: FieldSpec = Field(default_factory=FieldSpec)
    grid: GridSpec = Field(default_factory=GridSpec)
    sensors: SensorSpec = Field(default_factory=SensorSpec)
    flocking: FlockingSpec = Field(default_factory=FlockingSpec)
    coverage: CoverageSpec = Field(default_factory=CoverageSpec)
    consensus: ConsensusSpec = Field(default_factory=ConsensusSpec)
    radio: RadioSpec = Field(default_factory=RadioSpec)
    emulator: EmulatorSpec = Field(default_factory=EmulatorSpec)

    @property
    def c1w_bound(self) -> float:
        """Bound (19) with r_i^s = r_j^s and the worst case |N_i| = n - 1."""
        s = self.sensors
        return 2.0 * s.c_v / (s.sensing_range**2 * max(s.count - 1, 1))

    @property
    def c2w_bound(self) -> float:
        """Bound (24): c_v / r_s^2."""
        return self.sensors.c_v / self.sensors.sensing_range**2

    @property
    def c1w(self) -> float:
        return 0.9 * self.c1w_bound if self.consensus.c1w is None else self.consensus.c1w

    @property
    def c2w(self) -> float:
        return 0.9 * self.c2w_bound if self.consensus.c2w is None else self.consensus.c2w

    @property
    def lattice_distance(self) -> float:
        """d = r / k_c (eq 33)."""
        return self.sensors.comm_range / self.flocking.k_c

    @model_validator(mode="after")
    def _start_apart(self) -> Self:
        s = self.sensors
        if s.start_spacing - 2 * s.start_jitter <= self.collision_distance:
            raise ValueError(
                "sensors.start_spacing - 2 * start_jitter must exceed collision_distance, "
                "or sensors may start collided"
            )
        return self

    @model_validator(mode="after")
    def _paper_bounds(self) -> Self:
        c1, c2 = self.consensus.c1w, self.consensus.c2w
        if c1 is not None and not c1 < self.c1w_bound:
            raise ValueError(
                f"consensus.c1w = {c1} is outside bound (19): 0 < c_1^w < "
                f"2 c_v / (r_s^2 (n-1)) = {self.c1w_bound:.6g}"
            )
        if c2 is not None and not c2 < self.c2w_bound:
            raise ValueError(
                f"consensus.c2w = {c2} is outside bound (24): 0 < c_2^w < "
                f"c_v / r_s^2 = {self.c2w_bound:.6g}"
            )
        return self


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message says where and why, on one line.
    `problems` holds each (dotted field, what is wrong with it)."""

    def __init__(self, message: str, problems: list[tuple[str, str]] | None = None) -> None:
        super().__init__(message)
        self.problems = problems or []


def parse_scenario(data: object, source: str = "scenario") -> Scenario:
    """Validate a mapping as a scenario, turning pydantic's errors into one clear message."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        problems = [
            (
                ".".join(str(p) for p in e["loc"]) or "(scenario)",
                e["msg"].removeprefix("Value error, "),
            )
            for e in err.errors()
        ]
        said = "; ".join(f"{where}: {msg}" for where, msg in problems)
        raise ScenarioError(f"{source} is not a valid scenario: {said}", problems) from None


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Load a scenario from a .toml or .json file, named by a path or a string. Raises
    ScenarioError with a clear one-line message (a `path` that is neither is one too)."""
    if not isinstance(path, str | os.PathLike):
        raise ScenarioError(f"a scenario file is named by a path or a string, not {path!r}")
    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as err:
        raise ScenarioError(f"cannot read scenario file {file}: {err.strerror}") from None
    except UnicodeDecodeError as err:
        raise ScenarioError(f"scenario file {file} is not UTF-8 text: {err.reason}") from None
    try:
        if file.suffix.lower() == ".json":
            data: object = json.loads(text)
        elif file.suffix.lower() == ".toml":
            data = tomllib.loads(text)
        else:
            raise ScenarioError(f"scenario file {file} must end in .toml or .json")
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as err:
        raise ScenarioError(f"scenario file {file} does not parse: {err}") from None
    return parse_scenario(data, source=f"scenario file {file}")
