"""The flock's animation: one GIF picture per frame, read back pixel by pixel.

The pictures are checked against the inputs alone: the map's area is found as the grey of an
all-unknown map, and a position (x, y) is placed in it by the grid's extent (cell centres on the
edges, so the area reaches half a cell beyond them).
"""

import itertools
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from PIL import Image, ImageSequence

from coopsense.cli.mission.animated import frame_ticks
from coopsense.cli.reports.animation import AnimationError, Frame, frame_durations, write_gif
from coopsense.protocol.scenario import GridSpec

GRID = GridSpec()  # -6..6 in 25 cells each way: the area spans -6.25..6.25
HALF = 6.25
GREY = 204  # figures' unknown colour, "0.8"
UInt8Image = NDArray[np.uint8]


def pictures(path: Path) -> list[UInt8Image]:
    """Every picture of a GIF as (height, width, 3) RGB."""
    with Image.open(path) as gif:
        return [np.asarray(p.convert("RGB")) for p in ImageSequence.Iterator(gif)]


def is_grey(rgb: UInt8Image) -> NDArray[np.bool_]:
    grey: NDArray[np.bool_] = np.all(np.abs(rgb.astype(int) - GREY) <= 3, axis=-1)
    return grey


def map_area(rgb: UInt8Image) -> tuple[int, int, int, int]:
    """(top, bottom, left, right) pixel bounds of the map in a picture of an unknown map: the
    rows and columns that are mostly grey (the grey of antialiased text is a few pixels)."""
    grey = is_grey(rgb)
    rows = np.flatnonzero(grey.sum(axis=1) > 100)
    cols = np.flatnonzero(grey.sum(axis=0) > 100)
    return int(rows[0]), int(rows[-1]), int(cols[0]), int(cols[-1])


def pixel_of(area: tuple[int, int, int, int], x: float, y: float) -> tuple[int, int]:
    """(row, column) of the point (x, y) in the map's area (y up, rows down)."""
    top, bottom, left, right = area
    col = left + (x + HALF) / (2 * HALF) * (right - left)
    row = bottom - (y + HALF) / (2 * HALF) * (bottom - top)
    return round(row), round(col)


def unknown(count: int = 1) -> list[Frame]:
    return [
        Frame(tick=t, sensors=np.zeros((0, 2)), leader=None, values=np.full(GRID.n_cells, np.nan))
        for t in range(count)
    ]


def test_the_gif_has_one_picture_per_frame(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    frames = [
        Frame(t, rng.uniform(-5, 5, (6, 2)), rng.uniform(-5, 5, 2), rng.random(GRID.n_cells))
        for t in range(1, 8)
    ]
    path = tmp_path / "flock.gif"
    assert write_gif(path, GRID, frames) == [path]
    with Image.open(path) as gif:
        assert gif.format == "GIF"
    assert len(pictures(path)) == 7


def test_forty_pictures_last_five_seconds_at_eight_a_second(tmp_path: Path) -> None:
    assert sum(frame_durations(40, 8)) == 5000
    assert set(frame_durations(40, 8)) == {120, 130}  # a GIF counts hundredths
    assert frame_durations(3, 10) == [100, 100, 100]
    rng = np.random.default_rng(2)
    frames = [Frame(t, np.zeros((0, 2)), None, rng.random(GRID.n_cells)) for t in range(40)]
    path = tmp_path / "timed.gif"
    write_gif(path, GRID, frames)
    with Image.open(path) as gif:
        shown = [p.info["duration"] for p in ImageSequence.Iterator(gif)]
    assert len(shown) == 40
    assert sum(shown) == 5000


def test_the_pictures_fill_in_as_the_known_cells_grow(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    known = [0, 60, 200, 400, 625]  # of 625 cells, known from cell 0 on
    frames = []
    for t, k in enumerate(known):
        values = np.full(GRID.n_cells, np.nan)
        values[:k] = rng.random(k)
        frames.append(Frame(t, np.zeros((0, 2)), None, values))
    write_gif(tmp_path / "fill.gif", GRID, frames, vrange=(0.0, 1.0))
    shown = pictures(tmp_path / "fill.gif")
    top, bottom, left, right = map_area(shown[0])
    grey_share = [float(is_grey(p[top : bottom + 1, left : right + 1]).mean()) for p in shown]
    unknown_share = [1 - k / GRID.n_cells for k in known]
    assert grey_share == pytest.approx(unknown_share, abs=0.02)
    assert all(a > b for a, b in itertools.pairwise(grey_share))


def test_a_picture_shows_the_sensors_and_the_leader_where_its_frame_puts_them(
    tmp_path: Path,
) -> None:
    first = np.array([[-4.0, -3.0], [0.0, 0.0], [3.5, 4.0]])
    second = np.array([[-2.0, 4.0], [2.0, -4.0], [4.0, 1.0]])
    leaders = np.array([[-4.0, 3.0], [3.0, -1.0]])
    nothing = np.full(GRID.n_cells, np.nan)
    frames = [Frame(10, first, leaders[0], nothing), Frame(20, second, leaders[1], nothing)]
    write_gif(tmp_path / "moves.gif", GRID, frames)
    shown = pictures(tmp_path / "moves.gif")
    area = map_area(shown[0])  # all unknown but for the dots and the star
    for k, (now, other) in enumerate([(first, second), (second, first)]):
        for x, y in now:  # a white dot where the sensor is, grey where it is not any more
            assert np.all(shown[k][pixel_of(area, x, y)] > 235), (k, x, y)
        for x, y in other:
            assert is_grey(shown[k][pixel_of(area, x, y)]), (k, x, y)
        r, g, b = shown[k][pixel_of(area, *leaders[k])].astype(int)
        assert (r > 180, g < 80, b < 80) == (True, True, True), (k, r, g, b)  # the red star


def test_the_leaders_path_is_drawn_up_to_the_frames_tick(tmp_path: Path) -> None:
    path = np.array([[-5.0 + t, -5.0] for t in range(11)])  # row t: x = -5 + t, y = -5
    frames = [Frame(5, np.zeros((0, 2)), None, np.full(GRID.n_cells, np.nan))]
    write_gif(tmp_path / "trail.gif", GRID, frames, leader_path=path)
    (shown,) = pictures(tmp_path / "trail.gif")
    area = map_area(shown)
    # a thin line: its reddest pixel within one pixel of the point, where it was drawn
    row, col = pixel_of(area, -3.5, -5.0)  # between ticks 1 and 2: drawn
    near = shown[row - 1 : row + 2, col - 1 : col + 2].reshape(-1, 3).astype(int)
    assert np.any((near[:, 0] > 180) & (near[:, 1] < 80) & (near[:, 2] < 80)), near
    row, col = pixel_of(area, 3.5, -5.0)  # between ticks 8 and 9: not yet
    assert np.all(is_grey(shown[row - 1 : row + 2, col - 1 : col + 2]))


def test_frame_ticks_spread_over_the_mission_and_end_at_its_end() -> None:
    ticks = frame_ticks(940)
    assert len(ticks) == 40
    assert ticks[-1] == 940
    assert ticks[0] > 0
    gaps = np.diff([0, *ticks])
    assert gaps.min() >= 23
    assert gaps.max() <= 24  # 940 / 40 = 23.5
    assert frame_ticks(10) == list(range(1, 11))  # fewer ticks than frames: every tick
    assert frame_ticks(0) == []


def test_a_frame_refuses_positions_that_are_not_x_y() -> None:
    with pytest.raises(ValueError, match=r"sensors must be \(n, 2\)"):
        Frame(1, np.zeros((4, 3)), None, np.zeros(GRID.n_cells))
    with pytest.raises(ValueError, match=r"leader must be \(2,\)"):
        Frame(1, np.zeros((4, 2)), np.zeros(3), np.zeros(GRID.n_cells))


def test_a_bad_path_is_one_line_naming_it(tmp_path: Path) -> None:
    (tmp_path / "a-file").write_text("")
    (tmp_path / "folder.gif").mkdir()
    cases = {
        tmp_path / "flock.png": "give a name ending .gif",
        tmp_path / "a-file" / "flock.gif": "cannot write the animation to",
        tmp_path / "folder.gif": "it is a folder",
    }
    for path, reason in cases.items():
        with pytest.raises(AnimationError) as err:
            write_gif(path, GRID, unknown())
        message = str(err.value)
        assert str(path) in message
        assert reason in message
        assert "\n" not in message
    with pytest.raises(AnimationError, match="no frames"):
        write_gif(tmp_path / "none.gif", GRID, [])
