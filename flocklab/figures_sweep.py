"""The figures of a parameter sweep: success rate and convergence time against each swept parameter,
with the spread over seeds, from the sweep's results table.

The table has one row per run (the row contract of ``flocklab sweep``'s Parquet file): ``run``
(str), ``seed`` (int), one column ``param.<field>`` per swept field (numbers or strings), the
summary keys of ``flocklab sim --json`` (``components``, ``collisions``,
``deviation_energy_normalized``, ``convergence_time`` in s, null when the run never converged, ...),
``version``, and ``error`` (null when the run succeeded; a failed run has null summaries).

A run is a success when it ran, ended connected, never collided and ended near a lattice
(:func:`flocklab.sweep_results.success`, the one rule the terminal summary uses too). Against each parameter, over all the rows (all seeds and all values of the
other parameters): the share of successful runs and, apart, the share of runs that failed with an
error; the median convergence time of the runs that ran, with a bar from the 10th to the 90th
percentile and every run as a dot, a run that never converged counting as an infinite time (drawn
on a "never" line above the others), as the terminal summary of ``flocklab sweep`` counts it.
String, boolean and vector parameters, and those with a null value, get categorical axes.

>>> from flocklab.figures_sweep import figure_names
>>> figure_names(["nsb.lambda_lattice", "agents"])
['sweep-nsb.lambda_lattice', 'sweep-agents']
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from flocklab.figure_files import new_figure, save_figures
from flocklab.sweep_results import PARAM as PARAM_PREFIX, SUCCESS_MAX_ENERGY, success

if TYPE_CHECKING:
    import pyarrow as pa
    from matplotlib.figure import Figure



@dataclass(frozen=True)
class ParameterStats:
    """The sweep's outcome against one parameter, one entry per value.

    Attributes
    ----------
    name:
        The field swept (the column without ``param.``).
    categorical:
        Whether the axis is categorical: the values are strings, booleans or vectors, or one is null.
    values:
        The distinct values, sorted (vectors as tuples).
    runs, successes, errors:
        ``(V,)`` number of runs, of successful runs, and of runs that failed with an error.
    convergence_times:
        Per value, the convergence time (s) of each run that ran, ``inf`` for a run that never converged.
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
        """``(V, 3)`` the 10th, 50th and 90th percentiles of the convergence times (s) of the runs
        that ran, a run that never converged counting as ``inf``: each the lower of the two
        middle runs (so ``inf`` only when it is the answer); NaN where no run ran."""
        return np.array([np.quantile(t, QUANTILES, method="lower") if len(t) else [math.nan] * 3
                         for t in self.convergence_times]).reshape(-1, 3)

    @property
    def labels(self) -> list[str]:
        """The values as the axis writes them."""
        return ["none" if v is None else ", ".join(map(str, v)) if isinstance(v, tuple) else str(v)
                for v in self.values]


QUANTILES = (0.1, 0.5, 0.9)
"""The quantiles of convergence time drawn: the spread's ends and the median."""


def swept_parameters(table: pa.Table) -> list[str]:
    """The fields swept: the ``param.<field>`` columns, in table order."""
    return [c[len(PARAM_PREFIX):] for c in table.column_names if c.startswith(PARAM_PREFIX)]


def _hashable(v: Any) -> Any:
    return tuple(_hashable(x) for x in v) if isinstance(v, list) else v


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
    ok = success(table).tolist()
    out = []
    for name in names:
        column = [_hashable(r[PARAM_PREFIX + name]) for r in rows]
        categorical = any(v is None or isinstance(v, str | bool | tuple) for v in column)
        values = tuple(sorted(set(column), key=(lambda v: (v is not None, str(v))) if categorical else float))
        index = {v: k for k, v in enumerate(values)}
        runs, wins, errors = (np.zeros(len(values), dtype=np.int64) for _ in range(3))
        times: list[list[float]] = [[] for _ in values]
        for v, r, won in zip(column, rows, ok, strict=True):
            k = index[v]
            runs[k] += 1
            wins[k] += won
            errors[k] += r["error"] is not None
            if r["error"] is None:
                times[k].append(math.inf if r["convergence_time"] is None else float(r["convergence_time"]))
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

    # A run that never converged is drawn on a "never" line above every finite time; a spread
    # or median that is infinite reaches that line.
    q = stats.convergence_quantiles()
    finite = np.concatenate([t[np.isfinite(t)] for t in stats.convergence_times] + [np.zeros(1)])
    never = 1.1 * finite.max() if finite.max() > 0 else 1.0
    points = np.array([(xk, t) for xk, ts in zip(x, stats.convergence_times, strict=True) for t in ts],
                      dtype=float).reshape(-1, 2)
    done = np.isfinite(points[:, 1])
    time_ax.scatter(points[done, 0], points[done, 1], s=12, color="tab:blue", alpha=0.35, linewidths=0,
                    gid="convergence_points", label="each run")
    if not done.all():
        time_ax.axhline(never, color="0.5", linestyle="--", linewidth=0.8)
        time_ax.scatter(points[~done, 0], np.full((~done).sum(), never), marker="^", s=18, color="tab:orange",
                        gid="never_converged", label="never converged (drawn on the dashed line, with their count)")
        for xk, ts in zip(x, stats.convergence_times, strict=True):
            count = int(np.isinf(ts).sum())
            if count:
                time_ax.annotate(str(count), (xk, never), xytext=(5, 3), textcoords="offset points", fontsize="small")
    low = np.isfinite(q[:, 0])
    time_ax.vlines(x[low], q[low, 0], np.minimum(q[low, 2], never), color="tab:blue", linewidth=2,
                   gid="convergence_spread", label="10th to 90th percentile")
    has = np.isfinite(q[:, 1])
    time_ax.plot(x[has], q[has, 1], marker="s", linestyle=line, color="navy", gid="convergence_median",
                 label="median")
    time_ax.set_ylim(0.0, never * 1.08)
    time_ax.set_ylabel("convergence time (s)")
    time_ax.set_xlabel(_axis_label(stats.name))
    if stats.categorical:
        time_ax.set_xticks(x, stats.labels)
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
