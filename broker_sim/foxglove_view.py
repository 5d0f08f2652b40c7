"""What Foxglove shows of a swarm, recorded or live: the sensors, their links and the leader as
scene entities, the maps as grids, each on its topic.

Built with Foxglove's own schemas and encoders (the `foxglove-sdk` package: `foxglove.Grid`
and `foxglove.SceneUpdate` in protobuf, the schema a FileDescriptorSet), so that Foxglove's
3D panel draws them without a converter. Pure: our state in, (topic, schema, bytes) out.
`SwarmScene` is the one place that makes them, for the recorder (`broker_sim.recorder`) and for
the live view (`cli.mission.view`) alike, so that a layout made for one works for the other.
The frame is `world`, the scenario's coordinates (metres in the x-y plane, z = 0 in 2-D).

Topics, under the swarm's prefix (`coopsense/<swarm>/`):

- `foxglove/sensors`: a sphere per live sensor (entity `sensor/<i>`, its tick in its metadata);
- `foxglove/links`: the radio links of the tick, every pair of live sensors within the
  communication range r at the tick's positions (eq 6: who can hear whom, before loss), one
  line list (entity `links`);
- `foxglove/leader`: the virtual leader (entity `leader`), a sphere and the path it has
  travelled (`agents.coverage.CoveragePath.trail`);
- `foxglove/maps/truth`, `foxglove/maps/centralized`: the field and the fusion centre's map;
- `foxglove/maps/shown`: one chosen sensor's map (its answer map unless told);
- `foxglove/maps/<map>/sensor/<i>`: each of a sensor's maps;
- `foxglove/counters`: what `coopsense watch` shows, as JSON (made by `cli.mission.snapshot`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import foxglove.messages as fm  # a compiled module: this module is imported only to show one
import numpy as np
from numpy.typing import NDArray

from coopsense.agents.coverage import CoveragePath
from coopsense.broker_sim.field import cell_centres, field_values
from coopsense.broker_sim.geometry import pairs_within
from coopsense.protocol.messages import MapReply, WorldState
from coopsense.protocol.scenario import GridSpec, Scenario

FRAME = "world"
SENSOR_DIAMETER = 0.3  # metres: visible at the paper's 12 m square, smaller than a cell
LINK_PIXELS = 1.5  # line widths in screen pixels, whatever the zoom
PATH_PIXELS = 2.0
_SENSOR_RGBA = (0.12, 0.47, 0.71, 1.0)
_LEADER_RGBA = (0.84, 0.15, 0.16, 1.0)
_LINK_RGBA = (0.5, 0.5, 0.5, 0.6)

SENSORS = "foxglove/sensors"
LINKS = "foxglove/links"
LEADER = "foxglove/leader"
TRUTH = "foxglove/maps/truth"
CENTRALIZED = "foxglove/maps/centralized"
SHOWN = "foxglove/maps/shown"
COUNTERS = "foxglove/counters"
SCENE, GRID = "SceneUpdate", "Grid"


def sensor_map(variant: str, sensor: int | str) -> str:
    """The topic of one of a sensor's maps: `foxglove/maps/<map>/sensor/<i>`."""
    return f"foxglove/maps/{variant}/sensor/{sensor}"


def sensor_map_family(variant: str) -> str:
    return sensor_map(variant, "*")


@dataclass(frozen=True)
class FoxgloveSchema:
    """A Foxglove schema as MCAP and the WebSocket server want it: its name, encoding and
    bytes."""

    name: str
    encoding: str
    data: bytes


@cache
def schema(name: str) -> FoxgloveSchema:
    """The schema of `foxglove.<name>` ("Grid" or "SceneUpdate"), from the package."""
    got = getattr(fm, name).get_schema()
    return FoxgloveSchema(got.name, got.encoding, bytes(got.data))


@dataclass(frozen=True)
class Shown:
    """One Foxglove message: its topic under the swarm's prefix, its family (the topic, or
    for a sensor's map the topic with the sensor as `*`), its schema's name and its bytes."""

    topic: str
    family: str
    schema: str
    data: bytes


def _stamp(time_ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=time_ns // 1_000_000_000, nsec=time_ns % 1_000_000_000)


RGBA = tuple[float, float, float, float]


def _xyz(at: NDArray[np.float64]) -> tuple[float, float, float]:
    return float(at[0]), float(at[1]), float(at[2]) if len(at) > 2 else 0.0


def _point(at: NDArray[np.float64]) -> fm.Point3:
    x, y, z = _xyz(at)
    return fm.Point3(x=x, y=y, z=z)


def _color(rgba: RGBA) -> fm.Color:
    return fm.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _sphere(at: NDArray[np.float64], rgba: RGBA) -> fm.SpherePrimitive:
    (x, y, z), d = _xyz(at), SENSOR_DIAMETER
    return fm.SpherePrimitive(
        pose=fm.Pose(
            position=fm.Vector3(x=x, y=y, z=z),
            orientation=fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
        ),
        size=fm.Vector3(x=d, y=d, z=d),
        color=_color(rgba),
    )


def _lines(
    points: NDArray[np.float64],
    kind: fm.LinePrimitiveLineType,
    pixels: float,
    rgba: tuple[float, float, float, float],
) -> fm.LinePrimitive:
    return fm.LinePrimitive(
        type=kind,
        thickness=pixels,
        scale_invariant=True,
        points=[_point(p) for p in points],
        color=_color(rgba),
    )


def _scene(entity: fm.SceneEntity) -> bytes:
    return bytes(fm.SceneUpdate(entities=[entity]).encode())


def sensors_scene(ids: NDArray[np.int32], q: NDArray[np.float64], tick: int, time_ns: int) -> bytes:
    """A SceneUpdate (protobuf) of the live sensors `ids` at positions `q` (one row each): one
    entity per sensor (`sensor/<i>`, its tick in its metadata), a sphere each; an entity
    replaces the one of the same id, so a sensor gone stays where it was last seen."""
    stamp = _stamp(time_ns)
    entities = [
        fm.SceneEntity(
            timestamp=stamp,
            frame_id=FRAME,
            id=f"sensor/{int(i)}",
            metadata=[fm.KeyValuePair(key="tick", value=str(tick))],
            spheres=[_sphere(q[k], _SENSOR_RGBA)],
        )
        for k, i in enumerate(ids)
    ]
    return bytes(fm.SceneUpdate(entities=entities).encode())


def links_scene(q: NDArray[np.float64], r: float, tick: int, time_ns: int) -> bytes:
    """A SceneUpdate (protobuf) of the links among sensors at positions `q`: every pair within
    `r` (eq 6), one line list (entity `links`, the tick in its metadata; empty if none)."""
    i, j = pairs_within(q, r)
    ends = np.empty((2 * len(i), q.shape[1]))
    ends[0::2], ends[1::2] = q[i], q[j]
    entity = fm.SceneEntity(
        timestamp=_stamp(time_ns),
        frame_id=FRAME,
        id="links",
        metadata=[fm.KeyValuePair(key="tick", value=str(tick))],
        lines=[_lines(ends, fm.LinePrimitiveLineType.LineList, LINK_PIXELS, _LINK_RGBA)],
    )
    return _scene(entity)


def leader_scene(
    at: NDArray[np.float64], time_ns: int, trail: NDArray[np.float64] | None = None, tick: int = 0
) -> bytes:
    """A SceneUpdate (protobuf) of the virtual leader at `at` at the start of `tick`, entity
    `leader` (the tick in its metadata), with the path it has travelled (`trail`, one point a
    row) as a line strip."""
    lines = []
    if trail is not None and len(trail) > 1:
        lines = [_lines(trail, fm.LinePrimitiveLineType.LineStrip, PATH_PIXELS, _LEADER_RGBA)]
    entity = fm.SceneEntity(
        timestamp=_stamp(time_ns),
        frame_id=FRAME,
        id="leader",
        metadata=[fm.KeyValuePair(key="tick", value=str(tick))],
        spheres=[_sphere(at, _LEADER_RGBA)],
        lines=lines,
    )
    return _scene(entity)


def map_grid(grid: GridSpec, values: NDArray[np.float64], time_ns: int) -> bytes:
    """A Grid (protobuf) of one map over the scenario's cells (one float64 field `value`,
    NaN where unknown): cell k = iy * cells_x + ix, its corner half a spacing below its
    centre, so that each Foxglove cell is centred where the scenario's is."""
    hx, hy = grid.spacing
    row = np.ascontiguousarray(values, dtype="<f8").reshape(grid.cells_y, grid.cells_x)
    msg = fm.Grid(
        timestamp=_stamp(time_ns),
        frame_id=FRAME,
        pose=fm.Pose(
            position=fm.Vector3(x=grid.x_min - hx / 2, y=grid.y_min - hy / 2, z=0.0),
            orientation=fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
        ),
        column_count=grid.cells_x,
        cell_size=fm.Vector2(x=hx, y=hy),
        row_stride=8 * grid.cells_x,
        cell_stride=8,
        fields=[
            fm.PackedElementField(
                name="value", offset=0, type=fm.PackedElementFieldNumericType.Float64
            )
        ],
        data=row.tobytes(),
    )
    return bytes(msg.encode())


def known_map(reply: MapReply, variant: str) -> NDArray[np.float64]:
    """One of a reply's maps, NaN where it knows nothing."""
    k = reply.variants.index(variant)
    return np.where(reply.known[k] > 0, reply.estimate[k], np.nan)


class SwarmScene:
    """What Foxglove shows of a swarm of `scenario`, message by message (pure): the recorder
    and the live view both make their Foxglove messages here."""

    def __init__(self, scenario: Scenario) -> None:
        self.grid = scenario.grid
        self.r = scenario.sensors.comm_range
        self.path = CoveragePath(scenario)
        self.truth_values = field_values(scenario.field, cell_centres(scenario.grid))

    def sensors(self, state: WorldState, time_ns: int) -> Shown:
        data = sensors_scene(state.ids, state.q, state.tick, time_ns)
        return Shown(SENSORS, SENSORS, SCENE, data)

    def links(self, state: WorldState, time_ns: int) -> Shown:
        return Shown(LINKS, LINKS, SCENE, links_scene(state.q, self.r, state.tick, time_ns))

    def leader(self, tick: int, time_ns: int) -> Shown:
        at, _ = self.path.leader(tick)
        data = leader_scene(at, time_ns, self.path.trail(tick), tick)
        return Shown(LEADER, LEADER, SCENE, data)

    def world(self, state: WorldState, time_ns: int) -> list[Shown]:
        """Everything a world state shows: the sensors, their links, the leader."""
        return [
            self.sensors(state, time_ns),
            self.links(state, time_ns),
            self.leader(state.tick, time_ns),
        ]

    def truth(self, time_ns: int) -> Shown:
        return Shown(TRUTH, TRUTH, GRID, map_grid(self.grid, self.truth_values, time_ns))

    def centralized(self, reply: MapReply, time_ns: int) -> Shown:
        """The fusion centre's map (its reply's one map)."""
        values = known_map(reply, reply.variants[0])
        return Shown(CENTRALIZED, CENTRALIZED, GRID, map_grid(self.grid, values, time_ns))

    def shown(self, reply: MapReply, variant: str, time_ns: int) -> Shown:
        """A chosen sensor's map `variant`, on `foxglove/maps/shown`."""
        return Shown(SHOWN, SHOWN, GRID, map_grid(self.grid, known_map(reply, variant), time_ns))

    def sensor_maps(self, reply: MapReply, time_ns: int) -> list[Shown]:
        """Every map of a sensor's reply (source `sensor/<i>`), each on its own topic."""
        sensor = reply.source.removeprefix("sensor/")
        return [
            Shown(
                sensor_map(v, sensor),
                sensor_map_family(v),
                GRID,
                map_grid(self.grid, known_map(reply, v), time_ns),
            )
            for v in reply.variants
        ]
