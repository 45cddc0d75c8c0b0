"""Simulation scenarios: a frozen configuration loaded from TOML, command-line overrides, and the
assembly of controller, vehicle, start configuration and mission for :mod:`control.simulator`.
The robot is :class:`robots.KheperaModel`, injected here into the simulator's unicycle.

A scenario is a built-in name (``flocklab/scenarios/<name>.toml``) or a path to a TOML file; the
built-in files are documented field by field and meant to be copied and edited. Units are SI
(metres, seconds), except where a field's name says degrees.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from control.errors import ConfigError
from control.interface import FleetController, Obstacles, Rendezvous
from control.noise import MeasurementNoise
from control.olfati import OlfatiParams, OlfatiSaberController
from control.params import NSBParams
from control.placement import random_headings, random_start
from control.simulator import Mission, RunSummary, Tick, simulate
from control.vehicles import HeadingMode, SingleIntegrator, Unicycle, Vehicle
from flocklab.toml_fields import (
    ROBOT_FIELDS,
    builtin_files,
    get,
    known,
    read_toml,
    resolve_file,
    robot_model,
    tables,
    vector,
    wrap,
)
from robots.model import KheperaModel

VEHICLES = ("integrator", "unicycle")
CONTROLLERS = ("nsb", "olfati")


@dataclass(frozen=True)
class Obstacle:
    """A circular (spherical) obstacle: centre (m) and radius (m)."""

    centre: tuple[float, ...]
    radius: float


@dataclass(frozen=True)
class Scenario:
    """Everything a simulated run needs, validated at load.

    Attributes
    ----------
    name, description:
        Identification, as printed in summaries.
    agents, dim:
        Number of robots and of space dimensions (2 or 3).
    vehicle, controller:
        ``"integrator"`` or ``"unicycle"``; ``"nsb"`` or ``"olfati"``.
    d, r:
        Lattice scale and interaction range, metres.
    dt, steps, seed:
        Control period (s), number of ticks, seed of the start configuration and the noise.
    start_side, start_centre, min_spacing:
        Edge of the square (cube) start area for ``agents`` robots (m), its centre (m), and the
        smallest distance between two start positions (m; at least a robot diameter).
    start_reach:
        ``None`` for a uniform random start; a distance (m, above ``min_spacing`` and at most
        ``r``) for a random *connected* start, each robot placed within that distance of one
        already placed, so the interaction graph is connected at the start.
    rendezvous, rendezvous_velocity:
        Rendez-vous point (m) and its velocity (m/s), or ``None`` for free flocking.
    obstacles, obstacle_margin:
        Obstacles, and the extra distance (m) beyond the radius a robot centre keeps from one.
    heading, look_ahead, heading_gain, dither:
        Unicycle heading controller and wheel-speed error feedback (see :mod:`control.vehicles`).
    robot:
        The robot model: wheel base, limits, wheel-speed grid, arc step and the diameter that
        sets the collision distance (integrators use only its ``v_max`` and diameter).
    noise:
        Measurement noise bounds and delay; ``noise_enabled`` switches the noise on (the delay
        always applies).
    convergence_threshold:
        Level of ``E / d^2`` for the convergence time.
    nsb, olfati:
        The two controllers' parameters (``d`` and ``r`` are the scenario's).
    """

    name: str
    description: str = ""
    agents: int = 7
    dim: int = 2
    vehicle: str = "unicycle"
    controller: str = "nsb"
    d: float = 0.25
    r: float = 0.30
    dt: float = 0.1
    steps: int = 600
    seed: int = 0
    start_side: float = 1.0
    start_centre: tuple[float, ...] = (0.0, 0.0)
    min_spacing: float = 0.08
    start_reach: float | None = None
    rendezvous: tuple[float, ...] | None = (0.0, 0.0)
    rendezvous_velocity: tuple[float, ...] | None = None
    obstacles: tuple[Obstacle, ...] = ()
    obstacle_margin: float = 0.08
    heading: HeadingMode = HeadingMode.LOOK_AHEAD
    look_ahead: float = 0.03
    heading_gain: float = 3.0
    dither: bool = True
    robot: KheperaModel = field(default_factory=KheperaModel)
    noise_enabled: bool = False
    noise: MeasurementNoise = field(default_factory=MeasurementNoise.lab)
    convergence_threshold: float = 0.01
    nsb: NSBParams = field(default_factory=NSBParams)
    olfati: OlfatiParams = field(default_factory=OlfatiParams)

    def __post_init__(self) -> None:
        _check(1 <= self.agents <= MAX_AGENTS, "agents", self.agents,
               f"must be an integer from 1 to {MAX_AGENTS}")
        _check(self.dim in (2, 3), "dim", self.dim, "must be 2 or 3")
        _check(self.vehicle in VEHICLES, "vehicle", self.vehicle, f"must be one of {VEHICLES}")
        _check(self.controller in CONTROLLERS, "controller", self.controller, f"must be one of {CONTROLLERS}")
        _check(not (self.vehicle == "unicycle" and self.dim != 2), "vehicle", self.vehicle,
               "unicycles move in the plane: use dim = 2 or vehicle = 'integrator'")
        for name in ("d", "r", "dt", "start_side", "obstacle_margin", "convergence_threshold"):
            value = getattr(self, name)
            _check(math.isfinite(value) and value > 0, name, value, "must be a positive number")
        _check(self.r > self.d, "r", self.r, f"must exceed d = {self.d}")
        _check(self.robot.v_max * self.dt < self.d, "dt", self.dt,
               f"is too long: a robot at full speed (vehicle.max_speed = {self.robot.v_max} m/s) would "
               f"move more than d = {self.d} m in one period")
        _check(isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0, "seed",
               self.seed, "must be an integer >= 0")
        for name in ("look_ahead", "heading_gain"):
            value = getattr(self, name)
            _check(math.isfinite(value) and value > 0, f"vehicle.{name}", value, "must be a positive number")
        points = [("start.centre", self.start_centre), ("rendezvous.position", self.rendezvous),
                  ("rendezvous.velocity", self.rendezvous_velocity),
                  *((f"obstacles[{k}].centre", ob.centre) for k, ob in enumerate(self.obstacles))]
        for name, point in points:
            if point is not None:
                _check(all(math.isfinite(x) and abs(x) <= MAX_COORDINATE_M for x in point), name, point,
                       f"must be finite and within {MAX_COORDINATE_M:g} (metres, m/s) of the origin")
        _check(self.steps >= 1, "steps", self.steps, "must be an integer >= 1")
        _check(self.min_spacing >= self.robot.diameter_m, "min_spacing", self.min_spacing,
               f"must be at least the robot diameter {self.robot.diameter_m} m")
        # Random sequential placement jams near n s^dim = 0.7 (side + s)^dim; stay well below it.
        _check(self.agents * self.min_spacing**self.dim <= 0.5 * (self.start_side + self.min_spacing) ** self.dim,
               "start.side", self.start_side,
               f"is too small for {self.agents} robots {self.min_spacing} m apart: enlarge it")
        if self.start_reach is not None:
            _check(self.min_spacing < self.start_reach <= self.r, "start.reach", self.start_reach,
                   f"must lie above start.min_spacing = {self.min_spacing} and at most r = {self.r}")
        _check(len(self.start_centre) == self.dim, "start.centre", self.start_centre, f"needs {self.dim} coordinates")
        if self.rendezvous is not None:
            _check(len(self.rendezvous) == self.dim, "rendezvous.position", self.rendezvous,
                   f"needs {self.dim} coordinates")
        if self.rendezvous_velocity is not None:
            _check(self.rendezvous is not None, "rendezvous.velocity", self.rendezvous_velocity,
                   "needs a rendez-vous point")
            _check(len(self.rendezvous_velocity) == self.dim, "rendezvous.velocity",
                   self.rendezvous_velocity, f"needs {self.dim} coordinates")
        for k, ob in enumerate(self.obstacles):
            _check(len(ob.centre) == self.dim, f"obstacles[{k}].centre", ob.centre, f"needs {self.dim} coordinates")
            _check(math.isfinite(ob.radius) and ob.radius > 0, f"obstacles[{k}].radius", ob.radius,
                   "must be a positive number")

    # -- assembly ------------------------------------------------------------------------------

    def nsb_params(self) -> NSBParams:
        """NSB parameters with the scenario's ``d`` and ``r``."""
        return dataclasses.replace(self.nsb, d=self.d, r=self.r)

    def olfati_params(self) -> OlfatiParams:
        """Olfati-Saber parameters with the scenario's ``d``, ``r`` and period."""
        return dataclasses.replace(self.olfati, d=self.d, r=self.r, period=self.dt,
                                   max_speed=self.robot.v_max)

    def make_controller(self, *, task_velocities: bool = True) -> FleetController:
        """A fresh fleet controller of the scenario's kind; ``task_velocities``: fill
        ``ControlOutput.task_velocities`` (a recorder logs them; a summary needs none)."""
        if self.controller == "olfati":
            return OlfatiSaberController(self.olfati_params())
        from control.fleet import NSBFleetController

        return NSBFleetController(self.nsb_params(), task_velocities=task_velocities)

    def make_vehicle(self) -> Vehicle:
        """The vehicle model shared by the fleet."""
        if self.vehicle == "integrator":
            return SingleIntegrator(self.dim, self.robot.v_max)
        return Unicycle(self.robot, self.heading, self.look_ahead, self.heading_gain, dither=self.dither)

    def make_mission(self) -> Mission:
        """Mission, period and measurement model."""
        rv = None
        if self.rendezvous is not None:
            velocity = None if self.rendezvous_velocity is None else np.array(self.rendezvous_velocity)
            rv = Rendezvous(np.array(self.rendezvous, dtype=float), velocity)
        if self.obstacles:
            obstacles = Obstacles(
                np.array([ob.centre for ob in self.obstacles], dtype=float),
                np.array([ob.radius + self.obstacle_margin for ob in self.obstacles]),
            )
        else:
            obstacles = Obstacles.none(self.dim)
        # The delay applies with or without the noise; the error bounds only when it is enabled.
        noise = self.noise if self.noise_enabled else MeasurementNoise(delay_ticks=self.noise.delay_ticks)
        return Mission(d=self.d, r=self.r, dt=self.dt, rendezvous=rv, obstacles=obstacles, noise=noise)

    def start(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Random start positions (N, dim), m, spaced by ``min_spacing`` (and connected within
        ``start_reach`` when set), and headings (N,), rad."""
        positions = random_start(self.agents, self.dim, self.start_side, self.min_spacing, rng,
                                 np.array(self.start_centre), reach=self.start_reach)
        return positions, random_headings(self.agents, rng)


def simulate_scenario(
    scenario: Scenario,
    *,
    progress: Callable[[int, int], None] | None = None,
    on_tick: Callable[[Tick], None] | None = None,
    task_velocities: bool | None = None,
) -> RunSummary:
    """Run a scenario from its seed: the random start and the noise both come from ``seed``.

    ``on_tick`` receives every :class:`control.simulator.Tick` (a recorder). ``task_velocities``:
    whether the ticks carry each task's velocity; by default only when ``on_tick`` is given (a
    recorder logs them; the figures' collector needs none).
    """
    rng = np.random.default_rng(scenario.seed)
    positions, headings = scenario.start(rng)
    with_tasks = on_tick is not None if task_velocities is None else task_velocities
    return simulate(scenario.make_controller(task_velocities=with_tasks), scenario.make_vehicle(), positions, headings,
                    scenario.make_mission(), scenario.steps, rng=rng,
                    collision_distance=scenario.robot.diameter_m,
                    threshold=scenario.convergence_threshold, progress=progress, on_tick=on_tick)


MAX_AGENTS = 100_000
"""Most robots of a scenario: the largest fleet the simulator is measured at (``bench/control.py``)."""

MAX_COORDINATE_M = 1e6
"""Largest coordinate of a start centre, rendez-vous point or obstacle, metres (and speed, m/s):
beyond it the squares of distances lose every digit of a robot's size."""


def _check(ok: bool, name: str, value: Any, rule: str) -> None:
    if not ok:
        raise ConfigError(f"field '{name}' = {value!r} {rule}")


# -- loading ---------------------------------------------------------------------------------------

_TOP = {"name", "description", "agents", "dim", "controller", "d", "r", "dt", "steps", "seed",
        "start", "rendezvous", "obstacles", "obstacle_margin", "vehicle", "noise", "metrics", "nsb",
        "olfati"}
_TABLES = {
    "start": {"side", "centre", "min_spacing", "reach"},
    "rendezvous": {"position", "velocity"},
    "vehicle": {"model", "heading", "look_ahead", "heading_gain", "dither"} | ROBOT_FIELDS,
    "noise": {"enabled", "position", "heading_deg", "delay_ticks"},
    "metrics": {"convergence_threshold"},
}


def builtin_names() -> list[str]:
    """Names of the scenarios shipped in ``flocklab/scenarios``."""
    return builtin_files("scenarios")


def resolve(spec: str) -> Path:
    """Path of a scenario given as a built-in name or a file path."""
    return resolve_file(spec, "scenarios", "scenario")


def load(spec: str) -> Scenario:
    """Load and validate a scenario; every error names the file and the field."""
    path = resolve(spec)
    data = read_toml(path)
    try:
        return from_mapping(data, default_name=path.stem)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def from_mapping(data: Mapping[str, Any], default_name: str = "scenario") -> Scenario:
    """Build a :class:`Scenario` from the TOML layout of the built-in files."""
    known(data, _TOP, "")
    for table, keys in _TABLES.items():
        if table in data:
            if not isinstance(data[table], Mapping):
                raise ConfigError(f"field '{table}' must be a table")
            known(data[table], keys, f"{table}.")
    kw: dict[str, Any] = {"name": get(data, "name", str, default_name)}
    kw["description"] = get(data, "description", str, "")
    for key in ("agents", "dim", "steps", "seed"):
        if key in data:
            kw[key] = get(data, key, int)
    for key in ("d", "r", "dt", "obstacle_margin"):
        if key in data:
            kw[key] = get(data, key, float)
    if "controller" in data:
        kw["controller"] = get(data, "controller", str)
    dim = kw.get("dim", 2)
    start = data.get("start", {})
    if "side" in start:
        kw["start_side"] = get(start, "side", float, prefix="start.")
    if "min_spacing" in start:
        kw["min_spacing"] = get(start, "min_spacing", float, prefix="start.")
    if "reach" in start:
        kw["start_reach"] = get(start, "reach", float, prefix="start.")
    kw["start_centre"] = vector(start, "centre", "start.", (0.0,) * dim)
    if "rendezvous" in data:
        rv = data["rendezvous"]
        kw["rendezvous"] = vector(rv, "position", "rendezvous.", None)
        kw["rendezvous_velocity"] = vector(rv, "velocity", "rendezvous.", None)
    else:
        kw["rendezvous"] = None
    kw["obstacles"] = _obstacles(data.get("obstacles", []))
    vehicle = data.get("vehicle", {})
    if "model" in vehicle:
        kw["vehicle"] = get(vehicle, "model", str, prefix="vehicle.")
    if "heading" in vehicle:
        mode = get(vehicle, "heading", str, prefix="vehicle.")
        modes = [m.value for m in HeadingMode]
        if mode not in modes:
            raise ConfigError(f"field 'vehicle.heading' = {mode!r} must be one of {modes}")
        kw["heading"] = HeadingMode(mode)
    for key in ("look_ahead", "heading_gain"):
        if key in vehicle:
            kw[key] = get(vehicle, key, float, prefix="vehicle.")
    if "dither" in vehicle:
        kw["dither"] = get(vehicle, "dither", bool, prefix="vehicle.")
    kw["robot"] = robot_model(vehicle, "vehicle.")
    noise = data.get("noise", {})
    kw["noise_enabled"] = get(noise, "enabled", bool, False, prefix="noise.")
    lab = MeasurementNoise.lab()
    kw["noise"] = wrap("noise.", MeasurementNoise, {
        "position_bound": get(noise, "position", float, lab.position_bound, prefix="noise."),
        "heading_bound": math.radians(get(noise, "heading_deg", float, 1.0, prefix="noise.")),
        "delay_ticks": get(noise, "delay_ticks", int, 0, prefix="noise."),
    })
    if "convergence_threshold" in data.get("metrics", {}):
        kw["convergence_threshold"] = get(data["metrics"], "convergence_threshold", float, prefix="metrics.")
    kw["nsb"] = _params(data, "nsb", NSBParams)
    kw["olfati"] = _params(data, "olfati", OlfatiParams)
    return Scenario(**kw)


def _obstacles(items: Any) -> tuple[Obstacle, ...]:
    out = []
    for _, prefix, item in tables(items, "obstacles", {"centre", "radius"}):
        centre = vector(item, "centre", prefix, None)
        if centre is None:
            raise ConfigError(f"field '{prefix}centre' is missing")
        out.append(Obstacle(centre, get(item, "radius", float, prefix=prefix)))
    return tuple(out)


def _params(data: Mapping[str, Any], table: str, cls: type) -> Any:
    values = data.get(table, {})
    if not isinstance(values, Mapping):
        raise ConfigError(f"field '{table}' must be a table")
    for key in ("d", "r", "period", "max_speed"):
        if key in values:
            raise ConfigError(f"field '{table}.{key}' is set by the scenario, not in [{table}]")
    return wrap(f"{table}.", cls, dict(values))


# -- command-line overrides ------------------------------------------------------------------------


def _fit(vector: tuple[float, ...] | None, dim: int) -> tuple[float, ...] | None:
    """A file's vector cut or padded with zeros to ``dim`` coordinates, when --dim changed it."""
    if vector is None:
        return None
    return tuple(vector[:dim]) + (0.0,) * max(0, dim - len(vector))


def with_overrides(
    scenario: Scenario,
    *,
    agents: int | None = None,
    dim: int | None = None,
    vehicle: str | None = None,
    controller: str | None = None,
    rendezvous: tuple[float, ...] | None | str = "keep",
    rendezvous_velocity: tuple[float, ...] | None = None,
    obstacles: tuple[Obstacle, ...] | None = None,
    steps: int | None = None,
    dt: float | None = None,
    seed: int | None = None,
    noise: bool | None = None,
    delay_ticks: int | None = None,
) -> Scenario:
    """The scenario with the command line's options applied, validated again.

    ``agents`` grows the start area so the density (robots per unit area, or volume in 3-D) stays
    the scenario's: the side becomes ``side / N0^(1/dim0) * N^(1/dim)``. ``dim`` pads (or cuts) the
    file's start centre, rendez-vous and obstacles with zeros. ``rendezvous`` is a point, ``None``
    for free flocking, or ``"keep"``.
    """
    changes: dict[str, Any] = {}
    new_dim = scenario.dim if dim is None else dim
    new_agents = scenario.agents if agents is None else agents
    if new_dim != scenario.dim or new_agents != scenario.agents:
        spacing = scenario.start_side / scenario.agents ** (1.0 / scenario.dim)
        changes["start_side"] = spacing * max(new_agents, 1) ** (1.0 / new_dim)
    if new_dim != scenario.dim:
        changes["start_centre"] = _fit(scenario.start_centre, new_dim)
        changes["rendezvous"] = _fit(scenario.rendezvous, new_dim)
        changes["rendezvous_velocity"] = _fit(scenario.rendezvous_velocity, new_dim)
        changes["obstacles"] = tuple(Obstacle(_fit(o.centre, new_dim), o.radius) for o in scenario.obstacles)
    if not isinstance(rendezvous, str):
        changes["rendezvous"] = rendezvous
        if rendezvous is None:
            changes["rendezvous_velocity"] = None
    if rendezvous_velocity is not None:
        changes["rendezvous_velocity"] = rendezvous_velocity
    if obstacles is not None:
        changes["obstacles"] = obstacles
    for key, value in (("agents", agents), ("dim", dim), ("vehicle", vehicle), ("controller", controller),
                       ("steps", steps), ("dt", dt), ("seed", seed), ("noise_enabled", noise)):
        if value is not None:
            changes[key] = value
    if delay_ticks is not None:
        changes["noise"] = dataclasses.replace(scenario.noise, delay_ticks=delay_ticks)
    return dataclasses.replace(scenario, **changes)
