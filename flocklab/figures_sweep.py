"""The figures of a parameter sweep: success rate and convergence time against each swept parameter,
with the spread over seeds, from the sweep's results table.

The table has one row per run (the row contract of ``flocklab sweep``'s Parquet file): ``run``
(str), ``seed`` (int), one column ``param.<field>`` per swept field (numbers or strings), the
summary keys of ``flocklab sim --json`` (``components``, ``collisions``,
``deviation_energy_normalized``, ``convergence_time`` in s, null when the run never converged, ...),
``version``, and ``error`` (null when the run succeeded; a failed run has null summaries).

A run is a success when it ran, ended connected, never collided and ended near a lattice
(:func:`run_succeeded`). Against each parameter, over all the rows (all seeds and all values of the
other parameters): the share of successful runs and, apart, the share of runs that failed with an
error; the median convergence time of the runs that converged, with bars from the 10th to the 90th
percentile and every run as a dot. String and boolean parameters get categorical axes.

>>> from flocklab.figures_sweep import run_succeeded
>>> run_succeeded({"error": None, "components": 1, "collisions": 0, "deviation_energy_normalized": 0.004})
True
>>> run_succeeded({"error": "ControlError: ...", "components": None, "collisions": None,
...                "deviation_energy_normalized": None})
False
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from flocklab.figure_files import new_figure, save_figures

if TYPE_CHECKING:
    import pyarrow as pa
    from matplotlib.figure import Figure

PARAM_PREFIX = "param."
"""Prefix of the swept parameters' columns."""

SUCCESS_MAX_ENERGY = 0.01
"""Largest final E / d^2 of a successful run."""


def run_succeeded(row: Mapping[str, Any]) -> bool:
    """Whether one run (a row of the sweep table) succeeded: it raised no error, its r-graph ended
    with one component, no tick had a collision, and the final E / d^2 is at most
    :data:`SUCCESS_MAX_ENERGY`."""
    if row.get("error") is not None:
        return False
    energy = row.get("deviation_energy_normalized")
    return (row.get("components") == 1 and row.get("collisions") == 0 and energy is not None
            and energy <= SUCCESS_MAX_ENERGY)


@dataclass(frozen=True)
class ParameterStats:
    """The sweep's outcome against one parameter, one entry per value.

    Attributes
    ----------
    name:
        The field swept (the column without ``param.``).
    categorical:
        Whether the values are strings or booleans (drawn on a categorical axis).
    values:
        The distinct values, sorted (rows where the parameter is null are left out).
    runs, successes, errors:
        ``(V,)`` number of runs, of successful runs, and of runs that failed with an error.
    convergence_times:
        Per value, the convergence times (s) of the runs that converged.
    """

    name: str
    categorical: bool
    values: tuple[Any, ...]
    runs: np.ndarray
    successes: np.ndarray
    errors: np.ndarray
    convergence_times: tuple[np.ndarray, ...]

    @property
    def success_rate(self) -> np.ndarray:
        """``(V,)`` successes / runs (failed runs count as runs)."""
        return self.successes / self.runs

    @property
    def error_rate(self) -> np.ndarray:
        """``(V,)`` runs that failed with an error / runs."""
        return self.errors / self.runs

    def convergence_quantiles(self) -> np.ndarray:
        """``(V, 3)`` the 10th, 50th and 90th percentiles of the convergence times, s (NaN where no run converged)."""
        return np.array([np.percentile(t, [10, 50, 90]) if len(t) else [math.nan] * 3
                         for t in self.convergence_times]).reshape(-1, 3)


def swept_parameters(table: pa.Table) -> list[str]:
    """The fields swept: the ``param.<field>`` columns, in table order."""
    return [c[len(PARAM_PREFIX):] for c in table.column_names if c.startswith(PARAM_PREFIX)]


def sweep_stats(table: pa.Table) -> list[ParameterStats]:
    """The outcome of the sweep against each swept parameter.

    Raises
    ------
    ValueError
        The table has no ``param.`` column, or lacks a column the figures need (naming it).
    """
    names = swept_parameters(table)
    if not names:
        raise ValueError("the sweep table has no 'param.<field>' column: nothing was swept")
    needed = ("error", "components", "collisions", "deviation_energy_normalized", "convergence_time")
    missing = [c for c in needed if c not in table.column_names]
    if missing:
        raise ValueError(f"the sweep table lacks the column(s) {', '.join(missing)}")
    rows = table.select([*(PARAM_PREFIX + n for n in names), *needed]).to_pylist()
    ok = [run_succeeded(r) for r in rows]
    out = []
    for name in names:
        column = PARAM_PREFIX + name
        present = [v for v in (r[column] for r in rows) if v is not None]
        categorical = any(isinstance(v, str | bool) for v in present)
        values = tuple(sorted(set(present), key=str if categorical else float))
        index = {v: k for k, v in enumerate(values)}
        runs, wins, errors = (np.zeros(len(values), dtype=np.int64) for _ in range(3))
        times: list[list[float]] = [[] for _ in values]
        for r, success in zip(rows, ok, strict=True):
            v = r[column]
            if v is None:
                continue
            k = index[v]
            runs[k] += 1
            wins[k] += success
            errors[k] += r["error"] is not None
            if r["error"] is None and r["convergence_time"] is not None:
                times[k].append(float(r["convergence_time"]))
        out.append(ParameterStats(name, categorical, values, runs, wins, errors,
                                  tuple(np.asarray(t, dtype=float) for t in times)))
    return out


_UNITS = {"d": "m", "r": "m", "dt": "s", "side": "m", "reach": "m", "min_spacing": "m", "margin": "m",
          "obstacle_margin": "m", "look_ahead": "m", "position": "m", "max_speed": "m/s", "delay_ticks": "ticks",
          "heading_deg": "deg", "steps": "ticks"}


def _axis_label(name: str) -> str:
    unit = _UNITS.get(name.rsplit(".", 1)[-1])
    return f"{name} ({unit})" if unit else name


def _file_stem(name: str) -> str:
    return "sweep-" + re.sub(r"[^A-Za-z0-9._-]+", "_", name)


def parameter_figure(stats: ParameterStats, *, title: str = "") -> Figure:
    """Success and error rates (above) and convergence time (below) against one parameter."""
    fig = new_figure(7.0, 6.5)
    rate_ax, time_ax = fig.subplots(2, 1, sharex=True)
    x = np.arange(len(stats.values), dtype=float) if stats.categorical else np.asarray(stats.values, dtype=float)

    line = "none" if stats.categorical else "-"
    rate_ax.plot(x, stats.success_rate, marker="o", linestyle=line, color="tab:green", gid="success_rate",
                 label=f"success (connected, no collision, E/d^2 <= {SUCCESS_MAX_ENERGY:g})")
    rate_ax.plot(x, stats.error_rate, marker="x", linestyle="none" if stats.categorical else ":", color="tab:red",
                 gid="error_rate",
                 label="run failed with an error")
    rate_ax.set_ylim(-0.03, 1.03)
    rate_ax.set_ylabel("share of runs")
    runs = ", ".join(str(n) for n in stats.runs) if len(stats.runs) <= 8 else f"{stats.runs.min()}-{stats.runs.max()}"
    rate_ax.set_title((title + "\n" if title else "") + f"against {stats.name} (runs per value: {runs})")

    q = stats.convergence_quantiles()
    points = [(xk, t) for xk, ts in zip(x, stats.convergence_times, strict=True) for t in ts]
    pts = np.array(points, dtype=float).reshape(-1, 2)
    time_ax.scatter(pts[:, 0], pts[:, 1], s=12, color="tab:blue", alpha=0.35, linewidths=0, gid="convergence_points",
                    label="each converged run")
    has = np.isfinite(q[:, 1])
    time_ax.vlines(x[has], q[has, 0], q[has, 2], color="tab:blue", linewidth=2, gid="convergence_spread",
                   label="10th to 90th percentile")
    time_ax.plot(x[has], q[has, 1], marker="s", linestyle=line, color="navy", gid="convergence_median",
                 label="median")
    time_ax.set_ylabel("convergence time (s)")
    time_ax.set_xlabel(_axis_label(stats.name))
    if stats.categorical:
        time_ax.set_xticks(x, [str(v) for v in stats.values])
        time_ax.set_xlim(-0.5, len(x) - 0.5)
    elif len(x) > 2 and x.min() > 0 and x.max() / x.min() >= 100:
        time_ax.set_xscale("log")
    for ax in (rate_ax, time_ax):
        ax.grid(True, linewidth=0.4, alpha=0.5)
        ax.legend(loc="best", fontsize="small")
    return fig


def sweep_figures(table: pa.Table) -> dict[str, Figure]:
    """One figure per swept parameter, by file stem (``sweep-<field>``), not yet written."""
    versions = sorted({str(v) for v in table.column("version").to_pylist()}) if "version" in table.column_names else []
    title = f"sweep of {table.num_rows} runs" + (f", flocklab {', '.join(versions)}" if versions else "")
    return {_file_stem(s.name): parameter_figure(s, title=title) for s in sweep_stats(table)}


def plot_sweep(table: pa.Table, out_dir: str | Path, *, force: bool = False) -> list[Path]:
    """Write the sweep's figures to ``out_dir`` (``sweep-<field>.png`` and ``.svg``); returns the files.

    Raises
    ------
    ValueError
        The table does not follow the row contract (see :func:`sweep_stats`).
    FileExistsError
        A figure file exists and ``force`` is false (nothing is written then).
    """
    return save_figures(sweep_figures(table), out_dir, force=force)


def figure_names(parameters: Sequence[str]) -> list[str]:
    """The file stems of the figures of a sweep of ``parameters`` (to check the files before the work)."""
    return [_file_stem(p) for p in parameters]
