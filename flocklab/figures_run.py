"""The figures of one run, after the paper's figures of the 7-robot experiment (Figs. 3 to 5):
the plane with the robots' paths from start to end, the final lattice edges, the rendez-vous point
and the obstacles (``trajectories``), and E/d^2, delta and the number of components over time
(``metrics``). A 3-D run is drawn in its xy projection, and says so in the title.

The figures are drawn from a :class:`flocklab.run_trace.RunTrace`, the same whether it was gathered
live or read from a run log. Each plotted artist carries a ``gid`` naming what it shows
(``paths``, ``start``, ``end``, ``edges``, ``rendezvous``, ``obstacle``, ``clearance``,
``energy_normalized``, ``threshold``, ``delta``, ``components``), so tests and notebooks can find
the data in the figure. World frame, metres, seconds.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from flocklab.figure_files import new_figure, save_figures
from flocklab.run_trace import RunTrace

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

RUN_FIGURES = ("trajectories", "metrics")
"""Names (file stems) of a run's figures."""

_FEW = 30
"""Up to this many robots, the trajectory figure is drawn as the paper's (dark edges over the paths)."""

_RASTER_ABOVE = 2000
"""Collections of more items than this are rasterised in the SVG (a vector file of 100 000 dots
is tens of megabytes and slow to open)."""


def run_figures(trace: RunTrace) -> dict[str, Figure]:
    """The run's figures by name (:data:`RUN_FIGURES`), not yet written."""
    return {"trajectories": trajectories_figure(trace), "metrics": metrics_figure(trace)}


def plot_run(trace: RunTrace, out_dir: str | Path, *, force: bool = False) -> list[Path]:
    """Write the run's figures to ``out_dir`` as PNG and SVG; returns the files written.

    Raises
    ------
    FileExistsError
        A figure file exists and ``force`` is false (nothing is written then).
    """
    return save_figures(run_figures(trace), out_dir, force=force)


def _robot_colours(k: int) -> np.ndarray:
    from matplotlib import colormaps

    if k <= 10:
        return colormaps["tab10"](np.arange(k))
    return colormaps["viridis"](np.linspace(0.0, 0.95, k))


def _first_finite(paths: np.ndarray) -> np.ndarray:
    """``(K, 2)`` the first position of each path that is not NaN (NaN when none is)."""
    seen = np.isfinite(paths[..., 0])
    first = np.argmax(seen, axis=0)
    out = paths[first, np.arange(paths.shape[1])]
    out[~seen.any(axis=0)] = np.nan
    return out


def trajectories_figure(trace: RunTrace) -> Figure:
    """Paths (xy) from start (open circles) to end (dots), final edges, rendez-vous point, obstacles."""
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle

    fig = new_figure(7.0, 7.5)
    ax = fig.add_subplot()
    n, k = trace.n_robots, len(trace.path_ids)
    few = n <= _FEW
    # Of a few robots, the paper's picture: dark edges and end dots over the paths. Of many, the
    # edges and end positions are the ground, light and thin, under the paths drawn.
    edge_width, end_size = (1.5, 30) if few else (0.6, 6) if n <= _RASTER_ABOVE else (0.2, 0.5)

    for c, rad, clear in zip(trace.obstacle_centres, trace.obstacle_radii, trace.obstacle_clearances, strict=True):
        first = not any(p.get_gid() == "obstacle" for p in ax.patches)
        ax.add_patch(Circle((c[0], c[1]), rad, facecolor="0.55", edgecolor="0.3", zorder=1, gid="obstacle",
                            label="obstacle" if first else None))
        ax.add_patch(Circle((c[0], c[1]), clear, fill=False, edgecolor="0.3", linestyle="--", zorder=1,
                            gid="clearance", label="obstacle clearance" if first else None))

    xy = trace.paths[..., :2]
    colours = _robot_colours(k)
    if k == n:
        path_label = f"paths of the {n} robots"
    else:
        path_label = f"paths of {k} of {n} robots (evenly spaced ids)"
    paths = LineCollection([xy[:, j] for j in range(k)], colors=colours, linewidths=1.2 if few else 0.8,
                           alpha=0.9, zorder=2 if few else 4, gid="paths", label=path_label,
                           rasterized=k * len(trace.t) > 200_000)
    ax.add_collection(paths)

    # The edges are one line broken by NaN between them, not a collection of segments: matplotlib
    # builds one Path per segment, 4 s for the 190 000 edges of 100 000 robots.
    ends = trace.final_positions[:, :2][trace.final_edges]  # (E, 2 ends, 2)
    broken = np.concatenate([ends, np.full((len(ends), 1, 2), np.nan)], axis=1).reshape(-1, 2)
    ax.plot(broken[:, 0], broken[:, 1], color="0.15" if few else "0.72", linewidth=edge_width,
            zorder=3 if few else 1.5, gid="edges", label=f"final edges (pairs within r = {trace.r:g} m)",
            rasterized=len(ends) > _RASTER_ABOVE)

    start = _first_finite(xy)
    ax.scatter(start[:, 0], start[:, 1], s=36 if few else 8, facecolors="white", edgecolors=colours,
               linewidths=1.2, zorder=4.5, gid="start", label="start" if k == n else f"start ({k} robots)")
    end = trace.final_positions[:, :2]
    ax.scatter(end[:, 0], end[:, 1], s=end_size, c="k" if few else "0.45", zorder=5 if few else 1.6, gid="end",
               label="end" if k == n else f"end (all {n} robots)", rasterized=n > _RASTER_ABOVE, linewidths=0)

    if trace.rendezvous is not None:
        rv = trace.rendezvous[:, :2]
        if len(rv) > 1 and np.any(rv != rv[0]):
            ax.plot(rv[:, 0], rv[:, 1], color="goldenrod", linestyle=":", linewidth=1.5, zorder=5,
                    gid="rendezvous_path", label="rendez-vous point's path")
        ax.plot(rv[-1:, 0], rv[-1:, 1], marker="*", markersize=16, color="gold", markeredgecolor="darkgoldenrod",
                linestyle="none", zorder=6, gid="rendezvous", label="rendez-vous point (end)")

    ax.set_aspect("equal", adjustable="box")
    ax.margins(0.06)  # markers at the edge (the rendez-vous star, an end dot) stay whole
    ax.autoscale_view()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(trace.title + (f"\n(paths of {k} of the {n} robots drawn)" if trace.subsampled else ""))
    ax.grid(True, linewidth=0.4, alpha=0.5)
    fig.legend(loc="outside lower center", ncols=2, fontsize="small", frameon=False)
    return fig


def metrics_figure(trace: RunTrace) -> Figure:
    """E/d^2 (log scale), delta (m) and the number of r-graph components against time (s)."""
    fig = new_figure(8.0, 7.0)
    axes: list[Axes] = list(fig.subplots(3, 1, sharex=True))
    t = trace.metric_t
    e_ax, d_ax, c_ax = axes

    e_ax.plot(t, trace.energy_normalized, color="tab:blue", gid="energy_normalized", label="E / d^2")
    if np.any(trace.energy_normalized > 0):
        e_ax.set_yscale("log", nonpositive="mask")
    if trace.convergence_threshold is not None:
        e_ax.axhline(trace.convergence_threshold, color="tab:red", linestyle="--", linewidth=1, gid="threshold",
                     label=f"convergence threshold {trace.convergence_threshold:g}")
    e_ax.set_ylabel("E / d^2 (1)")
    e_ax.set_title(f"{trace.title}\ndeviation energy, lattice tolerance and connectivity (all {trace.n_robots} robots)")

    d_ax.plot(t, trace.delta, color="tab:green", gid="delta", label="delta")
    d_ax.set_ylabel("delta (m)")

    c_ax.step(t, trace.components, where="post", color="tab:purple", gid="components", label="components")
    c_ax.set_ylabel("components")
    c_ax.set_xlabel("time (s)")
    c_ax.yaxis.get_major_locator().set_params(integer=True)
    for ax in axes:
        ax.grid(True, linewidth=0.4, alpha=0.5)
        ax.legend(loc="upper right", fontsize="small")
    return fig
