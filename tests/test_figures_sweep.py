"""The sweep figures: from a table that follows the sweep's row contract (one run per row, a
failed run with its error and null summaries), the right success rates, error rates and
convergence times against each swept parameter, numeric and categorical."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import matplotlib.image
import numpy as np
import pyarrow as pa
import pytest

from flocklab.figures_sweep import plot_sweep, sweep_figures, sweep_stats
from flocklab.sweep_results import success


def _row(run: str, seed: int, lam: float, vehicle: str, *, components=1, collisions=0, energy=0.002,
         convergence=10.0, error=None) -> dict:
    summary = {"components": components, "collisions": collisions, "deviation_energy_normalized": energy,
               "convergence_time": convergence, "delta": 0.01, "min_distance": 0.1}
    if error is not None:
        summary = dict.fromkeys(summary)
    rendezvous = {"a": [0.0, 0.0], "b": [0.5, 0.0]}.get(run[0])  # c: free flocking
    return {"run": run, "seed": seed, "param.nsb.lambda_l": lam, "param.vehicle": vehicle,
            "param.rendezvous.position": rendezvous, **summary,
            "wall_time": 1.0, "version": "0.1.0", "error": error}


def _table() -> pa.Table:
    rows = [
        _row("a0", 0, 0.3, "unicycle", convergence=8.0),
        _row("a1", 1, 0.3, "unicycle", components=2, convergence=None, energy=0.2),  # split
        _row("a2", 2, 0.3, "integrator", convergence=12.0),
        _row("b0", 0, 1.0, "unicycle", collisions=3, convergence=5.0),              # collided
        _row("b1", 1, 1.0, "integrator", energy=0.02, convergence=None),           # not a lattice
        _row("b2", 2, 1.0, "integrator", error="ControlError: non-finite velocity"),
        _row("c0", 0, 0.1, "integrator", convergence=30.0),
    ]
    schema = pa.schema([("run", pa.string()), ("seed", pa.int64()), ("param.nsb.lambda_l", pa.float64()),
                        ("param.vehicle", pa.string()), ("param.rendezvous.position", pa.list_(pa.float64())),
                        ("components", pa.int64()), ("collisions", pa.int64()),
                        ("deviation_energy_normalized", pa.float64()), ("convergence_time", pa.float64()),
                        ("delta", pa.float64()), ("min_distance", pa.float64()), ("wall_time", pa.float64()),
                        ("version", pa.string()), ("error", pa.string())])
    return pa.Table.from_pylist(rows, schema=schema)


def test_the_success_rule() -> None:
    ok = success(_table()).tolist()
    assert ok == [True, False, True, False, False, False, True]


def test_success_and_error_rates_against_a_numeric_and_a_categorical_parameter() -> None:
    figs = sweep_figures(_table())
    assert sorted(figs) == ["sweep-nsb.lambda_l", "sweep-rendezvous.position", "sweep-vehicle"]

    lam = figs["sweep-nsb.lambda_l"]
    rate_ax, time_ax = lam.axes
    (success,) = [line for line in rate_ax.lines if line.get_gid() == "success_rate"]
    (errors,) = [line for line in rate_ax.lines if line.get_gid() == "error_rate"]
    np.testing.assert_array_equal(success.get_xdata(), [0.1, 0.3, 1.0])
    np.testing.assert_allclose(success.get_ydata(), [1.0, 2 / 3, 0.0])
    np.testing.assert_allclose(errors.get_ydata(), [0.0, 0.0, 1 / 3])
    # convergence over the runs that ran, never = inf: 0.1 [30], 0.3 [8, 12, inf], 1.0 [5, inf]
    (median,) = [line for line in time_ax.lines if line.get_gid() == "convergence_median"]
    np.testing.assert_array_equal(median.get_xdata(), [0.1, 0.3, 1.0])
    np.testing.assert_array_equal(median.get_ydata(), [30.0, 12.0, 5.0])
    (points,) = [c for c in time_ax.collections if c.get_gid() == "convergence_points"]
    assert sorted(map(tuple, points.get_offsets())) == [(0.1, 30.0), (0.3, 8.0), (0.3, 12.0), (1.0, 5.0)]
    (never,) = [c for c in time_ax.collections if c.get_gid() == "never_converged"]
    assert sorted(map(tuple, never.get_offsets())) == [(0.3, 33.0), (1.0, 33.0)]  # on the line at 1.1 x 30 s
    (spread,) = [c for c in time_ax.collections if c.get_gid() == "convergence_spread"]
    lows_highs = sorted((seg[0, 0], seg[0, 1], seg[1, 1]) for seg in spread.get_segments())
    assert lows_highs == [(0.1, 30.0, 30.0), (0.3, 8.0, 12.0), (1.0, 5.0, 5.0)]
    assert time_ax.get_xlabel() == "nsb.lambda_l" and time_ax.get_ylabel() == "convergence time (s)"

    veh = figs["sweep-vehicle"]
    rate_ax, time_ax = veh.axes
    (success,) = [line for line in rate_ax.lines if line.get_gid() == "success_rate"]
    (errors,) = [line for line in rate_ax.lines if line.get_gid() == "error_rate"]
    assert [t.get_text() for t in time_ax.get_xticklabels()] == ["integrator", "unicycle"]
    np.testing.assert_array_equal(success.get_xdata(), [0, 1])
    np.testing.assert_allclose(success.get_ydata(), [2 / 4, 1 / 3])
    np.testing.assert_allclose(errors.get_ydata(), [1 / 4, 0.0])
    (median,) = [line for line in time_ax.lines if line.get_gid() == "convergence_median"]
    np.testing.assert_array_equal(median.get_ydata(), [30.0, 8.0])  # [12, 30, inf] and [5, 8, inf]

    where = figs["sweep-rendezvous.position"]
    rate_ax, time_ax = where.axes
    (success,) = [line for line in rate_ax.lines if line.get_gid() == "success_rate"]
    assert [t.get_text() for t in time_ax.get_xticklabels()] == ["none", "0.0, 0.0", "0.5, 0.0"]
    np.testing.assert_allclose(success.get_ydata(), [1.0, 2 / 3, 0.0])


def test_stats_count_every_run_once_per_parameter() -> None:
    for stats in sweep_stats(_table()):
        assert stats.runs.sum() == 7 and stats.errors.sum() == 1 and stats.successes.sum() == 3


def test_plot_sweep_writes_png_and_svg_per_parameter(tmp_path: Path) -> None:
    written = plot_sweep(_table(), tmp_path / "sweep")
    assert sorted(p.name for p in written) == ["sweep-nsb.lambda_l.png", "sweep-nsb.lambda_l.svg",
                                               "sweep-rendezvous.position.png", "sweep-rendezvous.position.svg",
                                               "sweep-vehicle.png", "sweep-vehicle.svg"]
    for path in written:
        if path.suffix == ".png":
            assert matplotlib.image.imread(path).ndim == 3
        else:
            assert ET.parse(path).getroot().tag == "{http://www.w3.org/2000/svg}svg"
    with pytest.raises(FileExistsError):
        plot_sweep(_table(), tmp_path / "sweep")


def test_a_table_without_swept_parameters_is_refused() -> None:
    with pytest.raises(ValueError, match="param"):
        sweep_figures(_table().drop_columns(["param.nsb.lambda_l", "param.vehicle", "param.rendezvous.position"]))
