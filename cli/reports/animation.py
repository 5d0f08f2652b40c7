"""An animation of the flock building its map: a GIF, one picture per frame (fig 6 in motion).

A `Frame` holds what one picture needs and nothing of where it came from (no Zenoh, no result
type), so that `coopsense run` builds its frames from the maps it takes as the mission goes and a
replay can build them from a recording:

- `tick`: the ticks done when the picture was taken (0 up to the mission's ticks);
- `sensors`: (n, 2), the x, y of every sensor shown (any n, 0 included);
- `leader`: (2,), the virtual leader's x, y, or None where it is not known;
- `values`: (C,), a flat map (cell k = iy * cells_x + ix, as `figures`), NaN where nothing is
  known: one sensor's map, say, or the fusion centre's.

`write_gif` draws every frame on one figure whose axes, colour range and layout stay fixed, so
that only the flock and the map move: the map (grey where unknown) with a colour bar, the sensors
as white dots, the leader as a red star with its path so far, and the tick in the title. It
saves the GIF with Pillow, as matplotlib's PillowWriter does (Pillow comes with matplotlib),
but draws each picture by blitting and puts all on one palette, for a fifth of the time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray
from PIL import Image

from coopsense.cli.reports.figures import finite_range, include_points, map_image, show_map
from coopsense.protocol.scenario import GridSpec

FloatArray = NDArray[np.float64]

FPS = 8  # 40 frames in 5 s
DPI = 80
_FIGSIZE = (5.6, 5.2)  # inches: 448 x 416 pixels at DPI


class AnimationError(ValueError):
    """The animation cannot be written where it was asked to be; the message says why."""


@dataclass(frozen=True)
class Frame:
    """One picture of the animation (see the module's docstring). The arrays are copied as
    float64 on construction; a `sensors` that is not (n, 2) or a `leader` that is not (2,)
    raises ValueError."""

    tick: int
    sensors: FloatArray
    leader: FloatArray | None
    values: FloatArray

    def __post_init__(self) -> None:
        sensors = np.array(self.sensors, dtype=np.float64)
        if sensors.size == 0:  # no sensor shown, whatever the empty shape
            sensors = sensors.reshape(0, 2)
        if sensors.ndim != 2 or sensors.shape[1] != 2:
            raise ValueError(f"sensors must be (n, 2), not {sensors.shape}")
        object.__setattr__(self, "sensors", sensors)
        object.__setattr__(self, "values", np.array(self.values, dtype=np.float64).ravel())
        if self.leader is not None:
            leader = np.array(self.leader, dtype=np.float64)
            if leader.shape != (2,):
                raise ValueError(f"leader must be (2,), not {leader.shape}")
            object.__setattr__(self, "leader", leader)


def write_gif(
    path: Path,
    grid: GridSpec,
    frames: Sequence[Frame],
    *,
    leader_path: FloatArray | None = None,
    vrange: tuple[float, float] | None = None,
    ticks: int | None = None,
    label: str = "map",
    fps: float = FPS,
) -> list[Path]:
    """Write `frames` as a GIF of exactly len(frames) pictures at `path` (its folder made if
    need be) and return [path]; raises AnimationError if `path` does not end .gif or cannot be
    written, or if there are no frames.

    `leader_path` (default None: no path drawn) is the leader's (T, >= 2) positions, row t at
    the start of tick t; a frame at tick t draws rows 0 to t. `vrange` (default: the range of
    every frame's finite values) is the colour range of every frame. The title reads
    "`label`, tick t" (default label "map"), with "of `ticks`" when `ticks` (default None) is
    given. `fps` (default FPS) is the pictures per second.
    """
    if not frames:
        raise AnimationError("there are no frames to animate")
    target = _writable(path)
    vmin, vmax = vrange if vrange is not None else finite_range([f.values for f in frames])
    of = f" of {ticks}" if ticks is not None else ""
    widest = max(len(str(f.tick)) for f in frames)

    def title(tick: int) -> str:
        return f"{label}, tick {tick:>{widest}}{of}"

    scene = _Scene(grid, frames, (vmin, vmax), title(max(f.tick for f in frames)))
    pictures = [scene.picture(f, leader_path, title(f.tick)) for f in frames]
    _save_gif(target, pictures, fps)
    return [target]


class _Scene:
    """The figure of an animation, laid out once (with the widest `title`, so the axes never
    jump) around every frame's positions, its still parts drawn once: each picture redraws
    only the moving artists over them (blitting; a whole redraw costs ten times as much)."""

    def __init__(
        self,
        grid: GridSpec,
        frames: Sequence[Frame],
        vrange: tuple[float, float],
        title: str,
    ) -> None:
        self.grid = grid
        fig = Figure(figsize=_FIGSIZE, dpi=DPI, layout="constrained")
        ax = fig.add_subplot(1, 1, 1)
        self.image = show_map(fig, ax, grid, frames[0].values, vmin=vrange[0], vmax=vrange[1])
        self.image.colorbar.set_label("estimate (grey: unknown)")
        for f in frames:  # one view for all frames: sensors may leave the area
            include_points(ax, f.sensors)
            if f.leader is not None:
                include_points(ax, f.leader[None, :])
        (self.trail,) = ax.plot([], [], "-", color="red", lw=1.2, label="leader's path")
        (self.leader,) = ax.plot(
            [], [], "*", ms=13, mfc="red", mec="black", mew=0.6, label="leader"
        )
        (self.sensors,) = ax.plot(
            [], [], "o", ms=5, mfc="white", mec="black", mew=0.8, label="sensors"
        )
        fig.legend(loc="outside lower center", ncols=3, fontsize=8, frameon=False)
        self.title = ax.set_title(title, fontsize=10)
        self.moving = [self.image, *ax.spines.values(), self.trail, self.sensors, self.leader]
        self.moving.append(self.title)
        for artist in self.moving:
            artist.set_animated(True)
        self.fig = fig
        canvas: Any = FigureCanvasAgg(fig)  # matplotlib types neither its draw nor blitting
        canvas.draw()
        fig.set_layout_engine("none")
        self.canvas, self.background = canvas, canvas.copy_from_bbox(fig.bbox)

    def picture(self, f: Frame, leader_path: FloatArray | None, title: str) -> Image.Image:
        """The RGB picture of frame `f` (`leader_path` as `write_gif`'s), titled `title`."""
        self.image.set_data(map_image(self.grid, f.values))
        self.sensors.set_data(f.sensors[:, 0], f.sensors[:, 1])
        where = ([], []) if f.leader is None else ([f.leader[0]], [f.leader[1]])
        self.leader.set_data(*where)
        if leader_path is not None:
            shown = np.asarray(leader_path)[: f.tick + 1, :2]
            self.trail.set_data(shown[:, 0], shown[:, 1])
        self.title.set_text(title)
        self.canvas.restore_region(self.background)
        for artist in self.moving:
            self.fig.draw_artist(artist)
        return Image.fromarray(np.asarray(self.canvas.buffer_rgba())[:, :, :3])


def _save_gif(path: Path, pictures: list[Image.Image], fps: float) -> None:
    """The pictures as a looping GIF, all on one palette made from the first, middle and last
    (which between them hold the unknown grey and every colour of the finished map): a palette
    per picture takes four times as long and makes the file twice the size."""
    width, height = pictures[0].size
    samples = [pictures[0], pictures[len(pictures) // 2], pictures[-1]]
    mosaic = Image.new("RGB", (width, height * len(samples)))
    for k, picture in enumerate(samples):
        mosaic.paste(picture, (0, k * height))
    palette = mosaic.quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    shown = [p.quantize(palette=palette, dither=Image.Dither.NONE) for p in pictures]
    try:
        shown[0].save(
            path,
            save_all=True,
            append_images=shown[1:],
            duration=frame_durations(len(shown), fps),
            loop=0,
        )
    except OSError as err:
        raise AnimationError(f"cannot write the animation to {path}: {err}") from None


def frame_durations(count: int, fps: float) -> list[int]:
    """How long each of `count` pictures shows, in ms, for `fps` pictures a second. A GIF
    counts time in hundredths of a second, so 8 a second cannot be 125 ms each (it was 120,
    and 40 pictures lasted 4.8 s): picture k ends at k + 1 pictures' time rounded to 10 ms,
    so each lasts 120 or 130 ms and 40 of them last 5 s, to the hundredth."""
    ends = [round((k + 1) * 100 / fps) * 10 for k in range(count)]
    return [end - start for start, end in zip([0, *ends], ends, strict=False)]


def _writable(path: Path) -> Path:
    """`path`, its folder made; AnimationError when it is not a .gif or cannot be made."""
    if path.suffix.lower() != ".gif":
        raise AnimationError(f"{path}: the animation is a GIF, give a name ending .gif")
    if path.is_dir():
        raise AnimationError(f"cannot write the animation to {path}: it is a folder")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise AnimationError(f"cannot write the animation to {path}: {err.strerror}") from None
    return path
