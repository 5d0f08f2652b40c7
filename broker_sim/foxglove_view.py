"""What a recording shows in Foxglove: the sensors as scene entities, the maps as grids.

Built with Foxglove's own schemas and encoders (the `foxglove-sdk` package: `foxglove.Grid`
and `foxglove.SceneUpdate` in protobuf, the schema a FileDescriptorSet), so that Foxglove's
3D panel draws them without a converter. Pure: values in, (schema, bytes) out. The sensors'
frame is `world`, the scenario's coordinates (metres in the x-y plane, z = 0 in 2-D).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import foxglove.messages as fm  # a compiled module: this module is imported only to record
import numpy as np
from numpy.typing import NDArray

from coopsense.protocol.scenario import GridSpec

FRAME = "world"
SENSOR_DIAMETER = 0.3  # metres: visible at the paper's 12 m square, smaller than a cell
_SENSOR_RGBA = (0.12, 0.47, 0.71, 1.0)
_LEADER_RGBA = (0.84, 0.15, 0.16, 1.0)


@dataclass(frozen=True)
class FoxgloveSchema:
    """A Foxglove schema as MCAP wants it: its name, encoding and bytes."""

    name: str
    encoding: str
    data: bytes


@cache
def schema(name: str) -> FoxgloveSchema:
    """The schema of `foxglove.<name>` ("Grid" or "SceneUpdate"), from the package."""
    got = getattr(fm, name).get_schema()
    return FoxgloveSchema(got.name, got.encoding, bytes(got.data))


def _stamp(time_ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=time_ns // 1_000_000_000, nsec=time_ns % 1_000_000_000)


def _sphere(at: NDArray[np.float64], rgba: tuple[float, float, float, float]) -> fm.SpherePrimitive:
    z = float(at[2]) if len(at) > 2 else 0.0
    d = SENSOR_DIAMETER
    return fm.SpherePrimitive(
        pose=fm.Pose(
            position=fm.Vector3(x=float(at[0]), y=float(at[1]), z=z),
            orientation=fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
        ),
        size=fm.Vector3(x=d, y=d, z=d),
        color=fm.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
    )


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


def leader_scene(at: NDArray[np.float64], time_ns: int) -> bytes:
    """A SceneUpdate (protobuf) of the virtual leader at `at`, entity `leader`."""
    entity = fm.SceneEntity(
        timestamp=_stamp(time_ns), frame_id=FRAME, id="leader", spheres=[_sphere(at, _LEADER_RGBA)]
    )
    return bytes(fm.SceneUpdate(entities=[entity]).encode())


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
