"""The figures of a run: the files open as images, and what is drawn is the run's data (paths,
start and end, final edges, rendez-vous point, obstacles, E/d^2, delta, components), live and
from the run's log (a simulated run and a demo run of the lab loop)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from matplotlib.collections import LineCollection, PathCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle

from flocklab import scenario as scen
from flocklab.cli import main
from flocklab.clock import SimulatedClock
from flocklab.demo_rig import build_demo_rig, demo_scenario
from flocklab.figures_run import plot_run, run_figures
from flocklab.loop import run_loop
from flocklab.loop_record import LoopRecording, loop_manifest
from flocklab.run_trace import RunTrace, SimTraceCollector, trace_from_run
from recordings import schema
from recordings.reader import RunLog

ROOT = Path(__file__).resolve().parents[1]


def _artist(fig: Figure, gid: str):
    found = [a for ax in fig.axes for a in (*ax.lines, *ax.collections, *ax.patches) if a.get_gid() == gid]
    assert found, f"no artist {gid!r}"
    return found


def _pairs_within(p: np.ndarray, r: float) -> set[tuple[int, int]]:
    """Every pair i < j strictly within r, by brute force (not the KD-tree the code uses)."""
    diff = p[:, None, :] - p[None, :, :]
    close = np.sum(diff * diff, axis=2) < r * r
    return {(i, j) for i, j in zip(*np.nonzero(np.triu(close, 1)), strict=True)}


def _edges_as_pairs(line: Line2D, p: np.ndarray) -> set[tuple[int, int]]:
    """The pairs of rows of ``p`` an edge line joins (segments separated by NaN)."""
    xy = np.column_stack(line.get_data()).reshape(-1, 3, 2)
    assert np.isnan(xy[:, 2]).all()
    row = {tuple(q[:2]): k for k, q in enumerate(p)}
    pairs = [tuple(sorted((row[tuple(a)], row[tuple(b)]))) for a, b, _ in xy]
    assert len(set(pairs)) == len(pairs)
    return set(pairs)


@dataclasses.dataclass
class _Truth:
    """The run's state as the test records it, apart from the code under test."""

    t: list = dataclasses.field(default_factory=list)
    positions: list = dataclasses.field(default_factory=list)
    energy: list = dataclasses.field(default_factory=list)
    delta: list = dataclasses.field(default_factory=list)
    components: list = dataclasses.field(default_factory=list)


def _simulate(sc: scen.Scenario, **collector_options) -> tuple[RunTrace, _Truth]:
    collector = SimTraceCollector(sc, **collector_options)
    truth = _Truth()

    def on_tick(tick) -> None:
        assert tick.task_velocities is None or tick.task_velocities.size == 0  # the figures need none
        collector(tick)
        truth.t.append(tick.t)
        truth.positions.append(tick.positions.copy())
        truth.energy.append(tick.metrics.deviation_energy_normalized)
        truth.delta.append(tick.metrics.delta)
        truth.components.append(tick.metrics.components)

    summary = scen.simulate_scenario(sc, on_tick=on_tick, task_velocities=False)
    return collector.trace(summary), truth


def _check_figures(figs: dict[str, Figure], truth: _Truth, sc: scen.Scenario, rows: np.ndarray) -> None:
    p = np.stack(truth.positions)  # (T, N, dim)
    final = p[-1]
    traj = figs["trajectories"]
    (paths,) = _artist(traj, "paths")
    assert isinstance(paths, LineCollection)
    segs = paths.get_segments()
    assert len(segs) == len(rows)
    for k, row in enumerate(rows):
        np.testing.assert_array_equal(segs[k], p[:, row, :2])
    (start,) = _artist(traj, "start")
    np.testing.assert_array_equal(start.get_offsets(), p[0, rows, :2])
    (end,) = _artist(traj, "end")
    assert isinstance(end, PathCollection)
    np.testing.assert_array_equal(end.get_offsets(), final[:, :2])
    (edges,) = _artist(traj, "edges")
    assert _edges_as_pairs(edges, final) == _pairs_within(final, sc.r)
    if sc.rendezvous is not None:
        (rv,) = _artist(traj, "rendezvous")
        np.testing.assert_array_equal(np.column_stack(rv.get_data()), [sc.rendezvous[:2]])
    circles = _artist(traj, "obstacle") if sc.obstacles else []
    assert [(c.center, c.radius) for c in circles] == [((o.centre[0], o.centre[1]), o.radius) for o in sc.obstacles]
    assert all(isinstance(c, Circle) for c in circles)

    ts = figs["metrics"]
    for gid, series in (("energy_normalized", truth.energy), ("delta", truth.delta),
                        ("components", truth.components)):
        (line,) = _artist(ts, gid)
        assert isinstance(line, Line2D)
        np.testing.assert_array_equal(line.get_xdata(), truth.t)
        np.testing.assert_array_equal(line.get_ydata(), series)
    (threshold,) = _artist(ts, "threshold")
    assert list(threshold.get_ydata()) == [sc.convergence_threshold] * 2


def _paper7(**changes) -> scen.Scenario:
    return scen.with_overrides(scen.load("paper-7"), **{"steps": 40, **changes})


def test_a_live_run_draws_its_paths_final_edges_rendezvous_obstacle_and_metric_series() -> None:
    sc = _paper7(obstacles=(scen.Obstacle((0.1, 0.0), 0.04),))
    trace, truth = _simulate(sc)
    figs = run_figures(trace)
    _check_figures(figs, truth, sc, np.arange(sc.agents))
    (clearance,) = _artist(figs["trajectories"], "clearance")
    assert clearance.radius == 0.04 + sc.obstacle_margin
    assert figs["trajectories"].axes[0].get_aspect() == 1.0
    assert figs["trajectories"].axes[0].get_xlabel() == "x (m)"
    assert figs["metrics"].axes[-1].get_xlabel() == "time (s)"


def test_a_3d_run_is_drawn_in_its_xy_projection_with_its_3d_edges() -> None:
    sc = _paper7(dim=3, vehicle="integrator", steps=20)
    trace, truth = _simulate(sc)
    figs = run_figures(trace)
    _check_figures(figs, truth, sc, np.arange(sc.agents))
    assert "xy projection" in figs["trajectories"].axes[0].get_title()


def test_many_robots_draw_a_subsample_of_paths_and_say_so_while_metrics_and_ends_cover_all() -> None:
    sc = _paper7(agents=60, vehicle="integrator", steps=10)
    trace, truth = _simulate(sc, max_paths=12)
    rows = np.unique(np.linspace(0, 59, 12).round().astype(int))
    assert trace.subsampled and list(trace.path_ids) == list(rows + 1)
    figs = run_figures(trace)
    _check_figures(figs, truth, sc, rows)
    title = figs["trajectories"].axes[0].get_title()
    assert "paths of 12 of the 60 robots drawn" in title
    labels = figs["trajectories"].axes[0].get_legend_handles_labels()[1]
    assert "paths of 12 of 60 robots (evenly spaced ids)" in labels


def test_the_files_open_as_png_and_svg_and_are_not_replaced_without_force(tmp_path: Path) -> None:
    trace, _ = _simulate(_paper7(steps=10))
    written = plot_run(trace, tmp_path / "figs")
    assert sorted(p.name for p in written) == ["metrics.png", "metrics.svg", "trajectories.png", "trajectories.svg"]
    for path in written:
        if path.suffix == ".png":
            image = matplotlib.image.imread(path)
            assert image.ndim == 3 and image.shape[0] > 500 and image.shape[1] > 500
        else:
            assert ET.parse(path).getroot().tag == "{http://www.w3.org/2000/svg}svg"
    before = (tmp_path / "figs" / "metrics.png").stat().st_mtime_ns
    with pytest.raises(FileExistsError, match="metrics.png|trajectories.png"):
        plot_run(trace, tmp_path / "figs")
    assert (tmp_path / "figs" / "metrics.png").stat().st_mtime_ns == before
    assert len(plot_run(trace, tmp_path / "figs", force=True)) == 4


def test_sim_plot_and_export_plot_of_its_recording_write_the_same_figures(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run.mcap"
    argv = ["sim", "paper-7", "--steps", "30", "--obstacle=0.1,0,0.04", "--record", str(run)]
    assert main([*argv, "--plot", str(tmp_path / "live")]) == 0
    assert main(["export", str(run), "--plot", str(tmp_path / "recorded")]) == 0
    for name in ("trajectories.png", "trajectories.svg", "metrics.png", "metrics.svg"):
        assert (tmp_path / "live" / name).read_bytes() == (tmp_path / "recorded" / name).read_bytes(), name
    # existing figures are refused before the work, and replaced with the command's flag
    assert main(["export", str(run), "--plot", str(tmp_path / "recorded")]) == 2
    assert "exists; refusing to replace it (add --force)" in capsys.readouterr().err
    assert main(["export", str(run), "--plot", str(tmp_path / "recorded"), "--force"]) == 0
    assert main(["sim", "paper-7", "--steps", "30", "--plot", str(tmp_path / "live")]) == 2
    assert "exists; refusing to replace it (add --overwrite)" in capsys.readouterr().err


def test_a_recorded_sim_run_gives_the_live_runs_trace(tmp_path: Path) -> None:
    from flocklab.recording import record_simulation

    sc = _paper7(steps=25, dim=3, vehicle="integrator", rendezvous_velocity=(0.01, 0.0, 0.0))
    live = SimTraceCollector(sc)
    summary = record_simulation(sc, tmp_path / "run.mcap", on_tick=live)
    recorded = trace_from_run(RunLog.open(tmp_path / "run.mcap"))
    for field in dataclasses.fields(RunTrace):
        a, b = getattr(live.trace(summary), field.name), getattr(recorded, field.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=field.name)
        else:
            assert a == b, field.name
    moving = _artist(run_figures(recorded)["trajectories"], "rendezvous_path")[0]
    assert moving.get_xdata()[-1] > moving.get_xdata()[0]


def _log_truth(path: Path) -> tuple[list[dict], list[tuple[float, dict]]]:
    scenes, metrics = [], []
    for _, t, msgs in RunLog.open(path).ticks([schema.SCENE, schema.METRICS]):
        if schema.SCENE in msgs:
            scenes.append(msgs[schema.SCENE][0])
        if schema.METRICS in msgs:
            metrics.append((t, msgs[schema.METRICS][0]))
    return scenes, metrics


def test_a_demo_run_log_draws_its_scene_edges_and_metrics(tmp_path: Path) -> None:
    clock = SimulatedClock()
    sc = demo_scenario(obstacles=[(0.1, 0.0, 0.03)], seed=2)
    with build_demo_rig(clock, scenario=sc, seconds=1.5) as rig:
        manifest = loop_manifest("demo", rig.settings, rig.parts.vehicle, cameras=[c.name for c in rig.cameras])
        rig.parts.recording = LoopRecording(tmp_path / "demo.mcap", manifest, rig.settings)
        run_loop(rig.parts, rig.settings, clock)
        r = rig.settings.r
    figs = run_figures(trace_from_run(RunLog.open(tmp_path / "demo.mcap")))
    scenes, metrics = _log_truth(tmp_path / "demo.mcap")
    traj = figs["trajectories"]
    (paths,) = _artist(traj, "paths")
    for k, segment in enumerate(paths.get_segments()):
        rid = k + 1
        expected = [(s["x"][s["ids"].index(rid)], s["y"][s["ids"].index(rid)]) if rid in s["ids"] else (np.nan, np.nan)
                    for s in scenes]
        np.testing.assert_array_equal(segment, expected)
    final = np.column_stack([scenes[-1]["x"], scenes[-1]["y"]])
    (edges,) = _artist(traj, "edges")
    assert _edges_as_pairs(edges, final) == _pairs_within(final, r)
    (obstacle,) = _artist(traj, "obstacle")
    assert (obstacle.center, obstacle.radius) == ((0.1, 0.0), 0.03)
    (energy,) = _artist(figs["metrics"], "energy_normalized")
    np.testing.assert_array_equal(energy.get_xdata(), [t for t, _ in metrics])
    np.testing.assert_array_equal(energy.get_ydata(), [m["energy_normalized"] for _, m in metrics])
    (components,) = _artist(figs["metrics"], "components")
    np.testing.assert_array_equal(components.get_ydata(), [m["components"] for _, m in metrics])
    assert traj.axes[0].get_title().startswith("demo run: 7 robots")


def test_a_robot_missing_from_the_scene_leaves_a_gap_in_its_path() -> None:
    trace, _ = _simulate(_paper7(steps=8))
    paths = trace.paths.copy()
    paths[:3, 2] = np.nan  # robot 3 unseen for the first three ticks
    figs = run_figures(dataclasses.replace(trace, paths=paths))
    (start,) = _artist(figs["trajectories"], "start")
    np.testing.assert_array_equal(start.get_offsets()[2], paths[3, 2, :2])


def test_the_sim_and_export_commands_import_matplotlib_only_to_draw() -> None:
    code = ("import sys; from flocklab.cli import build_parser; build_parser('sim'); build_parser('export'); "
            "print('matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
