"""What the figures of one run show, as plain arrays: gathered live from the simulator's ticks or
read back from a run log, so that a recorded run's figures are the live run's.

A :class:`RunTrace` holds the paths of the robots drawn (all of them up to :data:`MAX_PATHS`,
else an evenly spaced subsample of the robot ids), the final positions of every robot and the
final r-graph edges (pairs strictly within ``r`` at the last tick, :func:`control.metrics.edges`),
the rendez-vous point and the obstacles, and the metric series of every tick (from all robots).
World frame, metres, seconds.

>>> from flocklab.run_trace import traced_rows
>>> traced_rows(7), traced_rows(1000, limit=4)
(array([0, 1, 2, 3, 4, 5, 6]), array([  0, 333, 666, 999]))
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from control import metrics
from control.simulator import RunSummary, Tick
from flocklab import scenario as scen
from recordings import schema
from recordings.reader import RunLog

MAX_PATHS = 200
"""Most robot paths a trajectory figure draws; beyond it, an evenly spaced subsample of them."""


@dataclass(frozen=True)
class RunTrace:
    """The data of a run's figures.

    Attributes
    ----------
    title:
        What the run was (scenario, robots, vehicle, controller, seed).
    dim:
        Space dimension of the run (the figures draw the xy projection of a 3-D run).
    n_robots:
        Robots in the run.
    t:
        ``(T,)`` tick times, s.
    path_ids:
        ``(K,)`` ids of the robots whose paths are drawn (all, or a subsample: ``K < n_robots``).
    paths:
        ``(T, K, dim)`` their positions at each tick, m (NaN where a robot was not in the scene).
    final_ids, final_positions:
        ``(N,)`` ids and ``(N, dim)`` positions (m) of every robot at the last tick.
    final_edges:
        ``(E, 2)`` rows of ``final_positions`` closer than ``r``.
    r, d:
        Interaction range and lattice scale, m.
    rendezvous:
        ``(T, dim)`` the rendez-vous point at each tick, m, or ``None`` (free flocking).
    obstacle_centres, obstacle_radii, obstacle_clearances:
        ``(M, dim)`` centres, ``(M,)`` radii and ``(M,)`` clearances ``d_o`` kept by the controller, m.
    metric_t:
        ``(T',)`` times of the metric samples, s (every tick in simulation; ticks with robots in a lab run).
    energy_normalized, delta, components:
        ``(T',)`` E / d^2, the lattice tolerance delta (m) and the r-graph's components, of all robots.
    convergence_threshold:
        The level of E / d^2 the run's convergence time refers to, or ``None``.
    """

    title: str
    dim: int
    n_robots: int
    t: np.ndarray
    path_ids: np.ndarray
    paths: np.ndarray
    final_ids: np.ndarray
    final_positions: np.ndarray
    final_edges: np.ndarray
    r: float
    d: float
    rendezvous: np.ndarray | None
    obstacle_centres: np.ndarray
    obstacle_radii: np.ndarray
    obstacle_clearances: np.ndarray
    metric_t: np.ndarray
    energy_normalized: np.ndarray
    delta: np.ndarray
    components: np.ndarray
    convergence_threshold: float | None

    @property
    def subsampled(self) -> bool:
        """Whether only some robots' paths are drawn."""
        return len(self.path_ids) < self.n_robots


def traced_rows(n: int, *, limit: int = MAX_PATHS) -> np.ndarray:
    """Rows (of ``n``, in id order) whose paths are drawn: all up to ``limit``, else ``limit``
    evenly spaced ones, first and last included."""
    if n <= limit:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, limit).round().astype(np.intp))


def scenario_title(sc: scen.Scenario) -> str:
    """A simulated run's title (the same live and from its log)."""
    return (f"{sc.name}: {sc.agents} {sc.vehicle}s, {sc.controller}, seed {sc.seed}"
            + (" (xy projection)" if sc.dim == 3 else ""))


class SimTraceCollector:
    """Keeps, tick by tick, what the figures of a simulated run need (``on_tick`` of
    :func:`flocklab.scenario.simulate_scenario`); :meth:`trace` gives the :class:`RunTrace`.

    Parameters
    ----------
    sc:
        The scenario being run (robot ids ``1..N`` by row, as its run log names them).
    max_paths:
        Most paths kept (an evenly spaced subsample beyond it).
    """

    def __init__(self, sc: scen.Scenario, *, max_paths: int = MAX_PATHS) -> None:
        self.sc = sc
        self.mission = sc.make_mission()
        self.rows = traced_rows(sc.agents, limit=max_paths)
        self._t: list[float] = []
        self._paths: list[np.ndarray] = []
        self._rv: list[np.ndarray] = []
        self._energy: list[float] = []
        self._delta: list[float] = []
        self._components: list[int] = []

    def __call__(self, tick: Tick) -> None:
        """Record one tick."""
        self._t.append(float(tick.t))
        self._paths.append(tick.positions[self.rows].copy())
        if self.mission.rendezvous is not None:
            self._rv.append(np.asarray(self.mission.rendezvous.at(tick.t)[0], dtype=float))
        m = tick.metrics
        self._energy.append(m.deviation_energy_normalized)
        self._delta.append(m.delta)
        self._components.append(m.components)

    def trace(self, summary: RunSummary) -> RunTrace:
        """The trace of the finished run whose summary is ``summary``."""
        sc = self.sc
        final = np.asarray(summary.final_positions, dtype=float)
        t = np.asarray(self._t)
        dim = sc.dim
        return RunTrace(
            title=scenario_title(sc), dim=dim, n_robots=sc.agents, t=t, path_ids=self.rows + 1,
            paths=np.stack(self._paths) if self._paths else np.empty((0, len(self.rows), dim)),
            final_ids=np.arange(1, sc.agents + 1), final_positions=final, final_edges=metrics.edges(final, sc.r),
            r=sc.r, d=sc.d, rendezvous=np.stack(self._rv) if self._rv else None,
            obstacle_centres=np.asarray(self.mission.obstacles.positions, dtype=float).reshape(-1, dim),
            obstacle_radii=np.array([ob.radius for ob in sc.obstacles], dtype=float),
            obstacle_clearances=np.asarray(self.mission.obstacles.clearance, dtype=float),
            metric_t=t, energy_normalized=np.asarray(self._energy, dtype=float),
            delta=np.asarray(self._delta, dtype=float), components=np.asarray(self._components, dtype=np.int64),
            convergence_threshold=sc.convergence_threshold,
        )


def _run_parameters(run: RunLog) -> tuple[str, float, float, float | None]:
    """Title, ``r``, ``d`` and convergence threshold of a run, from its manifest."""
    config = run.manifest.get("config") or {}
    if isinstance(config.get("scenario"), dict):
        from flocklab.recording import scenario_from_config

        sc = scenario_from_config(config["scenario"])
        return scenario_title(sc), sc.r, sc.d, sc.convergence_threshold
    if isinstance(config.get("loop"), dict):
        nsb = config["loop"]["nsb"]
        robots = run.manifest.get("robots") or []
        seeds = ", ".join(f"{k} seed {v}" for k, v in (run.manifest.get("seeds") or {}).items() if v is not None)
        title = f"{run.manifest.get('command', 'lab')} run: {len(robots)} robots" + (f", {seeds}" if seeds else "")
        return title, float(nsb["r"]), float(nsb["d"]), None
    raise ValueError(f"{run.path}: the manifest has neither config.scenario (sim) nor config.loop (demo, run): "
                     "no interaction range to draw the lattice with")


def trace_from_run(run: RunLog, *, max_paths: int = MAX_PATHS) -> RunTrace:
    """The trace of a recorded run (``flocklab sim --record``, ``demo``, ``run``): paths and final
    state from ``/scene``, metrics from ``/metrics``, ``r`` and ``d`` from the manifest.

    Raises
    ------
    ValueError
        The run has no ``/scene`` or its manifest names no ``r`` (naming the file).
    """
    title, r, d, threshold = _run_parameters(run)
    robots = sorted(int(i) for i in run.manifest.get("robots") or [])
    chosen = np.asarray(robots, dtype=np.int64)[traced_rows(len(robots), limit=max_paths)]
    t: list[float] = []
    paths: list[np.ndarray] = []
    rv: list[np.ndarray] = []
    metric_t: list[float] = []
    series: list[tuple[float, float, int]] = []
    last: dict[str, Any] | None = None
    dim = 2
    for _, tick_t, msgs in run.ticks([schema.SCENE, schema.METRICS]):
        if schema.METRICS in msgs:
            m = msgs[schema.METRICS][0]
            metric_t.append(tick_t)
            series.append((float(m["energy_normalized"]), float(m["delta"]), int(m["components"])))
        if schema.SCENE not in msgs:
            continue
        scene = msgs[schema.SCENE][0]
        last = scene
        dim = 3 if "z" in scene else 2
        xyz = _positions(scene)
        row = np.full((len(chosen), dim), np.nan)
        ids = np.asarray(scene["ids"], dtype=np.int64)
        at = np.minimum(np.searchsorted(chosen, ids), max(len(chosen) - 1, 0))
        drawn = chosen[at] == ids if len(chosen) else np.zeros(len(ids), dtype=bool)
        row[at[drawn]] = xyz[drawn]
        t.append(tick_t)
        paths.append(row)
        if scene.get("rendezvous") is not None:
            rv.append(np.asarray(scene["rendezvous"], dtype=float))
    if last is None:
        raise ValueError(f"{run.path}: no /scene in the run: nothing to draw")
    final = _positions(last)
    obstacles = last.get("obstacles") or []
    centre_keys = ("x", "y", "z")[:dim]
    e = np.asarray(series, dtype=float).reshape(-1, 3)
    return RunTrace(
        title=title, dim=dim, n_robots=len(robots) or len(last["ids"]), t=np.asarray(t), path_ids=chosen,
        paths=np.stack(paths), final_ids=np.asarray(last["ids"], dtype=np.int64), final_positions=final,
        final_edges=metrics.edges(final, r), r=r, d=d, rendezvous=np.stack(rv) if len(rv) == len(t) else None,
        obstacle_centres=np.array([[ob.get(k, 0.0) for k in centre_keys] for ob in obstacles], dtype=float).reshape(-1, dim),
        obstacle_radii=np.array([ob["radius"] for ob in obstacles], dtype=float),
        obstacle_clearances=np.array([ob["clearance"] for ob in obstacles], dtype=float),
        metric_t=np.asarray(metric_t), energy_normalized=e[:, 0], delta=e[:, 1],
        components=e[:, 2].astype(np.int64), convergence_threshold=threshold,
    )


def _positions(scene: dict[str, Any]) -> np.ndarray:
    cols = [scene["x"], scene["y"]] + ([scene["z"]] if "z" in scene else [])
    return np.asarray(cols, dtype=float).T.reshape(len(scene["x"]), len(cols))
