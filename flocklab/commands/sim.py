"""``flocklab sim``: run a flocking scenario in the kinematic simulator and report its metrics."""

from __future__ import annotations

import argparse
import json
import math
import re
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from control.errors import ConfigError, ControlError
from control.simulator import RunSummary, Tick
from flocklab import scenario as scen
from flocklab.cli import CliError, seed, write_stdout
from flocklab.commands import add_command
from flocklab.progress import Progress
from flocklab.viewer_options import add_viewer_options, viewer_target
from recordings.errors import RecordingError, RunExistsError

if TYPE_CHECKING:
    from flocklab.run_trace import RunTrace


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``sim`` sub-command."""
    parser = add_command(
        subparsers, "sim",
        description="Simulate a flocking scenario (a built-in name or a TOML file) and print the "
        "final deviation energy, lattice tolerance, connectivity, minimum distance and "
        f"convergence time. Built-in scenarios: {', '.join(scen.builtin_names())}.",
    )
    parser.add_argument("scenario", help="built-in scenario name or path to a scenario TOML file")
    parser.add_argument("--agents", type=int, metavar="N",
                        help="number of robots; the start area grows so the density stays the scenario's")
    parser.add_argument("--dim", type=int, choices=(2, 3), help="space dimension (3 needs --vehicle integrator)")
    parser.add_argument("--vehicle", choices=scen.VEHICLES, help="vehicle model of every robot")
    parser.add_argument("--controller", choices=scen.CONTROLLERS,
                        help="nsb (the paper's) or olfati (Olfati-Saber 2006, Algorithm 2)")
    parser.add_argument("--rendezvous", metavar="X,Y[,Z]|none",
                        help="rendez-vous point in metres, or 'none' for flocking without one "
                        "(write --rendezvous=-1,0 when the first coordinate is negative)")
    parser.add_argument("--moving-rendezvous", metavar="VX,VY[,VZ]",
                        help="make the rendez-vous point move at this velocity, m/s, from its position "
                        "at t = 0 (the scenario's or --rendezvous)")
    parser.add_argument("--obstacle", action="append", metavar="X,Y[,Z],RADIUS", default=[],
                        help="a circular obstacle: centre and radius in metres (repeatable; write "
                        "--obstacle=-0.5,0,0.05 when the first coordinate is negative)")
    parser.add_argument("--steps", type=int, help="number of control periods to simulate (default: the scenario's)")
    parser.add_argument("--dt", type=float, help="control period in seconds (default: the scenario's, 0.1 in the built-ins)")
    parser.add_argument("--seed", type=seed, help="seed of the random start and of the noise (default: the scenario's)")
    parser.add_argument("--noise", action="store_true", default=None,
                        help="measurement noise of the paper's vision system (0.5 cm, 1 deg)")
    parser.add_argument("--delay", type=int, metavar="TICKS", help="measurement delay in control periods")
    parser.add_argument("--json", action="store_true", help="print one JSON object (SI units) instead of a summary")
    parser.add_argument("--record", type=Path, metavar="RUN.mcap",
                        help="record every tick to this run log (see docs/recordings.md)")
    parser.add_argument("--record-frames-every", type=int, metavar="N",
                        help="with --record or a viewer: also render the two synthetic cameras every N ticks "
                        "and record their JPEG frames (2-D scenarios, at most 30 robots)")
    parser.add_argument("--plot", type=Path, metavar="DIR",
                        help="write the run's figures into this folder as PNG and SVG: the paths with the final "
                        "lattice edges, and E/d^2, delta and components over time (see docs/figures.md)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing --record run file, --save recording or --plot figures")
    add_viewer_options(parser)
    parser.set_defaults(handler=run)


def _vector(option: str, text: str, dims: tuple[int, ...]) -> tuple[float, ...]:
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise CliError(f"{option} {text!r}: expected comma-separated numbers") from None
    if len(values) not in dims or not all(math.isfinite(v) for v in values):
        want = " or ".join(str(d) for d in dims)
        raise CliError(f"{option} {text!r}: expected {want} finite numbers")
    return values


def _scenario(args: argparse.Namespace) -> scen.Scenario:
    """The scenario file with the options applied; errors name the option or the file's field."""
    for option, value, low in (("--agents", args.agents, 1), ("--steps", args.steps, 1), ("--delay", args.delay, 0)):
        if value is not None and value < low:
            raise CliError(f"{option} {value}: must be >= {low}")
    if args.dt is not None and not (math.isfinite(args.dt) and args.dt > 0):
        raise CliError(f"--dt {args.dt}: must be a positive number of seconds")
    try:
        base = scen.load(args.scenario)
    except ConfigError as exc:
        raise CliError(str(exc)) from None
    dim = base.dim if args.dim is None else args.dim
    rendezvous: Any = "keep"
    if args.rendezvous is not None:
        rendezvous = None if args.rendezvous == "none" else _vector("--rendezvous", args.rendezvous, (dim,))
    velocity = None
    if args.moving_rendezvous is not None:
        velocity = _vector("--moving-rendezvous", args.moving_rendezvous, (dim,))
        if rendezvous is None or (rendezvous == "keep" and base.rendezvous is None):
            raise CliError("--moving-rendezvous needs a rendez-vous point (--rendezvous X,Y)")
    obstacles = None
    if args.obstacle:
        obstacles = []
        for text in args.obstacle:
            values = _vector("--obstacle", text, (dim + 1,))
            if values[-1] <= 0:
                raise CliError(f"--obstacle {text!r}: the radius must be positive")
            obstacles.append(scen.Obstacle(values[:-1], values[-1]))
        obstacles = tuple(obstacles)
    try:
        return scen.with_overrides(
            base, agents=args.agents, dim=args.dim, vehicle=args.vehicle, controller=args.controller,
            rendezvous=rendezvous, rendezvous_velocity=velocity, obstacles=obstacles, steps=args.steps,
            dt=args.dt, seed=args.seed, noise=args.noise, delay_ticks=args.delay,
        )
    except ConfigError as exc:
        raise CliError(f"{_option_of(exc, args)}: {exc}") from None


_OPTIONS = {"agents": "--agents", "start.side": "--agents", "dim": "--dim", "vehicle": "--vehicle/--dim",
            "controller": "--controller", "rendezvous.position": "--rendezvous",
            "rendezvous.velocity": "--moving-rendezvous", "steps": "--steps", "dt": "--dt", "seed": "--seed"}


def _option_of(exc: ConfigError, args: argparse.Namespace) -> str:
    """The option behind a scenario field's error (or the scenario file, when no option set it)."""
    match = re.search(r"field '([^']+)'", str(exc))
    name = match.group(1) if match else ""
    if name.startswith("obstacles["):
        return "--obstacle" if args.obstacle else args.scenario
    option = _OPTIONS.get(name)
    if option is None:
        return args.scenario
    given = {"--agents": args.agents, "--dim": args.dim, "--vehicle/--dim": args.vehicle or args.dim,
             "--controller": args.controller, "--rendezvous": args.rendezvous,
             "--moving-rendezvous": args.moving_rendezvous, "--steps": args.steps, "--dt": args.dt,
             "--seed": args.seed}
    return option if given.get(option) is not None else args.scenario


def _number(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def report(sc: scen.Scenario, summary: RunSummary) -> dict[str, Any]:
    """The run's figures as a JSON-ready dict, SI units (metres, m^2, seconds)."""
    f = summary.final
    return {
        "scenario": sc.name,
        "agents": sc.agents,
        "dim": sc.dim,
        "vehicle": sc.vehicle,
        "controller": sc.controller,
        "seed": sc.seed,
        "dt": sc.dt,
        "steps": summary.steps,
        "sim_time": round(summary.sim_time, 9),
        "d": sc.d,
        "r": sc.r,
        "deviation_energy": f.deviation_energy,
        "deviation_energy_normalized": f.deviation_energy_normalized,
        "delta": f.delta,
        "edges": f.edges,
        "components": f.components,
        "connected_time": summary.connected_time,
        "min_distance": _number(summary.min_distance),
        "final_min_distance": _number(f.min_distance),
        "collisions": summary.collision_ticks,
        "centroid_to_rendezvous": f.centroid_to_rendezvous,
        "convergence_threshold": sc.convergence_threshold,
        "convergence_time": summary.convergence_time,
        "wall_time": summary.wall_time,
    }


def checked_report(sc: scen.Scenario, summary: RunSummary) -> dict[str, Any]:
    """:func:`report`, refusing a run whose figures are not finite (``CliError``, exit code 1):
    what ``flocklab sim --json`` prints, and each run of ``flocklab sweep``."""
    data = report(sc, summary)
    bad = sorted(k for k, v in data.items() if isinstance(v, float) and not math.isfinite(v))
    if bad:
        raise CliError(f"the run gave non-finite figures ({', '.join(f'{k} = {data[k]}' for k in bad)}): "
                       "the robots left any sensible range; check the scenario's distances and speeds", 1)
    return data


def _summary_text(data: dict[str, Any]) -> str:
    def m(x: float | None) -> str:
        return "-" if x is None else f"{x * 100:.2f} cm"

    conv = data["convergence_time"]
    rv = data["centroid_to_rendezvous"]
    lines = [
        f"scenario {data['scenario']}: {data['agents']} {data['vehicle']}s in {data['dim']}-D, "
        f"controller {data['controller']}, seed {data['seed']}, {data['steps']} steps of {data['dt']} s",
        f"  deviation energy E   {data['deviation_energy']:.3e} m^2   E/d^2 {data['deviation_energy_normalized']:.4f}",
        f"  lattice tolerance    {m(data['delta'])}   edges {data['edges']}   components {data['components']}"
        + (f" (connected since {data['connected_time']:.1f} s)" if data["connected_time"] is not None else ""),
        f"  minimum distance     {m(data['min_distance'])} over the run ({data['collisions']} ticks with a collision)",
        f"  centroid to rv point {m(rv) if rv is not None else 'no rendez-vous'}",
        f"  convergence time     "
        + (f"{conv:.1f} s (E/d^2 < {data['convergence_threshold']})" if conv is not None else
           f"not converged (E/d^2 < {data['convergence_threshold']})"),
        f"  wall time            {data['wall_time']:.2f} s for {data['sim_time'] + data['dt']:.1f} s simulated",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Handler of ``flocklab sim``."""
    sc = _scenario(args)
    every = args.record_frames_every
    target = viewer_target(args, overwrite=args.overwrite)
    if every is not None and args.record is None and target is None:
        raise CliError("--record-frames-every: needs --record RUN.mcap or a viewer (--save, --spawn, --serve)")
    if every is not None and every < 1:
        raise CliError(f"--record-frames-every {every}: must be >= 1")
    collector = None
    if args.plot is not None:
        from flocklab.figure_files import check_plot_dir
        from flocklab.figures_run import RUN_FIGURES
        from flocklab.run_trace import SimTraceCollector

        check_plot_dir(args.plot, RUN_FIGURES, option="--plot", force=args.overwrite, force_flag="--overwrite")
        collector = SimTraceCollector(sc)
    with tempfile.TemporaryDirectory(prefix="flocklab-sim-") as tmp:
        # The viewer is sent the run's recording (the one asked for, or a temporary one): what it
        # shows is what a replay of the run shows.
        record = args.record if args.record is not None or target is None else Path(tmp) / "run.mcap"
        summary = _simulate(sc, record, args.overwrite, every, collector)
        if target is not None:
            from flocklab.run_files import open_run, send_to_viewer

            send_to_viewer(open_run(record), target, who="flocklab sim")
    data = checked_report(sc, summary)
    if collector is not None:
        _plot(collector.trace(summary), args.plot, force=args.overwrite)
    if args.json:
        text = json.dumps(data, allow_nan=False) + "\n"
    else:
        text = _summary_text(data) + "\n"
    write_stdout(text)
    return 0


def _plot(trace: RunTrace, out_dir: Path, *, force: bool) -> None:
    from flocklab.figures_run import plot_run

    try:
        plot_run(trace, out_dir, force=force)
    except (OSError, ValueError) as exc:
        raise CliError(f"--plot {out_dir}: cannot write the figures ({exc})", 1) from None


def _simulate(sc: scen.Scenario, record: Path | None, overwrite: bool, every: int | None,
              on_tick: Callable[[Tick], None] | None = None) -> RunSummary:
    try:
        with Progress(sc.steps, "steps") as bar:
            if record is None:
                return scen.simulate_scenario(sc, progress=bar.update_to, on_tick=on_tick, task_velocities=False)
            from flocklab.recording import record_simulation

            return record_simulation(sc, record, overwrite=overwrite, frames_every=every, progress=bar.update_to,
                                     on_tick=on_tick)
    except ConfigError as exc:
        raise CliError(str(exc), 2) from None
    except ControlError as exc:
        raise CliError(f"{sc.name}: the simulation failed: {exc}", 1) from None
    except ValueError as exc:
        raise CliError(f"--record-frames-every: {exc}") from None
    except RunExistsError as exc:
        raise CliError(f"--record: {exc} (--overwrite replaces it)", 2) from None
    except RecordingError as exc:
        raise CliError(f"--record: {exc}", 1) from None
