"""The lab loop's costs: per-tick time of rendering, vision, control, driver and recording; frame-to-
command latency; the lab side's CPU share of one core at real time; ``--fast`` against real time;
the robot-side command jitter (interval between D commands arriving at the emulator minus 80 ms).

Run: ``python bench/loop.py [--seconds S]``. Real-time runs take ``S`` seconds each (7 and 30 robots).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

# This folder holds bench/control.py and bench/robots.py: keep it off the path, or they would
# shadow the packages of the same names.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import numpy as np  # noqa: E402

from flocklab.clock import MonotonicClock, SimulatedClock  # noqa: E402
from flocklab.demo_rig import build_demo_rig, demo_scenario  # noqa: E402
from flocklab.loop import run_loop  # noqa: E402
from flocklab.loop_record import LoopRecording, loop_manifest, recontrol_loop  # noqa: E402
from recordings.reader import RunLog  # noqa: E402


class Timed:
    """Wraps one method of an object and sums the seconds spent in it."""

    def __init__(self, obj: object, name: str) -> None:
        self.total = 0.0
        self.calls = 0
        inner = getattr(obj, name)

        def timed(*a, **k):
            t = time.perf_counter()
            try:
                return inner(*a, **k)
            finally:
                self.total += time.perf_counter() - t
                self.calls += 1

        setattr(obj, name, timed)


def measure(robots: int, seconds: float, fast: bool, folder: Path, kind: str = "emulated") -> dict[str, float]:
    clock = SimulatedClock() if fast else MonotonicClock()
    with build_demo_rig(clock, scenario=demo_scenario(robots), seconds=seconds, robots=kind) as rig:
        path = folder / f"loop-{robots}-{kind}-{'fast' if fast else 'rt'}.mcap"
        manifest = loop_manifest("bench", rig.settings, rig.parts.vehicle, cameras=[c.name for c in rig.cameras])
        rig.parts.recording = LoopRecording(path, manifest, rig.settings)
        # inline world: the renderer runs in the loop's reads; world process: it reports its own times
        render = [Timed(s.source, "read") for s in rig.parts.sources] if rig.process is None else []
        vision = Timed(rig.parts.tracker, "process")
        driver = Timed(rig.parts.link, "send_wheel_speeds")
        recording = Timed(rig.parts.recording, "record_tick")
        wall = time.perf_counter()
        cpu = time.process_time()
        s = run_loop(rig.parts, rig.settings, clock)
        wall = time.perf_counter() - wall
        arrivals = [np.array([r.t for r in emu.received if r.command is not None and r.command.letter == "D"])
                    for emu in rig.emulators or ()]
    t = time.perf_counter()
    recontrol_loop(RunLog.open(path))
    control = time.perf_counter() - t
    ticks = max(s.ticks, 1)
    jitter = np.concatenate([np.abs(np.diff(a[:-1]) - 0.08) for a in arrivals if len(a) > 3] or [np.zeros(0)])
    out = {
        "render_ms": 1e3 * (sum(r.total for r in render) if rig.process is None else sum(rig.process.render_s)) / ticks,
        "vision_ms": 1e3 * vision.total / ticks, "control_ms": 1e3 * control / ticks,
        "driver_ms": 1e3 * driver.total / max(driver.calls, 1), "recording_ms": 1e3 * recording.total / ticks,
        "sim_s": s.sim_time, "wall_s": wall, "cpu_s": time.process_time() - cpu,
        "lat_med_ms": 1e3 * (s.latency_median or 0), "lat_p99_ms": 1e3 * (s.latency_p99 or 0),
        "misses": s.deadline_misses, "jitter_p99_ms": 1e3 * float(np.quantile(jitter, 0.99)) if len(jitter) else float("nan"),
        "ticks": s.ticks, "E": s.final.deviation_energy_normalized if s.final else float("nan"),
    }
    # lab side per real second: tracker + control + driver + recording (no renderer, no emulator)
    lab = (vision.total + control + driver.total + recording.total)
    out["lab_cpu_share"] = lab / s.sim_time
    out["render_share_of_latency_ms"] = out["render_ms"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="bench-loop-"))
    rows = []
    for robots in (7, 30):
        for fast, kind in ((False, "emulated"), (True, "emulated"), (True, "simulated")):
            label = ("fast" if fast else "real time") + (" sim" if kind == "simulated" else "")
            rows.append((robots, label, measure(robots, args.seconds, fast, folder, kind)))
    print(f"{'robots':>6} {'clock':>9} | {'render':>7} {'vision':>7} {'control':>7} {'driver':>7} {'record':>7} ms/tick"
          f" | {'lat med':>7} {'lat p99':>7} ms | {'lab CPU':>7} | {'speed':>6} | {'jitter p99':>10} | misses  E/d^2")
    for robots, clock, m in rows:
        speed = m["sim_s"] / m["wall_s"]
        print(f"{robots:>6} {clock:>9} | {m['render_ms']:7.2f} {m['vision_ms']:7.2f} {m['control_ms']:7.2f} "
              f"{m['driver_ms']:7.2f} {m['recording_ms']:7.2f}        | {m['lat_med_ms']:7.2f} {m['lat_p99_ms']:7.2f}    | "
              f"{100 * m['lab_cpu_share'] if clock == 'real time' else float('nan'):6.1f}% | {speed:5.1f}x | "
              f"{m['jitter_p99_ms'] if clock == 'real time' else float('nan'):8.2f}ms | {m['misses']:6d}  {m['E']:.4f}")
    print("latency: frame timestamp (scene time, before rendering) to commands ready; includes the rendering.")
    print("lab CPU: tracker + control + driver call + recording, seconds per second of run (one core).")
    print("fast sim: simulated robots (robots.simulated.SimulatedFleet, no pty) on the simulated clock.")


if __name__ == "__main__":
    main()
