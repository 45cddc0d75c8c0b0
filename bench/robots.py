"""Khepera II driver speed: round trips per command, and fleets commanded every 80 ms.

Run ``.venv/bin/python bench/robots.py`` (about a minute). Everything goes through real pyserial
to :class:`robots.emulator.KheperaEmulator` on real pseudo-terminals.

1. Round trip (write to checked reply) of each command the lab loop uses, without wire-time
   emulation (the baseline) and with the emulator holding every byte for its time on the wire at
   115200, 38400 and 9600 baud, 8N2 (11 bits a byte). ``wire`` is that time for the exchange;
   ``x base`` is the median over the baseline median measured in this run.
2. Fleets of 7 and 30 robots commanded through :class:`robots.fleet.Fleet` every 80 ms (and 7 at
   9600 baud wire time), the emulators in a process of their own, as real robots would be.
   ``pacer late`` is how late the
   control loop released each tick; ``robot jitter`` is, per robot, how far the interval between
   two ``D`` commands arriving at the (emulated) robot was from 80 ms; ``d p99`` is the 99th
   percentile of the time from a tick's release to a robot's ``d`` reply; ``all got it`` is the
   share of ticks in which every robot confirmed its command before the next tick. The baseline
   is a bare :class:`robots.fleet.Ticker` with no robots, in this run.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import time
from multiprocessing.connection import Connection
from pathlib import Path

# This script shares its name with the package it measures: keep its own folder off the import
# path, or ``import robots`` would import this file.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import numpy as np  # noqa: E402

from robots import protocol  # noqa: E402
from robots.emulator import KheperaEmulator  # noqa: E402
from robots.emulator_fleet import EmulatorFleet  # noqa: E402
from robots.emulator_config import Faults  # noqa: E402
from robots.fleet import Fleet, FleetConfig, Ticker  # noqa: E402
from robots.khepera import Khepera, KheperaConfig  # noqa: E402
from robots.transport import SerialSettings  # noqa: E402

COMMANDS: dict[str, tuple[int, ...]] = {
    "B": (), "D": (10, -10), "E": (), "G": (0, 0), "H": (), "K": (), "L": (0, 1), "N": (),
}
SETTINGS: tuple[int | None, ...] = (None, 115200, 38400, 9600)
PERIOD = 0.08


def _ms(seconds: float, width: int = 8) -> str:
    return f"{seconds * 1e3:{width}.2f}"


def round_trips(reps: dict[int | None, int]) -> None:
    print("1. round trip per command (ms), one robot, 8N2")
    print(f"{'cmd':>3} {'baud':>7} {'n':>4} {'median':>8} {'p99':>8} {'wire':>8} {'x base':>7}")
    baseline: dict[str, float] = {}
    for baud in SETTINGS:
        with KheperaEmulator(faults=Faults(baud=baud, bits_per_byte=11)) as emu:
            serial = SerialSettings(baudrate=baud or 115200)
            with Khepera(emu.path, KheperaConfig(serial=serial, reply_timeout=0.5)) as robot:
                for letter, args in COMMANDS.items():
                    robot.command(letter, *args)  # warm up
                    n = reps[baud]
                    samples = np.empty(n)
                    for i in range(n):
                        start = time.perf_counter()
                        reply = robot.command(letter, *args)
                        samples[i] = time.perf_counter() - start
                    median = float(np.median(samples))
                    if baud is None:
                        baseline[letter] = median
                    wire_bytes = len(protocol.encode(letter, *args)) + len(reply.raw) + 2
                    wire = wire_bytes * 11 / baud if baud else 0.0
                    print(
                        f"{letter:>3} {baud or 'none':>7} {n:>4} {_ms(median)} "
                        f"{_ms(float(np.percentile(samples, 99)))} {_ms(wire)} "
                        f"{median / baseline[letter]:7.1f}"
                    )


def bare_ticker(ticks: int) -> np.ndarray:
    return np.array([late for _, late in Ticker(PERIOD, ticks)])


def _serve_robots(count: int, baud: int | None, pipe: Connection) -> None:
    """Child process: emulated robots; sends their paths, then (on request) D arrival times."""
    faults = Faults(baud=baud, bits_per_byte=11) if baud else None
    with EmulatorFleet(count, faults=faults) as emulators:
        pipe.send(emulators.paths)
        pipe.recv()
        pipe.send([[r.t for r in e.received if r.letter == "D" and r.args != (0, 0)]
                   for e in emulators])


def fleet_run(count: int, ticks: int, baud: int | None) -> dict[str, float]:
    ours, theirs = multiprocessing.get_context("spawn").Pipe()
    robots = multiprocessing.get_context("spawn").Process(
        target=_serve_robots, args=(count, baud, theirs), daemon=True
    )
    robots.start()
    try:
        paths = ours.recv()
        serial = SerialSettings(baudrate=baud or 115200)
        config = FleetConfig(robot=KheperaConfig(serial=serial), period=PERIOD)
        lateness = np.empty(ticks)
        with Fleet(paths, config) as fleet:
            v = np.full(count, 0.05)
            omega = np.zeros(count)
            for tick, late in Ticker(PERIOD, ticks + 1):
                if tick == ticks:
                    break  # one period after the last command: its delivery is due now
                lateness[tick] = late
                fleet.send(v, omega)
                omega = -omega + 0.3  # the wheel speeds change every tick
            fleet.halt()
            deliveries = fleet.deliveries()
        ours.send("report")
        arrivals = ours.recv()  # time.monotonic() is one clock for every process on Linux
    finally:
        robots.join(30)
    jitter = np.concatenate([np.abs(np.diff(a) - PERIOD) for a in arrivals if len(a) > 1])
    return {
        "late_med": float(np.median(lateness)),
        "late_p99": float(np.percentile(lateness, 99)),
        "jitter_med": float(np.median(jitter)),
        "jitter_p99": float(np.percentile(jitter, 99)),
        "share": float(np.mean([d.all_delivered for d in deliveries])),
        "rtt_p99": float(np.nanpercentile(np.array([d.latency for d in deliveries]), 99)),
    }


def fleets(ticks: int) -> None:
    print(f"\n2. fleets commanded every {PERIOD * 1e3:.0f} ms, {ticks} ticks each (ms)")
    print(
        f"{'robots':>6} {'baud':>7} {'pacer late med':>14} {'p99':>7} {'x base':>7} "
        f"{'robot jitter med':>16} {'p99':>7} {'d p99':>7} {'all got it':>10}"
    )
    base = bare_ticker(ticks)
    base_p99 = float(np.percentile(base, 99))
    print(
        f"{0:>6} {'-':>7} {_ms(float(np.median(base)), 14)} {_ms(base_p99, 7)} {1.0:7.1f} "
        f"{'-':>16} {'-':>7} {'-':>7} {'-':>10}"
    )
    for count, baud in ((7, None), (30, None), (7, 9600)):
        r = fleet_run(count, ticks, baud)
        print(
            f"{count:>6} {baud or 'none':>7} {_ms(r['late_med'], 14)} {_ms(r['late_p99'], 7)} "
            f"{r['late_p99'] / base_p99:7.1f} {_ms(r['jitter_med'], 16)} "
            f"{_ms(r['jitter_p99'], 7)} {_ms(r['rtt_p99'], 7)} {r['share']:10.1%}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples (a smoke run)")
    args = parser.parse_args()
    scale = 0.2 if args.quick else 1.0
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"load average {load} on {os.cpu_count()} cores (the figures are only as quiet)\n")
    reps = {None: 200, 115200: 200, 38400: 100, 9600: 50}
    round_trips({k: max(5, int(v * scale)) for k, v in reps.items()})
    fleets(max(10, int(75 * scale)))


if __name__ == "__main__":
    main()
