"""What Foxglove shows of a swarm, decoded as Foxglove would (Google's protobuf runtime under the
schema each message names), against values worked out here without the code under test."""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np

from coopsense.agents.coverage import CoveragePath
from coopsense.broker_sim import foxglove_view as fv
from coopsense.broker_sim.foxglove_view import Shown, SwarmScene
from coopsense.protocol.messages import MapReply, WorldState, f64, i32
from coopsense.protocol.scenario import Scenario
from tests.foxglove_support import decode, metadata

SC = Scenario.model_validate(
    {
        "sensors": {"count": 5, "comm_range": 1.5},
        "grid": {"x_min": -2, "x_max": 2, "y_min": -1, "y_max": 1, "cells_x": 5, "cells_y": 3},
    }
)
T = 1_700_000_000_123_456_789
Q = f64([[0.0, 0.0], [1.0, 0.0], [2.4, 0.1], [0.0, 1.49], [5.0, 5.0]])
STATE = WorldState(tick=12, ids=i32([0, 1, 2, 3, 4]), q=Q)


def read(shown: Shown) -> Any:
    fs = fv.schema(shown.schema)
    assert fs.name == f"foxglove.{shown.schema}"
    assert fs.encoding == "protobuf"
    return decode(fs.name, fs.data, shown.data)


def xy(p: Any) -> tuple[float, float]:
    return (p.x, p.y)


def test_each_live_sensor_is_a_sphere_where_the_world_says_it_is() -> None:
    shown = SwarmScene(SC).sensors(STATE, T)
    assert (shown.topic, shown.family) == ("foxglove/sensors", "foxglove/sensors")
    scene = read(shown)
    assert [e.id for e in scene.entities] == [f"sensor/{i}" for i in range(5)]
    for e, q in zip(scene.entities, Q, strict=True):
        assert metadata(e) == {"tick": "12"}
        assert e.frame_id == "world"
        assert xy(e.spheres[0].pose.position) == (q[0], q[1])  # the very doubles
        assert e.timestamp.seconds * 10**9 + e.timestamp.nanos == T


def test_the_links_are_every_pair_within_range() -> None:
    scene = read(SwarmScene(SC).links(STATE, T))
    (entity,) = scene.entities
    assert (entity.id, metadata(entity)) == ("links", {"tick": "12"})
    (lines,) = entity.lines
    assert lines.type == 2  # LINE_LIST: each pair of points one segment
    ends = [xy(p) for p in lines.points]
    drawn = {frozenset((ends[k], ends[k + 1])) for k in range(0, len(ends), 2)}
    pts = [tuple(q) for q in Q]
    within = {
        frozenset((a, b)) for a, b in itertools.combinations(pts, 2) if math.dist(a, b) <= 1.5
    }
    assert within == {
        frozenset((pts[0], pts[1])),
        frozenset((pts[1], pts[2])),
        frozenset((pts[0], pts[3])),
    }
    assert drawn == within
    assert len(ends) == 2 * len(within)


def test_the_leader_is_where_its_path_puts_it_with_the_path_travelled() -> None:
    path = CoveragePath(SC)
    for tick in (0, 1, 40, path.travel_ticks + 5):
        (entity,) = read(SwarmScene(SC).leader(tick, T)).entities
        assert metadata(entity) == {"tick": str(tick)}
        at = path.leader(tick)[0]
        assert xy(entity.spheres[0].pose.position) == (at[0], at[1])
        here = (float(at[0]), float(at[1]))
        points = [xy(p) for p in entity.lines[0].points] if entity.lines else [here]
        assert points[-1] == (at[0], at[1])
        # the line is as long as the distance travelled: speed * dt a tick, up to the end
        length = sum(math.dist(a, b) for a, b in itertools.pairwise(points))
        travelled = min(tick * SC.dt * SC.coverage.speed, path.length)
        assert math.isclose(length, travelled, abs_tol=1e-9)


def test_a_grid_holds_the_map_cell_by_cell_centred_where_the_cells_are() -> None:
    values = np.arange(15, dtype=float)
    known = (np.arange(15) % 3 != 0).astype(float)
    reply = MapReply(
        source="sensor/2",
        tick=3,
        variants=["stream"],
        estimate=f64(values[None, :]),
        confidence=f64(known[None, :]),
        known=f64(known[None, :]),
    )
    scene = SwarmScene(SC)
    (one,) = scene.sensor_maps(reply, T)
    assert (one.topic, one.family) == (
        "foxglove/maps/stream/sensor/2",
        "foxglove/maps/stream/sensor/*",
    )
    shown = scene.shown(reply, "stream", T)
    assert (shown.topic, shown.data) == ("foxglove/maps/shown", one.data)
    grid = read(one)
    assert (grid.column_count, grid.cell_stride, grid.row_stride) == (5, 8, 40)
    (field,) = grid.fields
    assert (field.name, field.offset, field.type) == ("value", 0, 8)  # FLOAT64
    got = np.frombuffer(grid.data, dtype="<f8")
    expected = np.where(known > 0, values, np.nan)
    assert np.array_equal(got, expected, equal_nan=True)
    # cell (ix, iy) is centred at x_min + ix * hx, y_min + iy * hy: 1 m by 1 m cells here
    assert (grid.pose.position.x, grid.pose.position.y) == (-2.5, -1.5)
    assert (grid.cell_size.x, grid.cell_size.y) == (1.0, 1.0)


def test_the_truth_is_the_field() -> None:
    grid = read(SwarmScene(SC).truth(T))
    got = np.frombuffer(grid.data, dtype="<f8")
    assert got.shape == (15,)
    assert np.isfinite(got).all()
    assert len(set(got.tolist())) > 1  # a field, not a constant
