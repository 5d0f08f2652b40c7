"""The project's figures: the paper's figures 4-9, and the sensors' trajectories.

Every function takes plain arrays (maps are flat (C,) arrays, cell k = iy * cells_x + ix, NaN
where nothing is known) plus the GridSpec, writes one PNG and returns the list of paths it wrote,
so `coopsense reproduce` and `coopsense run` draw the same pictures from their own results.

Figures are built on `matplotlib.figure.Figure` directly rather than through pyplot: no global
figure registry to leak into (or to warn about after twenty figures), no GUI backend to select,
and saving a Figure renders with Agg. Panels that are meant to be compared share one value
range, so equal colours or heights mean equal numbers across panels.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle
from numpy.typing import NDArray

from coopsense.protocol.scenario import GridSpec

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

DPI = 110
# Unknown cells are shown in grey, apart from every colour a value can take.
_UNKNOWN = "0.8"
_FIELD_CMAP = colormaps["viridis"].with_extremes(bad=_UNKNOWN)
_ERROR_CMAP = colormaps["coolwarm"].with_extremes(bad=_UNKNOWN)
_CONF_CMAP = colormaps["magma"].with_extremes(bad=_UNKNOWN)


def map_image(grid: GridSpec, values: FloatArray) -> FloatArray:
    """A flat map as a (cells_y, cells_x) image, row iy, column ix."""
    return np.asarray(values, dtype=np.float64).reshape(grid.cells_y, grid.cells_x)


def _extent(grid: GridSpec) -> tuple[float, float, float, float]:
    """Image extent whose pixels are centred on the cell centres (which include the edges)."""
    hx, hy = grid.spacing
    return (
        grid.x_min - hx / 2,
        grid.x_max + hx / 2,
        grid.y_min - hy / 2,
        grid.y_max + hy / 2,
    )


def finite_range(arrays: Sequence[FloatArray]) -> tuple[float, float]:
    """min and max over the finite values of all arrays; (0, 1) if there are none."""
    flat = [np.ravel(np.asarray(a, dtype=np.float64)) for a in arrays]
    values = np.concatenate(flat) if flat else np.zeros(0)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return 0.0, 1.0
    lo, hi = float(values.min()), float(values.max())
    return (lo, hi) if hi > lo else (lo - 0.5, hi + 0.5)


def _symmetric_limit(arrays: Sequence[FloatArray]) -> float:
    """max |value| over the finite values, so error panels centre on zero; 1 if none."""
    lo, hi = finite_range(arrays)
    limit = max(abs(lo), abs(hi))
    return limit if limit > 0 else 1.0


def show_map(
    fig: Figure,
    ax: Any,
    grid: GridSpec,
    values: FloatArray,
    *,
    vmin: float,
    vmax: float,
    cmap: Any = _FIELD_CMAP,
    colorbar: bool = True,
) -> Any:
    """Draw a flat map on `ax` as an image over the area, on the colour range [vmin, vmax]
    (`cmap`: the field's by default, grey where unknown), with a colour bar when `colorbar`
    (default True); returns the image, whose data a caller may replace frame by frame."""
    im = ax.imshow(
        map_image(grid, values),
        origin="lower",
        extent=_extent(grid),
        vmin=vmin,
        vmax=vmax,
        cmap=cmap,
        interpolation="nearest",
    )
    ax.set_xlim(grid.x_min - grid.spacing[0] / 2, grid.x_max + grid.spacing[0] / 2)
    ax.set_ylim(grid.y_min - grid.spacing[1] / 2, grid.y_max + grid.spacing[1] / 2)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    if colorbar:
        fig.colorbar(im, ax=ax, shrink=0.85)
    return im


def include_points(ax: Any, points: FloatArray, pad: float = 0.3) -> None:
    """Widen the axes to show these (k, >= 2) points too: sensors may leave the area."""
    if len(points) == 0:
        return
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    xy = np.asarray(points)[:, :2]
    ax.set_xlim(min(x0, float(xy[:, 0].min()) - pad), max(x1, float(xy[:, 0].max()) + pad))
    ax.set_ylim(min(y0, float(xy[:, 1].min()) - pad), max(y1, float(xy[:, 1].max()) + pad))


def _save(fig: Figure, path: Path) -> list[Path]:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return [path]


def _grid_shape(panels: int, max_cols: int = 4) -> tuple[int, int]:
    cols = min(panels, max_cols)
    return math.ceil(panels / cols), cols


def truth_and_maps(
    path: Path,
    grid: GridSpec,
    truth: FloatArray,
    maps: Mapping[str, FloatArray],
    *,
    title: str = "Original and built maps of the field F (fig 5)",
) -> list[Path]:
    """Fig 5: the true field beside one or more built maps, all on the truth's colour scale."""
    panels = {"original field F": truth, **maps}
    vmin, vmax = finite_range(list(panels.values()))
    rows, cols = _grid_shape(len(panels))
    fig = Figure(figsize=(4.2 * cols, 3.8 * rows), layout="constrained")
    for k, (label, values) in enumerate(panels.items()):
        ax = fig.add_subplot(rows, cols, k + 1)
        show_map(fig, ax, grid, values, vmin=vmin, vmax=vmax)
        ax.set_title(label, fontsize=9)
    fig.suptitle(title)
    return _save(fig, path)


def flock_snapshots(
    path: Path,
    grid: GridSpec,
    trajectory: FloatArray,
    leader: FloatArray,
    snapshots: Sequence[tuple[int, FloatArray]],
    *,
    vrange: tuple[float, float] | None = None,
    title: str = "The flock building the map (fig 6)",
) -> list[Path]:
    """Fig 6: at a few ticks, the sensors and the leader's path so far over the partial map.

    `trajectory` is (T+1, n, dims) (row t: positions after t ticks), `leader` is (T, dims)
    (row t: the leader at the start of tick t), `snapshots` holds (t, map after t ticks).
    All snapshots share one colour range (`vrange`, or that of their finite values).
    """
    vmin, vmax = vrange if vrange is not None else finite_range([m for _, m in snapshots])
    rows, cols = _grid_shape(max(len(snapshots), 1))
    fig = Figure(figsize=(4.2 * cols, 3.8 * rows), layout="constrained")
    for k, (tick, partial) in enumerate(snapshots):
        ax = fig.add_subplot(rows, cols, k + 1)
        show_map(fig, ax, grid, partial, vmin=vmin, vmax=vmax, colorbar=k == len(snapshots) - 1)
        t = int(np.clip(tick, 0, len(trajectory) - 1))
        path_so_far = leader[: max(t, 1), :2]
        ax.plot(path_so_far[:, 0], path_so_far[:, 1], "-", color="red", lw=1.2, label="leader")
        q = trajectory[t, :, :2]
        ax.plot(q[:, 0], q[:, 1], "o", ms=3.5, mfc="white", mec="black", mew=0.7, label="sensors")
        include_points(ax, q)
        ax.set_title(f"tick {t}", fontsize=9)
        if k == 0:
            ax.legend(loc="upper left", fontsize=7, framealpha=0.8)
    fig.suptitle(title)
    return _save(fig, path)


def error_profiles(
    path: Path,
    grid: GridSpec,
    truth: FloatArray,
    maps: Mapping[str, FloatArray],
    *,
    title: str = "Error E^k - F^k at every cell (fig 7)",
) -> list[Path]:
    """Fig 7: the error of each map at every cell against the cell index, one panel per map.

    All panels share the y range. A cell the map holds no estimate of is drawn as a grey tick
    at the bottom and counted in the panel's title; it is not an error of zero.
    """
    errors = {label: np.asarray(m, dtype=np.float64) - truth for label, m in maps.items()}
    limit = 1.05 * _symmetric_limit(list(errors.values()))
    cells = np.arange(grid.n_cells)
    rows = max(len(errors), 1)
    fig = Figure(figsize=(9.0, 2.1 * rows + 0.6), layout="constrained")
    for k, (label, err) in enumerate(errors.items()):
        ax = fig.add_subplot(rows, 1, k + 1)
        unknown = np.isnan(err)
        ax.axhline(0.0, color="black", lw=0.6)
        ax.plot(cells[~unknown], err[~unknown], ".", ms=2.5, color="tab:blue")
        if unknown.any():
            ax.plot(cells[unknown], np.full(int(unknown.sum()), -0.95 * limit), "|", color=_UNKNOWN)
        rmse = float(np.sqrt(np.mean(err[~unknown] ** 2))) if (~unknown).any() else math.nan
        note = f", {int(unknown.sum())} cells unknown" if unknown.any() else ""
        ax.set_title(f"{label}  (RMSE over known cells {rmse:.4g}{note})", fontsize=9)
        ax.set_ylim(-limit, limit)
        ax.set_xlim(-0.5, grid.n_cells - 0.5)
        ax.set_ylabel("error")
    fig.axes[-1].set_xlabel("cell index k")
    fig.suptitle(title)
    return _save(fig, path)


def error_surfaces(
    path: Path,
    grid: GridSpec,
    truth: FloatArray,
    maps: Mapping[str, FloatArray],
    *,
    kind: Literal["surface", "heatmap"] = "surface",
    title: str = "Error E - F over the area (fig 8)",
) -> list[Path]:
    """Fig 8: each map's error over the area as 3-D surfaces (as the paper) or heat maps.

    One symmetric range for all panels. Unknown cells are grey in a heat map and left out of
    a surface (a hole).
    """
    errors = {label: np.asarray(m, dtype=np.float64) - truth for label, m in maps.items()}
    limit = _symmetric_limit(list(errors.values()))
    rows, cols = _grid_shape(max(len(errors), 1), max_cols=2 if kind == "surface" else 4)
    fig = Figure(figsize=(4.6 * cols, 4.0 * rows), layout="constrained")
    xs = np.linspace(grid.x_min, grid.x_max, grid.cells_x)
    ys = np.linspace(grid.y_min, grid.y_max, grid.cells_y)
    gx, gy = np.meshgrid(xs, ys)
    for k, (label, err) in enumerate(errors.items()):
        if kind == "surface":
            ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
            # A masked array leaves unknown cells out of the surface rather than at zero.
            surf = ax.plot_surface(
                gx,
                gy,
                np.ma.masked_invalid(map_image(grid, err)),
                cmap=_ERROR_CMAP,
                vmin=-limit,
                vmax=limit,
                rstride=1,
                cstride=1,
                linewidth=0,
                antialiased=False,
            )
            ax.set_zlim(-limit, limit)
            ax.set_xlabel("x")
            ax.set_ylabel("y")
            ax.set_zlabel("error")
            fig.colorbar(surf, ax=ax, shrink=0.6)
        else:
            ax = fig.add_subplot(rows, cols, k + 1)
            show_map(fig, ax, grid, err, vmin=-limit, vmax=limit, cmap=_ERROR_CMAP)
        ax.set_title(label, fontsize=9)
    fig.suptitle(title)
    return _save(fig, path)


def confidence_maps(
    path: Path,
    grid: GridSpec,
    confidences: Mapping[str, FloatArray],
    *,
    title: str = "Confidence: the sum of the weights at each cell (fig 9)",
) -> list[Path]:
    """Fig 9: confidence maps. Each panel has its own colour bar: the filters' weights are in
    different units (CF2 averages of w_ii, inverse variances), so they are not compared by
    colour. A cell with zero confidence is unknown and drawn grey."""
    rows, cols = _grid_shape(max(len(confidences), 1))
    fig = Figure(figsize=(4.2 * cols, 3.8 * rows), layout="constrained")
    for k, (label, conf) in enumerate(confidences.items()):
        ax = fig.add_subplot(rows, cols, k + 1)
        values = np.where(np.asarray(conf) > 0, conf, np.nan)
        vmin, vmax = finite_range([values])
        show_map(fig, ax, grid, values, vmin=vmin, vmax=vmax, cmap=_CONF_CMAP)
        ax.set_title(label, fontsize=9)
    fig.suptitle(title)
    return _save(fig, path)


def trajectories(
    path: Path,
    grid: GridSpec,
    truth: FloatArray,
    trajectory: FloatArray,
    leader: FloatArray,
    *,
    title: str = "Trajectories of all sensors over the field",
) -> list[Path]:
    """Every sensor's path (start: circle, end: square) and the leader's, over the truth."""
    fig = Figure(figsize=(6.4, 5.6), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    vmin, vmax = finite_range([truth])
    show_map(fig, ax, grid, truth, vmin=vmin, vmax=vmax)
    xy = trajectory[:, :, :2]
    for i in range(xy.shape[1]):
        ax.plot(xy[:, i, 0], xy[:, i, 1], "-", lw=0.5, color="white", alpha=0.7)
    ax.plot(xy[0, :, 0], xy[0, :, 1], "o", ms=3, color="white", mec="black", mew=0.5)
    ax.plot(xy[-1, :, 0], xy[-1, :, 1], "s", ms=3, color="white", mec="black", mew=0.5)
    include_points(ax, xy.reshape(-1, 2))
    if len(leader):
        ax.plot(leader[:, 0], leader[:, 1], "--", lw=1.0, color="red", label="leader")
        ax.legend(loc="upper left", fontsize=8, framealpha=0.8)
    ax.set_title(title)
    return _save(fig, path)


def consensus_convergence(
    path: Path,
    grid: GridSpec,
    positions: FloatArray,
    cell: FloatArray,
    comm_range: float,
    sensing_range: float,
    histories: Mapping[str, FloatArray],
    limits: Mapping[str, float],
    errors: Mapping[str, FloatArray],
    *,
    truth: float | None = None,
    title: str = (
        "CF1 at one cell: convergence per sensor (fig 4); dashed: the filter's limit, "
        "pink dotted: the true F^k"
    ),
) -> list[Path]:
    """Fig 4: the sensors around one cell, each filter's estimates per sensor, and its error.

    `positions` (n, 2) and `cell` (2,) place the sensors and the cell (drawn as a square one
    grid cell wide). `histories[name]` is (iterations + 1, n), the estimate of every sensor
    after each iteration, drawn with its limit dashed; all those panels share one y range.
    `errors[name]` is max_i |x_i(l) - limit| for l = 0, 1, ... (any length), drawn on log
    axes in the last panel, which is where iterations-to-converge is read. `truth`, if given,
    is F^k, drawn dotted.
    """
    panels = 2 + len(histories)
    rows, cols = _grid_shape(panels, max_cols=3)
    fig = Figure(figsize=(4.6 * cols, 3.9 * rows), layout="constrained")
    ax = fig.add_subplot(rows, cols, 1)
    _draw_around_cell(ax, grid, positions, cell, comm_range, sensing_range)
    extra = [np.asarray([truth])] if truth is not None else []
    lo, hi = finite_range([*histories.values(), *extra])
    pad = 0.05 * (hi - lo)
    for k, (name, hist) in enumerate(histories.items()):
        ax = fig.add_subplot(rows, cols, k + 2)
        _draw_history(ax, name, hist, limits.get(name), truth, (lo - pad, hi + pad))
        if k == 0:
            ax.legend(fontsize=6, ncol=2, loc="upper right", title="sensor", title_fontsize=6)
    _draw_errors(fig.add_subplot(rows, cols, panels), errors)
    fig.suptitle(title)
    return _save(fig, path)


def _draw_around_cell(
    ax: Any,
    grid: GridSpec,
    positions: FloatArray,
    cell: FloatArray,
    comm_range: float,
    sensing_range: float,
) -> None:
    """Fig 4's first panel: the sensors, their links and the cell (pink) with its sensing
    disc, over the disc's extent."""
    n = len(positions)
    for i in range(n):
        for j in range(i + 1, n):
            if np.linalg.norm(positions[i] - positions[j]) <= comm_range:
                ax.plot(*zip(positions[i], positions[j], strict=True), "-", color="0.6", lw=0.7)
    hx, hy = grid.spacing
    ax.add_patch(Rectangle((cell[0] - hx / 2, cell[1] - hy / 2), hx, hy, color="hotpink"))
    ax.add_patch(Circle((cell[0], cell[1]), sensing_range, fill=False, ls=":", color="hotpink"))
    ax.plot(positions[:, 0], positions[:, 1], "o", ms=6, color="tab:blue")
    for i, (x, y) in enumerate(positions):
        ax.annotate(str(i), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_aspect("equal")
    reach = sensing_range * 1.05
    ax.set_xlim(cell[0] - reach, cell[0] + reach)
    ax.set_ylim(cell[1] - reach, cell[1] + reach)
    ax.set_title(f"{n} sensors, links within r = {comm_range:g}, cell k (pink)", fontsize=9)


def _draw_history(
    ax: Any,
    name: str,
    hist: FloatArray,
    limit: float | None,
    truth: float | None,
    ylim: tuple[float, float],
) -> None:
    """One filter's panel of fig 4: every sensor's estimate per iteration, the filter's
    `limit` dashed, the `truth` dotted."""
    steps = np.arange(len(hist))
    for i in range(hist.shape[1]):
        ax.plot(steps, hist[:, i], "-", lw=1.0, label=str(i))
    if limit is not None and math.isfinite(limit):
        ax.axhline(limit, color="black", ls="--", lw=0.8)
    if truth is not None:
        ax.axhline(truth, color="hotpink", ls=":", lw=1.2)
    ax.set_ylim(*ylim)
    ax.set_xlabel("iteration l")
    ax.set_ylabel("x_i(l)")
    ax.set_title(name, fontsize=9)


def _draw_errors(ax: Any, errors: Mapping[str, FloatArray]) -> None:
    """Fig 4's last panel: each filter's distance to its limit, on log axes."""
    for name, err in errors.items():
        positive = np.asarray(err) > 0
        ax.loglog(np.arange(1, len(err) + 1)[positive], np.asarray(err)[positive], label=name)
    ax.axhline(1e-3, color="black", ls=":", lw=0.8)
    ax.set_xlabel("iteration l + 1")
    ax.set_ylabel("max_i |x_i(l) - limit|")
    ax.set_title("distance to each filter's limit", fontsize=9)
    ax.legend(fontsize=7)


def sensor_map(
    grid: GridSpec, estimate: FloatArray, confidence: FloatArray, variant: str, title: str
) -> Figure:
    """Two panels: the estimate (grey where unknown) and its confidence (grey where zero)."""
    fig = Figure(figsize=(8.6, 3.9), layout="constrained")
    ax = fig.add_subplot(1, 2, 1)
    vmin, vmax = finite_range([estimate])
    show_map(fig, ax, grid, estimate, vmin=vmin, vmax=vmax)
    ax.set_title(f"estimate ({variant})", fontsize=9)
    ax = fig.add_subplot(1, 2, 2)
    conf = np.where(confidence > 0, confidence, np.nan)
    vmin, vmax = finite_range([conf])
    show_map(fig, ax, grid, conf, vmin=vmin, vmax=vmax, cmap=_CONF_CMAP)
    ax.set_title("confidence", fontsize=9)
    fig.suptitle(title)
    return fig
