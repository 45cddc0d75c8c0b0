"""``flocklab robots``: check, drive and stop Khepera II robots, or emulate some.

Sub-commands::

    flocklab robots ping PORT...                 version and round trip of each robot
    flocklab robots drive PORT --v 0.1 --omega 0 --seconds 2
    flocklab robots stop PORT...                 D,0,0 confirmed by each robot
    flocklab robots emulate --count 7            emulated robots on pseudo-terminals

Ports are device paths (``/dev/ttyUSB0``, ``/dev/rfcomm0``, ``/dev/pts/N``) or pyserial URLs
(``spy:///dev/ttyUSB0``, ``socket://host:port``). A missing or busy port, a robot that does not
answer, or a port that answers but not like a Khepera ends in one line naming the port and exit
code 1; bad options exit with 2.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from typing import TypeVar

import numpy as np

from flocklab.cli import CliError
from flocklab.commands import add_command
from flocklab.progress import Progress
from robots.emulator_fleet import EmulatorFleet
from robots.emulator_config import Faults
from robots.errors import RobotConfigError, RobotError
from robots.fleet import Ticker
from robots.khepera import Khepera, KheperaConfig
from robots.model import KheperaModel
from robots.safety import StopOnExit, StopReport, stop_robots
from robots.transport import SerialSettings

T = TypeVar("T")

_TERMINATORS = {"cr": b"\r", "lf": b"\n", "crlf": b"\r\n"}
_OPTION_OF_FIELD = {"serial.baudrate": "baud", "reply_timeout": "timeout", "retries": "retries"}
MAX_DRIVE_SECONDS = 60.0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``robots`` and its sub-commands to the ``flocklab`` parser."""
    parser = add_command(
        subparsers, "robots",
        description="Check, drive and stop Khepera II robots over their serial links (device paths "
        "or pyserial URLs), or run emulated robots on pseudo-terminals.",
    )
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    ping = actions.add_parser(
        "ping", help="print each robot's BIOS/protocol version and round trip"
    )
    ping.add_argument("ports", nargs="+", metavar="PORT", help="device path or pyserial URL")
    ping.add_argument(
        "--count", type=int, default=5, help="round trips (B commands) timed per robot (default 5)"
    )
    _add_link_options(ping)
    ping.set_defaults(handler=_ping)

    drive = actions.add_parser("drive", help="drive one robot briefly, then stop it (confirmed)")
    drive.add_argument("port", metavar="PORT", help="device path or pyserial URL")
    drive.add_argument("--v", type=float, default=0.05, help="forward speed, m/s (default 0.05)")
    drive.add_argument(
        "--omega", type=float, default=0.0, help="turn rate, rad/s, counter-clockwise (default 0)"
    )
    drive.add_argument(
        "--seconds", type=float, default=1.0,
        help=f"how long to drive, s (default 1, at most {MAX_DRIVE_SECONDS:g})",
    )
    drive.add_argument(
        "--period", type=float, default=0.08, help="command period, s (default 0.08, the paper's)"
    )
    drive.add_argument(
        "--keep-curvature", action="store_true",
        help="when --v or --omega exceeds the robot's limits, scale both by one factor so that "
        "the path's curvature omega/v is kept (default: clip each, which bends the path)",
    )
    _add_link_options(drive)
    drive.set_defaults(handler=_drive)

    stop = actions.add_parser("stop", help="send D,0,0 to each robot and wait for its d reply")
    stop.add_argument("ports", nargs="+", metavar="PORT", help="device path or pyserial URL")
    stop.add_argument(
        "--stop-timeout", type=float, default=2.0,
        help="seconds to keep trying to stop each robot (default 2)",
    )
    _add_link_options(stop)
    stop.set_defaults(handler=_stop)

    emulate = actions.add_parser(
        "emulate", help="run emulated robots on pseudo-terminals and print their device paths"
    )
    emulate.add_argument("--count", type=int, default=7, help="number of robots (default 7)")
    emulate.add_argument(
        "--wire-baud", type=int, default=None,
        help="emulate the wire time of this baud rate (default: no wire-time emulation)",
    )
    emulate.add_argument(
        "--link-dir", default=None, metavar="DIR",
        help="publish the stable links khepera00, khepera01, ... in DIR, replacing stale ones a "
        "killed emulator left (default: a new temporary directory)",
    )
    emulate.add_argument(
        "--seconds", type=float, default=None,
        help="stop after this many seconds (default: run until Ctrl-C or SIGTERM)",
    )
    emulate.set_defaults(handler=_emulate)


def _add_link_options(parser: argparse.ArgumentParser) -> None:
    link = parser.add_argument_group("serial link")
    link.add_argument("--baud", type=int, default=9600, help="baud rate (default 9600)")
    link.add_argument(
        "--stopbits", type=int, choices=(1, 2), default=2, help="stop bits (default 2, i.e. 8N2)"
    )
    link.add_argument(
        "--terminator", choices=sorted(_TERMINATORS), default="cr",
        help="line terminator of commands (default cr)",
    )
    link.add_argument(
        "--timeout", type=float, default=0.1,
        help="seconds to wait for a reply on top of its wire time (default 0.1)",
    )
    link.add_argument(
        "--retries", type=int, default=2, help="further attempts after a failed one (default 2)"
    )


def _link_config(args: argparse.Namespace) -> KheperaConfig:
    try:
        serial = SerialSettings(
            baudrate=args.baud, stopbits=args.stopbits, terminator=_TERMINATORS[args.terminator]
        )
        return KheperaConfig(serial=serial, reply_timeout=args.timeout, retries=args.retries)
    except RobotConfigError as exc:
        field_name, _, reason = str(exc).partition(": ")
        option = _OPTION_OF_FIELD.get(field_name, field_name)
        raise CliError(f"--{option}: {reason}") from None


def _each_port(ports: Sequence[str], job: Callable[[str], T]) -> list[T | RobotError]:
    """Run ``job(port)`` for every port in parallel; failures come back as their RobotError."""

    def guarded(port: str) -> T | RobotError:
        try:
            return job(port)
        except RobotError as exc:
            return exc

    with ThreadPoolExecutor(max_workers=min(16, len(ports))) as pool:
        return list(pool.map(guarded, ports))


def _fail_if_any(results: Sequence[object]) -> None:
    errors = [str(r) for r in results if isinstance(r, RobotError)]
    if errors:
        raise CliError("; ".join(errors), 1)


def _ping(args: argparse.Namespace) -> int:
    if args.count < 1:
        raise CliError(f"--count: must be at least 1, got {args.count}")
    config = _link_config(args)

    def ping(port: str) -> tuple[str, str, np.ndarray]:
        rtts = np.empty(args.count)
        with Khepera(port, config) as robot:
            for i in range(args.count):
                start = time.perf_counter()
                bios, proto = robot.version()
                rtts[i] = time.perf_counter() - start
        return bios, proto, rtts

    results = _each_port(args.ports, ping)
    width = max(len(p) for p in args.ports)
    print(f"{'port':<{width}}  bios  protocol  rtt median ms  rtt max ms")
    for port, result in zip(args.ports, results, strict=True):
        if not isinstance(result, RobotError):
            bios, proto, rtts = result
            print(
                f"{port:<{width}}  {bios:<4}  {proto:<8}  {np.median(rtts) * 1e3:13.2f}  "
                f"{rtts.max() * 1e3:10.2f}"
            )
    _fail_if_any(results)
    return 0


def _drive(args: argparse.Namespace) -> int:
    if not (0 < args.seconds <= MAX_DRIVE_SECONDS):
        raise CliError(f"--seconds: must be within 0..{MAX_DRIVE_SECONDS:g}, got {args.seconds}")
    if not (0.01 <= args.period <= 1.0):
        raise CliError(f"--period: must be within 0.01..1 s, got {args.period}")
    for name in ("v", "omega"):
        if not math.isfinite(getattr(args, name)):
            raise CliError(f"--{name}: must be a finite number")
    config = _link_config(args)
    if args.keep_curvature:
        config = replace(config, model=replace(config.model, saturation="scale"))
    warning = _clamp_warning(config.model, args.v, args.omega)
    if warning:
        print(f"flocklab robots drive: warning: {warning}", file=sys.stderr)
    ticks = max(1, math.ceil(args.seconds / args.period - 1e-9))  # no extra tick from float noise
    try:
        robot = Khepera(args.port, config)
    except RobotError as exc:
        raise CliError(str(exc), 1) from None
    with robot:
        guard = StopOnExit([robot])
        try:
            with guard, Progress(ticks, "driving") as progress:
                robot.reset_encoders()
                for tick, _ in Ticker(args.period, ticks):
                    wheels = robot.set_speed(args.v, args.omega)
                    progress.update_to(tick + 1)
            left, right = robot.read_encoders()
        except RobotError as exc:
            raise CliError(_with_stop(str(exc), guard.report), 1) from None
        if guard.report is not None and not guard.report.all_confirmed:
            raise CliError(_with_stop("", guard.report), 1)
    print(
        f"{args.port}: drove {ticks} x {args.period:g} s at wheel speeds {wheels[0]},{wheels[1]} "
        f"(pulses/10 ms); travel left {left:.4f} m, right {right:.4f} m; stop confirmed"
    )
    return 0


def _clamp_warning(model: KheperaModel, v: float, omega: float) -> str:
    """What the robot model's saturation does to the request ``(v, omega)`` (m/s, rad/s), or an
    empty string when the request is within the limits."""
    v_sat, omega_sat = (float(x) for x in model.saturate(v, omega))
    if v_sat == v and omega_sat == omega:
        return ""
    wheels, _ = model.wheel_commands(v, omega, feedback=False)
    v_sent, omega_sent = (float(x[0]) for x in model.body_velocity(wheels))
    message = (
        f"--v {v:g} m/s --omega {omega:g} rad/s exceeds the robot's limits "
        f"({model.v_max:g} m/s, {model.omega_max:.4g} rad/s): sending v {v_sent:.3f} m/s, "
        f"omega {omega_sent:.3f} rad/s (wheel speeds {wheels[0, 0]},{wheels[0, 1]})"
    )
    if v == 0.0 or omega == 0.0:
        return message + "; the path's shape (straight or on the spot) is kept"
    if model.saturation == "scale":
        return message + f"; the curvature omega/v {omega / v:.4g} 1/m is kept (to the wheel-speed grid)"
    sent = f"{omega_sent / v_sent:.4g} 1/m" if v_sent else "a turn on the spot"
    return (
        message + f"; the curvature omega/v is NOT kept (asked {omega / v:.4g} 1/m, sent {sent}): "
        "--keep-curvature scales both instead"
    )


def _with_stop(message: str, report: StopReport | None) -> str:
    if report is None or report.all_confirmed:
        return f"{message} (robot stopped, confirmed)" if message else "stop confirmed"
    lost = "; ".join(report.unconfirmed())
    return f"{message}; STOP NOT CONFIRMED: {lost}" if message else f"STOP NOT CONFIRMED: {lost}"


def _stop(args: argparse.Namespace) -> int:
    if not (0 < args.stop_timeout <= 60):
        raise CliError(f"--stop-timeout: must be within 0..60 s, got {args.stop_timeout}")
    config = _link_config(args)

    def stop(port: str) -> str:
        with Khepera(port, config) as robot:
            report = stop_robots([robot], args.stop_timeout)
        if not report.all_confirmed:
            raise RobotError(report.errors[0])
        return port

    results = _each_port(args.ports, stop)
    for result in results:
        if not isinstance(result, RobotError):
            print(f"{result}: stopped (d confirmed)")
    _fail_if_any(results)
    return 0


def _emulate(args: argparse.Namespace) -> int:
    if not (1 <= args.count <= 200):
        raise CliError(f"--count: must be within 1..200, got {args.count}")
    if args.seconds is not None and not args.seconds > 0:
        raise CliError(f"--seconds: must be positive, got {args.seconds}")
    if args.wire_baud is not None and not args.wire_baud > 0:
        raise CliError(f"--wire-baud: must be positive, got {args.wire_baud}")
    faults = None if args.wire_baud is None else Faults(baud=args.wire_baud)
    done = threading.Event()
    previous = {
        sig: signal.signal(sig, lambda signum, frame: done.set())
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    }
    try:
        with EmulatorFleet(args.count, faults=faults, link_dir=args.link_dir) as emulators:
            for path in emulators.paths:
                print(path)
            sys.stdout.flush()
            print(
                f"flocklab robots emulate: {args.count} emulated Khepera II running; "
                "Ctrl-C or SIGTERM stops them",
                file=sys.stderr,
            )
            deadline = None if args.seconds is None else time.monotonic() + args.seconds
            while not done.is_set() and (deadline is None or time.monotonic() < deadline):
                done.wait(0.2 if deadline is None else min(0.2, deadline - time.monotonic()))
    except RobotError as exc:
        raise CliError(str(exc), 1) from None
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
