"""The lab loop's costs and timing, with the world (emulated robots and renderer) in its own process.

Per vision tick, ms: rendering (in the world process, or in the lab's thread with ``--fast``),
the lab's wait for the frames after its trigger, vision (tracker), control (re-run from the
recording), the driver's send call and recording. Frame-to-command latency from the frames'
delivery to the lab (median, p99), and from their capture (rendering included). The lab process's
CPU share of one core at real time (its whole process time but this bench's sampler thread:
tracker, control, driver threads, ticker, recording; the world is another process, its time is not
counted), and how it splits between the loop's own
thread (vision tick: tracker, control, recording), the command ticker and the driver's robot
threads (from each thread's run time in ``/proc/self/task/*/schedstat``). Robot-side command jitter (interval between D
commands arriving at the emulators minus 80 ms, measured in the world process) beside the lab-side
jitter of the ticker's send calls. ``--fast`` (simulated clock, world inline, rendering included)
against real time.

Run: ``python bench/loop.py [--seconds S] [--busy N] [--robots 7 30] [--compare]``. Each real-time
run takes ``S`` seconds plus the world's start; ``--busy N`` runs them again beside N CPU-bound
processes (ended on exit). ``--compare`` runs, in real time, the measures that hold the command
period one after the other, from none (the interpreter's default 5 ms switch interval, robot threads
that write their own commands, the ordinary scheduling policy) to all (the demo's default).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

# This folder holds bench/control.py and bench/robots.py: keep it off the path, or they would
# shadow the packages of the same names.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import numpy as np  # noqa: E402

from flocklab.clock import MonotonicClock, SimulatedClock  # noqa: E402
from flocklab.demo_rig import build_demo_rig, command_jitter, demo_scenario  # noqa: E402
from flocklab.loop import run_loop  # noqa: E402
from flocklab.loop_record import LoopRecording, loop_manifest, recontrol_loop  # noqa: E402
from recordings.reader import RunLog  # noqa: E402

BUSY = "while True: pass"

#: ``--compare``: (name, switch interval s, write-ahead, real-time scheduling: "" none, "all" the
#: robots, ticker and driver threads on SCHED_FIFO and the vision tick and renderer at a lower nice
#: value), each step adding one measure; the last, write-ahead, is the driver's default.
STEPS = (("none", 0.005, False, ""), ("switch 1 ms", 0.001, False, ""), ("+ FIFO io, nice", 0.001, False, "all"),
         ("+ write-ahead", 0.001, True, "all"))


class Timed:
    """Wraps one method of an object; sums the seconds spent in it and keeps each call's start.
    A ``before_replies`` callback's time (the command ticker's reply hold) is left out."""

    def __init__(self, obj: object, name: str) -> None:
        self.total = 0.0
        self.calls = 0
        self.starts: list[float] = []
        inner = getattr(obj, name)

        def timed(*a, **k):
            t = time.perf_counter()
            self.starts.append(t)
            held = [0.0]
            hold = k.get("before_replies")
            if hold is not None:  # the caller's wait inside the call (the ticker's reply hold): not its work

                def timed_hold() -> object:
                    h = time.perf_counter()
                    try:
                        return hold()
                    finally:
                        held[0] += time.perf_counter() - h

                k["before_replies"] = timed_hold
            try:
                return inner(*a, **k)
            finally:
                self.total += time.perf_counter() - t - held[0]
                self.calls += 1

        setattr(obj, name, timed)


class ThreadCPU:
    """Run time (s) of this process's threads by role, sampled from ``/proc/self/task/*/schedstat``
    every ``every`` seconds until :meth:`stop` (a thread's last sample stands for it once it ends)."""

    ROLES = (("flocklab-command-ticker", "ticker"), ("khepera ", "driver"), ("MainThread", "loop"),
             ("bench-cpu-sampler", "bench"))

    def __init__(self, every: float = 0.2) -> None:
        self._first = self._sample()
        self._last = dict(self._first)
        self._names: dict[int, str] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(every,), name="bench-cpu-sampler", daemon=True)
        self._thread.start()

    @staticmethod
    def _sample() -> dict[int, int]:
        out = {}
        for tid in os.listdir("/proc/self/task"):
            try:
                with open(f"/proc/self/task/{tid}/schedstat") as f:
                    out[int(tid)] = int(f.read().split()[0])
            except (OSError, ValueError, IndexError):
                pass  # the thread ended meanwhile
        return out

    def _run(self, every: float) -> None:
        while True:
            self._names.update({t.native_id: t.name for t in threading.enumerate() if t.native_id is not None})
            self._last.update(self._sample())
            if self._stop.wait(every):
                return

    def stop(self) -> dict[str, float]:
        """Seconds of run time per role (``loop``, ``ticker``, ``driver``, ``bench``: this sampler,
        ``other``) since the start."""
        self._stop.set()
        self._thread.join()
        self._last.update(self._sample())
        roles: dict[str, float] = defaultdict(float)
        for tid, ns in self._last.items():
            name = self._names.get(tid, "")
            role = next((r for prefix, r in self.ROLES if name.startswith(prefix)), "other")
            roles[role] += 1e-9 * (ns - self._first.get(tid, 0))
        return roles


def _q(values, q: float) -> float:
    return 1e3 * float(np.quantile(values, q)) if len(values) else float("nan")


def measure(robots: int, seconds: float, fast: bool, folder: Path, tag: str,
            step: tuple[str, float, bool, str] | None = None, kind: str = "emulated") -> dict[str, float]:
    clock = SimulatedClock() if fast else MonotonicClock()
    realtime = True if step is None else bool(step[3])
    with build_demo_rig(clock, scenario=demo_scenario(robots), seconds=seconds, realtime=realtime,
                        robots=kind) as rig:
        if step is not None:
            rig.settings = dataclasses.replace(rig.settings, switch_interval=step[1])
            rig.fleet.config = dataclasses.replace(rig.fleet.config, write_ahead=step[2])
        path = folder / f"loop-{robots}-{tag}.mcap"
        manifest = loop_manifest("bench", rig.settings, rig.parts.vehicle, cameras=[c.name for c in rig.cameras])
        rig.parts.recording = LoopRecording(path, manifest, rig.settings)
        read = [Timed(s, "read") for s in rig.parts.sources]
        vision = Timed(rig.parts.tracker, "process")
        driver = Timed(rig.parts.link, "send_wheel_speeds")
        recording = Timed(rig.parts.recording, "record_tick")
        wall = time.perf_counter()
        cpu = time.process_time()
        threads = ThreadCPU()
        s = run_loop(rig.parts, rig.settings, clock)
        cpu = time.process_time() - cpu
        roles = threads.stop()
        wall = time.perf_counter() - wall
        render = np.array(rig.render_seconds())
        jmed, jp99 = command_jitter(rig.command_arrivals(), rig.settings.command_period)
        mode = rig.world_mode
    t = time.perf_counter()
    recontrol_loop(RunLog.open(path))
    control = time.perf_counter() - t
    ticks = max(s.ticks, 1)
    sends = np.abs(np.diff(np.array(driver.starts)) - rig.settings.command_period)
    wait = sum(r.total for r in read) / ticks
    return {
        "world": mode, "render_ms": 1e3 * float(np.median(render)) if len(render) else float("nan"),
        "wait_ms": 1e3 * wait - (1e3 * float(np.mean(render)) if mode == "inline" else 0.0),
        "vision_ms": 1e3 * vision.total / ticks, "control_ms": 1e3 * control / ticks,
        "driver_ms": 1e3 * driver.total / max(driver.calls, 1), "recording_ms": 1e3 * recording.total / ticks,
        "sim_s": s.sim_time, "wall_s": wall, "cpu_share": (cpu - roles["bench"]) / s.sim_time,
        **{f"cpu_{role}": roles[role] / s.sim_time for role in ("loop", "ticker", "driver", "other")},
        "lat_med_ms": 1e3 * (s.latency_median or 0), "lat_p99_ms": 1e3 * (s.latency_p99 or 0),
        "cap_med_ms": 1e3 * (s.capture_latency_median or 0), "cap_p99_ms": 1e3 * (s.capture_latency_p99 or 0),
        "misses": s.deadline_misses, "jitter_p99_ms": float("nan") if jp99 is None else 1e3 * jp99,
        "jitter_med_ms": float("nan") if jmed is None else 1e3 * jmed,
        "send_jitter_p99_ms": _q(sends[:-1], 0.99), "ticks": s.ticks,
        "E": s.final.deviation_energy_normalized if s.final else float("nan"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=30.0,
                        help="seconds of each run (default 30: 300 vision ticks, so that the p99 is not the "
                             "largest tick but one)")
    parser.add_argument("--busy", type=int, default=0, metavar="N",
                        help="also run in real time beside N CPU-bound processes")
    parser.add_argument("--robots", type=int, nargs="+", default=[7, 30])
    parser.add_argument("--no-fast", action="store_true", help="skip the --fast runs")
    parser.add_argument("--compare", action="store_true", help="what each measure buys (real time only)")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="bench-loop-"))
    rows = []
    for robots in args.robots if args.compare else ():
        for k, step in enumerate(STEPS):
            rows.append((robots, step[0], measure(robots, args.seconds, False, folder, f"step{k}", step)))
    for robots in args.robots if not args.compare else ():
        rows.append((robots, "real time", measure(robots, args.seconds, False, folder, "rt")))
        if args.busy:
            hogs = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(args.busy)]
            try:
                rows.append((robots, f"busy {args.busy}", measure(robots, args.seconds, False, folder, "busy")))
            finally:
                for h in hogs:
                    h.kill()
                for h in hogs:
                    h.wait()
        if not args.no_fast:
            rows.append((robots, "fast", measure(robots, args.seconds, True, folder, "fast")))
            rows.append((robots, "fast sim", measure(robots, args.seconds, True, folder, "sim", kind="simulated")))
    print(f"{'robots':>6} {'clock':>13} {'world':>7} | {'render':>6} {'wait':>6} {'vision':>6} {'control':>7} "
          f"{'driver':>6} {'record':>6} ms/tick | {'lat med':>7} {'p99':>6} | {'cap med':>7} {'p99':>6} ms | "
          f"{'lab CPU':>7} {'loop':>5} {'tick':>4} {'drv':>5} {'oth':>4} | {'speed':>6} | {'jitter robot med':>16} {'p99':>6} {'send p99':>8} ms | misses  E/d^2")
    for robots, clock, m in rows:
        rt = not clock.startswith("fast")
        nan = float("nan")
        print(f"{robots:>6} {clock:>13} {m['world']:>7} | {m['render_ms']:6.2f} {m['wait_ms']:6.2f} "
              f"{m['vision_ms']:6.2f} {m['control_ms']:7.2f} {m['driver_ms']:6.2f} {m['recording_ms']:6.2f}         | "
              f"{m['lat_med_ms']:7.2f} {m['lat_p99_ms']:6.2f} | {m['cap_med_ms']:7.2f} {m['cap_p99_ms']:6.2f}    | "
              f"{100 * m['cpu_share'] if rt else nan:6.1f}% {100 * m['cpu_loop'] if rt else nan:5.1f} "
              f"{100 * m['cpu_ticker'] if rt else nan:4.1f} {100 * m['cpu_driver'] if rt else nan:5.1f} "
              f"{100 * m['cpu_other'] if rt else nan:4.1f} | {m['sim_s'] / m['wall_s']:5.1f}x | "
              f"{m['jitter_med_ms'] if rt else nan:16.2f} {m['jitter_p99_ms'] if rt else nan:6.2f} "
              f"{m['send_jitter_p99_ms'] if rt else nan:8.2f}    | {m['misses']:6d}  {m['E']:.4f}")
    print("render: per vision tick, both cameras (world process: its whole answer to the trigger). wait: the lab's")
    print("  wait for the frames after its trigger (real time). lat: frames delivered -> commands ready; cap: captured")
    print("  -> commands ready (rendering included). lab CPU: the lab process's CPU time per second of run (one core),")
    print("  every thread but this bench's sampler; of it, %: loop (its own thread: vision tick, control, recording),")
    print("  tick (command ticker), drv (driver's robot threads), oth (the rest: threads of libraries, e.g. OpenCV's).")
    print("  jitter robot: |interval - 80 ms| between D commands at the emulators; send: between the ticker's sends.")
    print("fast sim: simulated robots (robots.simulated.SimulatedFleet, no pty) on the simulated clock.")


if __name__ == "__main__":
    main()
