"""Every figure function writes a PNG, from plain arrays, including unknown (NaN) cells."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import pytest
from numpy.typing import NDArray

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
