"""Every figure function writes a PNG, from plain arrays, including unknown (NaN) cells; the
maps, the errors and the trajectories are read back from the PNG where they must be drawn."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
import pytest
from matplotlib import colormaps
from matplotlib.figure import Figure
from numpy.typing import NDArray
from PIL import Image

from coopsense.broker_sim.field import cell_centres
from coopsense.cli.reports import figures
from coopsense.protocol.scenario import GridSpec

FloatArray = NDArray[np.float64]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# Not square, so a map reshaped the wrong way round fails rather than looking plausible.
GRID = GridSpec(x_min=-3.0, x_max=3.0, y_min=-2.0, y_max=2.0, cells_x=7, cells_y=5)


def _truth() -> FloatArray:
    c = cell_centres(GRID)
    return np.asarray(np.exp(-0.5 * np.sum(c**2, axis=1)), dtype=np.float64)


def _maps() -> dict[str, FloatArray]:
    rng = np.random.default_rng(1)
    truth = _truth()
    partial = truth + 0.1 * rng.standard_normal(GRID.n_cells)
    partial[:5] = np.nan  # cells this sensor never estimated
    return {"noisy": truth + 0.05 * rng.standard_normal(GRID.n_cells), "partial": partial}


def _flight(ticks: int = 30, n: int = 4, dims: int = 2) -> tuple[FloatArray, FloatArray]:
    t = np.linspace(0.0, 1.0, ticks + 1)
    leader = np.zeros((ticks, dims))
    leader[:, 0] = -2.5 + 5.0 * t[:-1]
    offsets = np.zeros((n, dims))
    offsets[:, 1] = np.linspace(-0.5, 0.5, n)
    traj = np.zeros((ticks + 1, n, dims))
    traj[:, :, 0] = (-2.5 + 5.0 * t)[:, None]
    traj += offsets[None]
    return traj, leader


def _assert_png(written: list[Path], path: Path) -> None:
    assert written == [path]
    data = path.read_bytes()
    assert data.startswith(PNG_MAGIC)
    assert len(data) > 5000


def test_image_puts_x_along_columns_and_y_along_rows() -> None:
    c = cell_centres(GRID)
    img_x = figures.map_image(GRID, c[:, 0])
    img_y = figures.map_image(GRID, c[:, 1])
    assert img_x.shape == (GRID.cells_y, GRID.cells_x)
    assert np.allclose(img_x[0], np.linspace(GRID.x_min, GRID.x_max, GRID.cells_x))
    assert np.allclose(img_y[:, 0], np.linspace(GRID.y_min, GRID.y_max, GRID.cells_y))


def test_truth_and_maps(tmp_path: Path) -> None:
    path = tmp_path / "nested" / "fig5.png"
    _assert_png(figures.truth_and_maps(path, GRID, _truth(), _maps()), path)


@pytest.mark.parametrize("dims", [2, 3])
def test_flock_snapshots(tmp_path: Path, dims: int) -> None:
    traj, leader = _flight(dims=dims)
    partial = _maps()["partial"]
    path = tmp_path / "fig6.png"
    written = figures.flock_snapshots(path, GRID, traj, leader, [(1, partial), (30, partial)])
    _assert_png(written, path)


def test_error_profiles(tmp_path: Path) -> None:
    path = tmp_path / "fig7.png"
    _assert_png(figures.error_profiles(path, GRID, _truth(), _maps()), path)


@pytest.mark.parametrize("kind", ["surface", "heatmap"])
def test_error_surfaces(tmp_path: Path, kind: Literal["surface", "heatmap"]) -> None:
    path = tmp_path / f"fig8_{kind}.png"
    written = figures.error_surfaces(path, GRID, _truth(), _maps(), kind=kind)
    _assert_png(written, path)


def test_confidence_maps(tmp_path: Path) -> None:
    conf = np.linspace(0.0, 5.0, GRID.n_cells)  # the first cell has none: drawn as unknown
    path = tmp_path / "fig9.png"
    written = figures.confidence_maps(path, GRID, {"a": conf, "b": 1000 * conf})
    _assert_png(written, path)


def test_trajectories(tmp_path: Path) -> None:
    traj, leader = _flight()
    path = tmp_path / "traj.png"
    _assert_png(figures.trajectories(path, GRID, _truth(), traj, leader), path)


def test_consensus_convergence(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    positions = rng.uniform(-1.0, 1.0, size=(5, 2))
    history = np.cumsum(rng.standard_normal((11, 5)), axis=0)
    errors = {"a": np.geomspace(1.0, 1e-4, 50), "b": np.r_[np.geomspace(1.0, 1e-6, 9), 0.0]}
    path = tmp_path / "fig4.png"
    written = figures.consensus_convergence(
        path,
        GRID,
        positions,
        np.zeros(2),
        1.2,
        2.0,
        {"a": history, "b": history[::-1]},
        {"a": 0.5, "b": float("nan")},
        errors,
        truth=0.4,
    )
    _assert_png(written, path)


def test_all_nan_map_still_draws(tmp_path: Path) -> None:
    """A sensor that knows nothing yet (an early snapshot) must not break a figure."""
    empty = np.full(GRID.n_cells, np.nan)
    path = tmp_path / "empty.png"
    _assert_png(figures.error_profiles(path, GRID, _truth(), {"empty": empty}), path)


# -- reading a figure back ---------------------------------------------------------------------


@pytest.fixture
def drawn(monkeypatch: pytest.MonkeyPatch) -> list[Figure]:
    """The figures the functions save, as they save them (to find their panels' axes)."""
    saved: list[Figure] = []
    real = figures._save

    def save(fig: Figure, path: Path) -> list[Path]:
        written = real(fig, path)
        saved.append(fig)
        return written

    monkeypatch.setattr(figures, "_save", save)
    return saved


def panel(fig: Figure, title: str) -> Any:
    """The axes whose title is `title` (one of them)."""
    (ax,) = [ax for ax in fig.axes if ax.get_title() == title]
    return ax


def colour_at(path: Path, fig: Figure, ax: Any, x: float, y: float) -> tuple[int, ...]:
    """The RGB of the PNG at data point (x, y) of `ax`: the axes' transform in the figure's
    display pixels, scaled to the dpi the PNG was saved at, rows counted from the top."""
    px, py = ax.transData.transform((x, y)) * (figures.DPI / fig.dpi)
    with Image.open(path) as img:
        pixels = img.convert("RGB")
        got = pixels.getpixel((int(px), int(pixels.height - py)))
    assert isinstance(got, tuple)
    return got


def rgb(colour: Any) -> tuple[int, ...]:
    return tuple(round(255 * c) for c in colour[:3])


def near(got: tuple[int, ...], want: tuple[int, ...], within: int = 6) -> bool:
    return all(abs(g - w) <= within for g, w in zip(got, want, strict=True))


# A field whose one peak is off-centre, at (2, 1), and lowest in the far corner (-3, -2).
PEAK, LOW = (2.0, 1.0), (-3.0, -2.0)


def _peaked() -> FloatArray:
    c = cell_centres(GRID)
    return np.asarray(-np.hypot(c[:, 0] - PEAK[0], c[:, 1] - PEAK[1]), dtype=np.float64)


def test_truth_and_maps_draws_each_maps_extremes_where_they_are(
    tmp_path: Path, drawn: list[Figure]
) -> None:
    truth = _peaked()
    partial = truth.copy()
    unknown = int(np.flatnonzero((cell_centres(GRID) == (0.0, 0.0)).all(axis=1))[0])
    partial[unknown] = np.nan  # the cell at (0, 0): grey
    path = tmp_path / "fig5.png"
    figures.truth_and_maps(path, GRID, truth, {"built": partial})
    (fig,) = drawn
    top, bottom = rgb(colormaps["viridis"](1.0)), rgb(colormaps["viridis"](0.0))
    for title in ("original field F", "built"):
        ax = panel(fig, title)
        assert near(colour_at(path, fig, ax, *PEAK), top), title
        assert near(colour_at(path, fig, ax, *LOW), bottom), title
        assert not near(colour_at(path, fig, ax, -PEAK[0], -PEAK[1]), top), title
    grey = colour_at(path, fig, panel(fig, "built"), 0.0, 0.0)
    assert near(grey, (204, 204, 204)), grey  # matplotlib's "0.8"


def test_the_error_figures_draw_the_largest_error_at_its_cell(
    tmp_path: Path, drawn: list[Figure]
) -> None:
    truth = _peaked()
    c = cell_centres(GRID)
    worst = int(np.flatnonzero((c == PEAK).all(axis=1))[0])
    built = truth + 0.01 * np.cos(np.arange(GRID.n_cells))  # small errors everywhere
    built[worst] = truth[worst] + 1.0  # and one large one, at the peak
    maps = {"built": built}
    profiles, surfaces = tmp_path / "fig7.png", tmp_path / "fig8.png"
    figures.error_profiles(profiles, GRID, truth, maps)
    figures.error_surfaces(surfaces, GRID, truth, maps, kind="heatmap")
    fig7, fig8 = drawn
    # fig 7: the dot of cell `worst` at its error, against the cell index
    ax = fig7.axes[0]
    blue = rgb((0.12156862745098039, 0.4666666666666667, 0.7058823529411765))  # tab:blue
    assert near(colour_at(profiles, fig7, ax, worst, 1.0), blue, within=40)
    assert not near(colour_at(profiles, fig7, ax, worst, -1.0), blue, within=40)
    # fig 8: the cell at the peak is the hottest of the heat map, the rest near its middle
    ax = panel(fig8, "built")
    hot, middle = rgb(colormaps["coolwarm"](1.0)), rgb(colormaps["coolwarm"](0.5))
    assert near(colour_at(surfaces, fig8, ax, *PEAK), hot)
    assert near(colour_at(surfaces, fig8, ax, *LOW), middle, within=12)


def test_trajectories_show_every_sensor_where_it_went_even_off_the_area(
    tmp_path: Path, drawn: list[Figure]
) -> None:
    traj, leader = _flight()
    traj[-1, 0] = (4.5, 2.8)  # sensor 0 ends beyond the area's corner (3, 2)
    path = tmp_path / "traj.png"
    figures.trajectories(path, GRID, _peaked(), traj, leader)
    (fig,) = drawn
    ax = fig.axes[0]
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    xy = traj.reshape(-1, 2)
    assert x0 <= xy[:, 0].min()
    assert xy[:, 0].max() <= x1
    assert y0 <= xy[:, 1].min()
    assert xy[:, 1].max() <= y1
    for x, y in (*traj[0], *traj[-1]):  # each start (circle) and end (square) marker: white
        assert near(colour_at(path, fig, ax, x, y), (255, 255, 255), within=30), (x, y)
