"""``flocklab demo``: the whole lab with no hardware (emulated robots on ptys, synthetic cameras,
the real tracker, per-robot NSB controllers, the real driver), recorded, with an ``.rrd`` at the end."""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from control.errors import ConfigError
from flocklab.cli import CliError
from flocklab.commands import add_command
from flocklab.clock import MonotonicClock, SimulatedClock
from flocklab.demo_rig import build_demo_rig, command_jitter, demo_scenario
from flocklab.loop import LoopSummary, run_loop
from flocklab.loop_record import LoopRecording, loop_manifest
from flocklab.recording import calibration_texts
from flocklab.scenes import table_bounds
from flocklab.viewer_options import live_view, viewer_target
from recordings.errors import RecordingError, RunExistsError
from recordings.rerun_sinks import DEFAULT_PORT
from vision.marker_files import default_markers_dict


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``demo`` sub-command."""
    parser = add_command(
        subparsers, "demo",
        description="Run the paper's flocking experiment with vision in the loop and no hardware: emulated "
        "Khepera IIs on pseudo-terminals moving in one world, two synthetic cameras rendering it, the real "
        "tracker, one NSB controller per robot on its local view, the real serial driver. Records the run "
        "and writes an .rrd to open in rerun.")
    parser.add_argument("--robots", type=int, default=7, help="number of robots, 1..30 (default 7, the paper's)")
    parser.add_argument("--obstacle", action="append", default=[], metavar="X,Y,R",
                        help="a circular obstacle, metres (repeatable; write --obstacle=-0.3,0,0.05 for a negative X)")
    parser.add_argument("--moving-rendezvous", metavar="VX,VY", help="the rendez-vous point moves at this velocity, m/s")
    parser.add_argument("--seconds", type=float, default=40.0, help="run time, s (default 40)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random start")
    parser.add_argument("--fast", action="store_true",
                        help="simulated clock: as fast as the machine allows, deterministic for the seed")
    parser.add_argument("--dry-run", action="store_true", help="compute and record commands, send none")
    parser.add_argument("--record", type=Path, metavar="RUN.mcap", help="the run log (default: a temporary folder)")
    parser.add_argument("--record-frames-every", type=int, metavar="N", help="record the camera frames every N vision ticks")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing run log or .rrd")
    parser.add_argument("--rrd", type=Path, metavar="RUN.rrd", help="the rerun file (default: beside the run log)")
    parser.add_argument("--json", action="store_true", help="print one JSON object at the end")
    live = parser.add_argument_group("live rerun viewer (the .rrd is written at the end in any case)")
    one = live.add_mutually_exclusive_group()
    one.add_argument("--spawn", action="store_true", help="start a rerun viewer on this machine and stream the run to it")
    one.add_argument("--serve", action="store_true",
                     help="host a rerun gRPC server; connect with 'rerun --connect URL' (the URL is printed)")
    live.add_argument("--serve-host", default="127.0.0.1", metavar="HOST",
                      help="address --serve binds (default 127.0.0.1, this machine only)")
    live.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"TCP port of --spawn and --serve (default {DEFAULT_PORT})")
    parser.set_defaults(handler=run, save=None)


def _numbers(option: str, text: str, count: int) -> tuple[float, ...]:
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise CliError(f"{option} {text!r}: expected {count} comma-separated numbers") from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise CliError(f"{option} {text!r}: expected {count} finite numbers")
    return values


def _status_line(s: dict[str, Any]) -> str:
    e = s["energy_normalized"]
    lat = s["latency"]
    rate = s["tick_rate"]
    return (f"\r t {s['t']:6.1f} s  {'-' if rate is None else f'{rate:5.1f}'} ticks/s  robots ok {s['ok']} "
            f"stopped {s['stale']} links lost {s['lost_links']}  E/d^2 {'-' if e is None else f'{e:.4f}'}  "
            f"latency {'-' if lat is None else f'{lat * 1e3:.1f} ms'}   ")


def _text(d: dict[str, Any]) -> str:
    def cm(x: float | None) -> str:
        return "-" if x is None else f"{x * 100:.2f} cm"

    def ms(x: float | None) -> str:
        return "-" if x is None else f"{x * 1e3:.1f} ms"

    e = d["deviation_energy_normalized"]
    conv = d["convergence_time"]
    return "\n".join([
        f"demo {d['scenario']}: {d['agents']} robots, {d['steps']} vision ticks in {d['sim_time']:.1f} s "
        f"({d['clock']} clock, {d['wall_time']:.1f} s wall), stopped by {d['stopped_by']}",
        f"  E/d^2 {'-' if e is None else f'{e:.4f}'}   lattice tolerance {cm(d['delta'])}   components {d['components']}"
        f"   convergence {'-' if conv is None else f'{conv:.1f} s'}",
        f"  minimum distance {cm(d['min_distance'])} ({d['collisions']} ticks with a collision)",
        f"  latency frame delivered->command median {ms(d['latency_median'])} p99 {ms(d['latency_p99'])}; "
        f"pose age at send median {ms(d['send_age_median'])}; deadline misses {d['deadline_misses']}",
        f"  world {d['world']}: rendering median {ms(d['render_median'])}; capture->command median "
        f"{ms(d['capture_latency_median'])}; command jitter at the robots p99 {ms(d['command_jitter_p99'])}",
        f"  robots stopped and confirmed: {len(d['robots_stopped'])}/{d['agents']}; link-lost events {d['link_lost_events']}",
        f"  recording {d['recording']}" + (f"   rerun {d['rrd']}" if d.get("rrd") else ""),
    ])


def run(args: argparse.Namespace) -> int:
    """Handler of ``flocklab demo``."""
    if not 1 <= args.robots <= 30:
        raise CliError(f"--robots {args.robots}: 1..30 (the built-in markers)")
    if not (math.isfinite(args.seconds) and args.seconds > 0):
        raise CliError(f"--seconds {args.seconds}: must be positive")
    if args.record_frames_every is not None and args.record_frames_every < 1:
        raise CliError(f"--record-frames-every {args.record_frames_every}: must be >= 1")
    obstacles = [_numbers("--obstacle", o, 3) for o in args.obstacle]
    for o, text in zip(obstacles, args.obstacle, strict=True):
        if o[2] <= 0:
            raise CliError(f"--obstacle {text!r}: the radius must be positive")
    moving = None if args.moving_rendezvous is None else _numbers("--moving-rendezvous", args.moving_rendezvous, 2)
    try:
        sc = demo_scenario(args.robots, obstacles=obstacles, moving_rendezvous=moving, seed=args.seed)  # type: ignore[arg-type]
    except ConfigError as exc:
        raise CliError(f"options: {exc}") from None
    path = args.record if args.record is not None else Path(tempfile.mkdtemp(prefix="flocklab-demo-")) / "demo.mcap"
    rrd = args.rrd if args.rrd is not None else path.with_suffix(".rrd")
    if rrd.exists() and not args.overwrite:
        raise CliError(f"--rrd: {rrd} exists (--overwrite replaces it)", 2)
    clock = SimulatedClock() if args.fast else MonotonicClock()
    tty = sys.stdout.isatty() and not args.json
    with build_demo_rig(clock, scenario=sc, seconds=args.seconds, dry_run=args.dry_run,
                        frames_every=args.record_frames_every) as rig:
        manifest = loop_manifest("demo", rig.settings, rig.parts.vehicle, cameras=[c.name for c in rig.cameras],
                                 calibration=calibration_texts(rig.cameras), markers=default_markers_dict(args.robots),
                                 extra={"demo": {"robots": args.robots, "seconds": args.seconds, "fast": args.fast,
                                                 "obstacles": [list(o) for o in obstacles],
                                                 "moving_rendezvous": None if moving is None else list(moving)}},
                                 seeds={"scenario": sc.seed})
        try:
            rig.parts.recording = LoopRecording(path, manifest, rig.settings, overwrite=args.overwrite,
                                                bounds=table_bounds(rig.table))
        except RunExistsError as exc:
            raise CliError(f"--record: {exc} (--overwrite replaces it)", 2) from None
        except (RecordingError, OSError) as exc:
            raise CliError(f"--record: {exc}", 1) from None
        status = (lambda s: (sys.stdout.write(_status_line(s)), sys.stdout.flush())) if tty else None
        target = viewer_target(args)
        if target is not None:
            rig.parts.live = live_view(target, who="flocklab demo", cameras=[c.name for c in rig.cameras],
                                       robot_ids=rig.settings.robot_ids, bounds=table_bounds(rig.table),
                                       heading_m=rig.markers.heading_offset_m,
                                       robot_radius_m=rig.parts.vehicle.plant.diameter_m / 2)
        try:
            summary: LoopSummary = run_loop(rig.parts, rig.settings, clock, status=status)
        finally:
            if rig.parts.live is not None:
                rig.parts.live.close()
        jitter = command_jitter(rig.command_arrivals(), rig.settings.command_period) if rig.fleet else (None, None)
        render = rig.render_seconds()
        if tty:
            sys.stdout.write("\n")
    from recordings.reader import RunLog
    from recordings.rerun_export import export_rrd

    export_rrd(RunLog.open(path), rrd, cameras={c.name: c for c in rig.cameras},
               marker_height_m=rig.markers.height_m, overwrite=True)
    data = summary.to_json()
    data["rrd"] = str(rrd)
    data["world"] = rig.world_mode
    data["command_jitter_median"], data["command_jitter_p99"] = jitter
    data["render_median"] = float(np.median(render)) if render else None
    data["render_p99"] = float(np.quantile(render, 0.99)) if render else None
    if args.json:
        json.dump(data, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(_text(data))
    return 0 if summary.stop_confirmed else 1
