"""A kinematic simulation: a fleet controller drives vehicles tick by tick on a simulated clock.

One tick at time ``t = k dt`` (seconds): the sensor measures the true state (noise, delay), the
controller turns the measured positions and their finite-difference velocities into desired world
velocities, the vehicle model turns those into commands (saturated, quantised), the metrics are taken
on the true positions, the tick is yielded, and the vehicle model integrates the commands over
``dt``. The :class:`Mission` says what the fleet is asked to do and how it is measured.
Everything is deterministic given the seed: the only randomness is the sensor's generator.

Frames and units: world frame, metres, seconds, radians (see ``docs/frames-and-units.md``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
from control import metrics
from control.errors import ConfigError
from control.interface import FleetController, Obstacles, Rendezvous
from control.noise import MeasurementNoise, Sensor
from control.vehicles import Vehicle


class SimClock:
    """Simulated time: starts at 0 and advances by ``dt`` seconds per tick."""

    def __init__(self, dt: float) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ConfigError(f"dt must be a positive number of seconds, got {dt!r}")
        self.dt = float(dt)
        self.ticks = 0

    @property
    def now(self) -> float:
        """Current time, seconds: ``ticks * dt`` (no accumulated rounding), to the nanosecond."""
        return round(self.ticks * self.dt, 9)

    def advance(self) -> float:
        """Move one tick ahead; returns the new time (s)."""
        self.ticks += 1
        return self.now


@dataclass(frozen=True)
class Mission:
    """The mission and the measurement model of a simulated run.

    Parameters
    ----------
    d, r:
        Lattice scale and interaction range, metres (for the metrics).
    dt:
        Control period, seconds (the paper: 0.1).
    rendezvous:
        Rendez-vous point, or ``None`` for free flocking.
    obstacles:
        Obstacles; ``None`` means none.
    noise:
        Measurement noise and delay.
    """

    d: float = 0.25
    r: float = 0.30
    dt: float = 0.1
    rendezvous: Rendezvous | None = None
    obstacles: Obstacles | None = None
    noise: MeasurementNoise = field(default_factory=MeasurementNoise)

    def __post_init__(self) -> None:
        for name in ("d", "r", "dt"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"Mission.{name} must be a positive number, got {value!r}")


@dataclass(frozen=True)
class Tick:
    """What happened in one tick, as plain data a recorder can log.

    Attributes
    ----------
    step, t:
        Tick index and time, seconds.
    positions, headings:
        True state at ``t``: ``(N, l)`` metres, ``(N,)`` radians (zeros for integrators).
    measured:
        ``(N, l)`` positions the controller saw, metres.
    velocity:
        ``(N, l)`` desired world velocity from the controller, m/s.
    command:
        Vehicle command: ``(N, 2)`` (v m/s, omega rad/s) for unicycles, ``(N, l)`` velocity for
        integrators.
    tasks, targets:
        The controller's active tasks and their other parties (see ``ControlOutput``).
    metrics:
        Flocking metrics of the true positions.
    measured_headings:
        ``(N,)`` headings the vehicle's heading controller saw, radians (what a recorder needs, with
        ``measured``, to replay the commands).
    wheels:
        ``(N, 2)`` wheel speeds of a wheeled vehicle in its plant's units (Khepera speed units),
        what the lab would send this tick; ``None`` for integrators.
    task_velocities:
        ``(N, K, l)`` each active task's own velocity (see ``ControlOutput``), m/s; empty when
        the controller does not fill them.
    """

    step: int
    t: float
    positions: np.ndarray
    headings: np.ndarray
    measured: np.ndarray
    velocity: np.ndarray
    command: np.ndarray
    tasks: np.ndarray
    targets: np.ndarray
    metrics: metrics.FlockMetrics
    measured_headings: np.ndarray | None = None
    wheels: np.ndarray | None = None
    task_velocities: np.ndarray | None = None


def run(
    controller: FleetController,
    vehicle: Vehicle,
    positions: np.ndarray,
    headings: np.ndarray | None,
    mission: Mission,
    steps: int,
    *,
    rng: np.random.Generator | int | None = None,
) -> Iterator[Tick]:
    """Simulate ``steps`` ticks, yielding one :class:`Tick` each.

    Parameters
    ----------
    controller:
        Any fleet controller (NSB, Olfati-Saber).
    vehicle:
        The vehicle model shared by the fleet.
    positions:
        ``(N, l)`` start positions, metres; ``l`` must match the vehicle's dimension.
    headings:
        ``(N,)`` start headings, radians; ``None`` means zeros.
    mission:
        Mission, metric parameters, period and measurement model.
    steps:
        Number of ticks.
    rng:
        Seed or generator of the measurement noise.
    """
    p = np.array(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != vehicle.dim:
        raise ConfigError(f"positions must be (N, {vehicle.dim}) for this vehicle, got {p.shape}")
    h = np.zeros(len(p)) if headings is None else np.array(headings, dtype=float)
    if h.shape != (len(p),):
        raise ConfigError(f"headings must be ({len(p)},), got {h.shape}")
    if steps < 0:
        raise ConfigError(f"steps must be >= 0, got {steps}")
    obstacles = mission.obstacles if mission.obstacles is not None else Obstacles.none(p.shape[1])
    sensor = Sensor(mission.noise, rng)
    clock = SimClock(mission.dt)
    previous: np.ndarray | None = None
    residual: np.ndarray | None = None
    for k in range(steps):
        t = clock.now
        measured, measured_h = sensor.measure(p, h)
        vel_measured = np.zeros_like(p) if previous is None else (measured - previous) / mission.dt
        previous = measured
        out = controller.step(measured, vel_measured, t, mission.rendezvous, obstacles)
        command, residual, wheels = vehicle.command(out.velocity, measured_h, residual)
        point = None if mission.rendezvous is None else mission.rendezvous.at(t)[0]
        # Without noise or delay the controller saw the true positions: its r-graph is theirs.
        pairs = out.pairs
        if pairs is not None and not (pairs.r == mission.r and np.array_equal(measured, p)):
            pairs = None
        yield Tick(
            step=k,
            t=t,
            positions=p,
            headings=h,
            measured=measured,
            velocity=out.velocity,
            command=command,
            tasks=out.tasks,
            targets=out.targets,
            metrics=metrics.measure(p, mission.d, mission.r, point, pairs=pairs),
            measured_headings=measured_h,
            wheels=wheels,
            task_velocities=out.task_velocities,
        )
        p, h = vehicle.integrate(p, h, command, mission.dt)
        clock.advance()


@dataclass(frozen=True)
class RunSummary:
    """Figures of a whole run, SI units.

    Attributes
    ----------
    final:
        Metrics of the last tick.
    convergence_time:
        First time (s) after which ``E / d^2`` stayed below the threshold to the end, or ``None``.
        A tick of two or more robots whose r-graph has no edge (no robot sees another) is not
        converged, although ``E`` is 0 there.
    connected_time:
        First time (s) after which the r-graph stayed connected to the end, or ``None``.
    min_distance:
        Smallest distance between two robots over all ticks, metres.
    collision_ticks:
        Number of ticks with two robots closer than the collision distance (a robot diameter).
    max_components:
        Largest number of r-graph components over the run (``final.components`` is the last).
    steps, sim_time, wall_time:
        Ticks simulated, simulated seconds, and wall-clock seconds taken.
    final_positions, final_headings:
        True state at the last tick.
    """

    final: metrics.FlockMetrics
    convergence_time: float | None
    connected_time: float | None
    min_distance: float
    collision_ticks: int
    max_components: int
    steps: int
    sim_time: float
    wall_time: float
    final_positions: np.ndarray
    final_headings: np.ndarray


def simulate(
    controller: FleetController,
    vehicle: Vehicle,
    positions: np.ndarray,
    headings: np.ndarray | None,
    mission: Mission,
    steps: int,
    *,
    collision_distance: float,
    rng: np.random.Generator | int | None = None,
    threshold: float = 0.01,
    progress: Callable[[int, int], None] | None = None,
    on_tick: Callable[[Tick], None] | None = None,
) -> RunSummary:
    """Run :func:`run` to the end and summarise it.

    Parameters
    ----------
    collision_distance:
        Two robot centres closer than this (metres: the robots' diameter, which the composition
        root takes from the robot model) count as a collision.
    threshold:
        Level of the normalised deviation energy ``E / d^2`` for the convergence time.
    progress:
        Called with ``(done, total)`` ticks after each tick.
    on_tick:
        Called with every :class:`Tick` as it is produced (a recorder).
    """
    if steps < 1:
        raise ConfigError(f"steps must be >= 1, got {steps}")
    if not (math.isfinite(collision_distance) and collision_distance >= 0):
        raise ConfigError(f"collision_distance must be >= 0 metres, got {collision_distance!r}")
    start = time.perf_counter()
    tracker = metrics.ConvergenceTracker(threshold)
    connected = metrics.ConvergenceTracker(1.5)  # components < 1.5: connected from then on
    closest = math.inf
    collisions = 0
    worst_components = 0
    for tick in run(controller, vehicle, positions, headings, mission, steps, rng=rng):
        if on_tick is not None:
            on_tick(tick)
        m = tick.metrics
        # E is a sum over the r-graph's edges: with none (no robot sees another) it is 0, which
        # says nothing about a lattice. Such a tick is not converged.
        alone = m.edges == 0 and tick.positions.shape[0] > 1
        tracker.update(tick.t, math.inf if alone else m.deviation_energy_normalized)
        connected.update(tick.t, m.components)
        closest = min(closest, m.min_distance)
        collisions += m.min_distance < collision_distance
        worst_components = max(worst_components, m.components)
        if progress is not None:
            progress(tick.step + 1, steps)
    m = tick.metrics  # the last tick: steps >= 1 was checked above
    return RunSummary(
        final=m,
        convergence_time=tracker.time,
        connected_time=connected.time,
        min_distance=closest,
        collision_ticks=int(collisions),
        max_components=worst_components,
        steps=steps,
        sim_time=tick.t,
        wall_time=time.perf_counter() - start,
        final_positions=tick.positions,
        final_headings=tick.headings,
    )
