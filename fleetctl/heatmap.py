"""``heatmap.png``: how often each part of the scan zone is seen, with the plan drawn over it.

Pass counts come from ``plan.coverage`` (one cell per grid cell, ENU metres, north up): a
cold→warm colormap from blue (1 pass) to red (many), cells of P never seen in a colour of their
own (the colorbar's "0" end), cells outside P transparent. Over it: the area outline, the
subregions outlined and numbered in visit order (1 = first), no-fly zones hatched, each
vehicle's route as a thin line in its own colour (legend: vehicle id and recipe), and home.

Rendering uses matplotlib's Agg canvas directly (``FigureCanvasAgg``: no pyplot state, no
display, the process-wide backend is left alone); very large grids are reduced block-wise
before drawing, keeping every gap visible.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib import colormaps, patheffects
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import BoundaryNorm, ListedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.patches import PathPatch
from matplotlib.path import Path as MplPath
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from mission.model import Plan

__all__ = ["MAX_IMAGE_CELLS", "NEVER_SEEN_COLOUR", "render_heatmap"]

MAX_IMAGE_CELLS = 1600
"""Largest grid side drawn as is; bigger grids are reduced block-wise to at most this."""
NEVER_SEEN_COLOUR = "#1a1a1a"
"""Cells of P that no pass covers (near black: distinct from every colormap colour)."""
NO_FLY_COLOUR = "#c0392b"
AREA_COLOUR = "#333333"
DPI = 110


def _polygons(geom: BaseGeometry | None) -> list[Polygon]:
    if geom is None or geom.is_empty:
        return []
    if isinstance(geom, Polygon):
        return [geom]
    if isinstance(geom, MultiPolygon):
        return list(geom.geoms)
    return [g for part in getattr(geom, "geoms", []) for g in _polygons(part)]


def _polygon_path(poly: Polygon) -> MplPath:
    """A compound matplotlib path of a polygon with its holes."""
    verts: list[np.ndarray] = []
    codes: list[np.ndarray] = []
    for ring in [poly.exterior, *poly.interiors]:
        xy = np.asarray(ring.coords)
        if len(xy) < 3:
            continue
        c = np.full(len(xy), MplPath.LINETO, dtype=MplPath.code_type)
        c[0] = MplPath.MOVETO
        c[-1] = MplPath.CLOSEPOLY
        verts.append(xy)
        codes.append(c)
    return MplPath(np.concatenate(verts), np.concatenate(codes))


def _reduce(counts: np.ndarray, inside: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Block-reduce a big grid to at most MAX_IMAGE_CELLS per side: a block shows its largest
    pass count, or 0 if any of its cells in P is never seen (gaps must stay visible)."""
    rows, cols = counts.shape
    k = max(1, math.ceil(max(rows, cols) / MAX_IMAGE_CELLS))
    if k == 1:
        return counts, inside, 1
    pr, pc = (-rows) % k, (-cols) % k
    c = np.pad(counts, ((0, pr), (0, pc)), constant_values=0)
    m = np.pad(inside, ((0, pr), (0, pc)), constant_values=False)
    shape = (c.shape[0] // k, k, c.shape[1] // k, k)
    c4 = c.reshape(shape)
    m4 = m.reshape(shape)
    big = np.where(m4, c4, 0).max(axis=(1, 3))
    low = np.where(m4, c4, np.iinfo(np.int64).max).min(axis=(1, 3))
    block_inside = m4.any(axis=(1, 3))
    reduced = np.where(low == 0, 0, big)
    return reduced, block_inside, k


def _route_colours(n: int) -> list[tuple[float, float, float, float]]:
    if n <= 10:
        cmap = colormaps["tab10"]
        return [cmap(i) for i in range(n)]
    if n <= 20:
        cmap = colormaps["tab20"]
        return [cmap(i) for i in range(n)]
    cmap = colormaps["hsv"]
    return [cmap(i / n) for i in range(n)]


def _fmt_duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "never"
    m, s = divmod(round(seconds), 60)
    return f"{seconds:.0f} s ({m}:{s:02d})"


def render_heatmap(plan: Plan, path: Path, measured_time_s: float | None = None) -> None:
    """Draw the plan's pass-count heatmap with subregions, no-fly zones, routes and home into
    a PNG at ``path``. With ``measured_time_s`` (after a flight, ``plan.coverage`` holding the
    measured pass counts) the title gives the measured time next to the predicted one."""
    cov = plan.coverage
    counts = np.asarray(cov.pass_count).astype(np.int64, copy=False)
    inside = np.asarray(cov.inside, dtype=bool)
    rows, cols = counts.shape
    extent = (
        cov.x0_m,
        cov.x0_m + cols * cov.cell_m,
        cov.y0_m,
        cov.y0_m + rows * cov.cell_m,
    )
    shown, shown_inside, _ = _reduce(counts, inside)
    max_count = int(shown[shown_inside].max()) if shown_inside.any() else 1
    max_count = max(max_count, 2)  # at least two colours: 1 pass is blue even if all are 1

    n_vehicles = len(plan.vehicles)
    legend_rows = math.ceil((n_vehicles + 2) / (5 if n_vehicles > 8 else 4))
    fig = Figure(figsize=(10.0, 8.0 + 0.18 * legend_rows), dpi=DPI)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)

    # Pass counts: masked outside P (transparent), 0 = "under" colour (never seen).
    # RdYlBu reversed, without its darkest ends so that the routes stay readable on top.
    base = colormaps["RdYlBu_r"](np.linspace(0.06, 0.94, 256))
    cmap = ListedColormap(base, name="passes").with_extremes(
        under=NEVER_SEEN_COLOUR, bad=(0, 0, 0, 0)
    )
    if max_count <= 12:
        norm: Normalize = BoundaryNorm(np.arange(0.5, max_count + 1.5), cmap.N)
    else:
        norm = Normalize(vmin=0.5, vmax=max_count + 0.5)
    if shown.size:
        image = np.ma.masked_array(shown.astype(float), mask=~shown_inside)
        im = ax.imshow(
            image,
            origin="lower",
            extent=extent,
            cmap=cmap,
            norm=norm,
            interpolation="nearest",
            alpha=0.85,
            rasterized=True,
            zorder=1,
        )
        cbar = fig.colorbar(im, ax=ax, extend="min", shrink=0.8, pad=0.02)
        cbar.set_label("passes (dark end: never seen)")
        if max_count <= 12:
            cbar.set_ticks(np.arange(1, max_count + 1))

    area = plan.area
    for poly in _polygons(area.boundary_en):
        ax.add_patch(
            PathPatch(
                _polygon_path(poly),
                facecolor="none",
                edgecolor=AREA_COLOUR,
                linewidth=1.4,
                zorder=3,
            )
        )
    for i, zone in enumerate(_polygons(area.no_fly_en)):
        ax.add_patch(
            PathPatch(
                _polygon_path(zone),
                facecolor=(0.75, 0.22, 0.17, 0.12),
                edgecolor=NO_FLY_COLOUR,
                hatch="///",
                linewidth=1.2,
                zorder=4,
                label="no-fly zone" if i == 0 else None,
            )
        )

    for sub in plan.subregions:
        for poly in _polygons(sub.polygon_en):
            ax.add_patch(
                PathPatch(
                    _polygon_path(poly),
                    facecolor="none",
                    edgecolor="black",
                    linewidth=0.9,
                    linestyle="--",
                    zorder=5,
                )
            )
        if not sub.polygon_en.is_empty:
            rp = sub.polygon_en.representative_point()
            ax.text(
                rp.x,
                rp.y,
                str(sub.order + 1),
                ha="center",
                va="center",
                fontsize=11,
                fontweight="bold",
                color="black",
                zorder=8,
                bbox={"boxstyle": "circle,pad=0.25", "facecolor": "white", "alpha": 0.85},
            )

    lw = 0.9 if n_vehicles <= 10 else 0.6
    halo = [patheffects.withStroke(linewidth=lw + 1.2, foreground="white", alpha=0.7)]
    for colour, vp in zip(_route_colours(n_vehicles), plan.vehicles, strict=True):
        pts = vp.route.points_en
        if len(pts) == 0:
            continue
        ax.plot(
            pts[:, 0],
            pts[:, 1],
            color=colour,
            linewidth=lw,
            alpha=0.95,
            zorder=6,
            path_effects=halo,
            label=f"{vp.vehicle.id} ({vp.vehicle.recipe_name})",
        )

    hx, hy = area.frame.to_en(plan.fleet.home_lon_deg, plan.fleet.home_lat_deg)
    ax.plot(
        [float(np.reshape(hx, -1)[0])],
        [float(np.reshape(hy, -1)[0])],
        marker="*",
        markersize=14,
        color="gold",
        markeredgecolor="black",
        linestyle="none",
        zorder=9,
        label="home",
    )

    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    predicted = _fmt_duration(plan.predicted_mission_time_s)
    if measured_time_s is None:
        title = (
            f"strategy {plan.strategy} · coverage {100.0 * cov.coverage:.2f} % · "
            f"predicted mission time {predicted}"
        )
    else:
        title = (
            f"flown · measured coverage {100.0 * cov.coverage:.2f} % · mission time "
            f"{_fmt_duration(measured_time_s)} (predicted {predicted})"
        )
    ax.set_title(title, fontsize=11)
    ax.grid(True, linewidth=0.3, alpha=0.5, zorder=0)

    # Below the axes: never hides the map, and "best" placement is slow with long routes.
    ax.legend(
        loc="upper center",
        bbox_to_anchor=(0.5, -0.08),
        ncol=5 if n_vehicles > 8 else 4,
        fontsize=6 if n_vehicles > 20 else 8,
        framealpha=0.85,
        handlelength=1.5,
        columnspacing=1.0,
    )
    fig.savefig(Path(path), dpi=DPI, bbox_inches="tight")
