"""One Khepera II robot over one serial port: commands in SI units on a checked link.

The robot object is the driver proper. It talks through a :class:`robots.link.Link` (one command
in flight, checked replies, retries, resynchronisation, reconnection; see
``docs/khepera-protocol.md``), speaks :mod:`robots.protocol` (frames) and converts with
:mod:`robots.model` (speeds) and :mod:`robots.units` (pulses).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from robots import protocol
from robots.errors import ProtocolError
from robots.link import KheperaConfig, Link, LinkStats
from robots.protocol import ControllerStatus, Reply
from robots.units import EncoderUnwrapper, counts_to_metres
from robots.write_gate import WriteGate

__all__ = ["Khepera", "KheperaConfig", "LinkStats"]


class Khepera:
    """A Khepera II on one serial port or pyserial URL.

    Parameters
    ----------
    port:
        Device path (``/dev/ttyUSB0``, ``/dev/rfcomm0``, a pty) or pyserial URL.
    config:
        Link and unit settings; :class:`KheperaConfig` defaults when None.

    Raises
    ------
    PortError
        The port does not exist, is busy, or cannot be configured. Opening does not talk to the
        robot; :meth:`version` is the cheapest way to check that a Khepera answers.

    Notes
    -----
    Every method is thread-safe and holds the robot for one exchange at a time.
    """

    def __init__(self, port: str, config: KheperaConfig | None = None) -> None:
        self.port = port
        self.config = config if config is not None else KheperaConfig()
        self._encoders = EncoderUnwrapper()
        self._link = Link(port, self.config)

    # ------------------------------------------------------------------ motion
    def set_speed(self, v: float, omega: float) -> tuple[int, int]:
        """Drive at forward speed ``v`` (m/s) and turn rate ``omega`` (rad/s, CCW positive).

        The velocities are saturated and put on the nearest point of the wheel-speed grid by
        :meth:`robots.model.KheperaModel.wheel_commands` (no carried error: one command alone;
        :meth:`robots.fleet.Fleet.send` carries it from tick to tick).

        Returns
        -------
        tuple of int
            The wheel speeds sent, ``(left, right)`` in pulses per 10 ms.
        """
        grid, _ = self.config.model.wheel_commands(v, omega, feedback=False)
        wheels = int(grid[0, 0]), int(grid[0, 1])
        self.set_wheel_speeds(*wheels)
        return wheels

    def set_wheel_speeds(self, left: int, right: int) -> None:
        """Send ``D,left,right``: wheel speeds in pulses per 10 ms, each within +-max_units."""
        self._check_wheels(left, right)
        self.command("D", int(left), int(right))

    def write_ahead_wheel_speeds(self, left: int, right: int) -> bool:
        """Write ``D,left,right`` now without waiting for the reply; the next
        :meth:`set_wheel_speeds` with the same speeds only waits for it
        (:meth:`robots.link.Link.write_ahead`). False when nothing was written (link busy or down)."""
        self._check_wheels(left, right)
        return self._link.write_ahead("D", int(left), int(right)) is not None

    def _check_wheels(self, left: int, right: int) -> None:
        limit = self.config.model.max_units
        for name, value in (("left", left), ("right", right)):
            if isinstance(value, bool | float) or not -limit <= int(value) <= limit:
                raise ProtocolError(
                    f"wheel speed {name}={value!r} is not an integer within +-{limit}",
                    port=self.port,
                )

    def stop(self) -> None:
        """Send ``D,0,0`` until the robot confirms it with ``d`` (``stop_retries`` extra tries).

        Raises
        ------
        RobotError
            The stop was not confirmed (the robot may still be moving: check it).
        """
        self.command("D", 0, 0, retries=self.config.stop_retries)

    # ------------------------------------------------------------------ sensors
    def read_speeds(self) -> tuple[float, float]:
        """Wheel speeds ``(left, right)`` measured by the robot, m/s."""
        left, right = protocol.speeds(self.command("E"))
        unit = self.config.model.speed_unit_mps
        return left * unit, right * unit

    def read_encoders(self) -> tuple[float, float]:
        """Wheel travel ``(left, right)`` in metres since the last reset, 32-bit wrap undone.

        The first reading after opening (or after :meth:`reset_encoders`) is taken as it is; the
        counters must be read at least once per 2**31 pulses (179 km) for the unwrapping to hold.
        """
        counts = protocol.positions(self.command("H"))
        total = self._encoders.update(np.asarray(counts, dtype=np.int64))
        metres = counts_to_metres(total, self.config.model)
        return float(metres[0]), float(metres[1])

    def reset_encoders(self) -> None:
        """Set both position counters to zero (``G,0,0``)."""
        self.command("G", 0, 0)
        self._encoders.reset()

    def proximity(self) -> NDArray[np.int64]:
        """The 8 proximity readings, shape ``(8,)``, 0-1023, higher is closer (sensors 0..7)."""
        return np.asarray(protocol.proximity(self.command("N")), dtype=np.int64)

    def ambient(self) -> NDArray[np.int64]:
        """The 8 ambient light readings, shape ``(8,)``, lower is brighter (sensors 0..7)."""
        return np.asarray(protocol.ambient(self.command("O")), dtype=np.int64)

    def motion_status(self) -> ControllerStatus:
        """Both wheels' motion controller states (``K``)."""
        return protocol.status(self.command("K"))

    def set_led(self, led: int, on: bool) -> None:
        """Switch LED 0 or 1 on or off (``L,led,1`` / ``L,led,0``).

        Toggling (action 2) is deliberately not offered: a retried toggle could toggle twice.
        """
        self.command("L", led, 1 if on else 0)

    def version(self) -> tuple[str, str]:
        """``(bios, protocol)`` version strings (``B``), e.g. ``("5.02", "5.01")``.

        Raises
        ------
        NotAKhepera
            Something answers on the port, but never a Khepera reply.
        RobotTimeout
            Nothing answers.
        """
        return protocol.version(self.command("B"))

    # ------------------------------------------------------------------ link
    def command(self, letter: str, *args: int | str, retries: int | None = None) -> Reply:
        """Send one command and return its checked reply (see :meth:`robots.link.Link.command`)."""
        return self._link.command(letter, *args, retries=retries)

    @property
    def last_attempts(self) -> int:
        """Attempts the latest command took (1 when it went through at once)."""
        return self._link.last_attempts

    def guard(self, gate: WriteGate | None, slot: int = 0) -> None:
        """Write through a guardian's gate as robot ``slot`` (:meth:`robots.link.Link.guard`)."""
        self._link.guard(gate, slot)

    def stats(self) -> LinkStats:
        """A snapshot of the link's health."""
        return self._link.stats()

    @property
    def connected(self) -> bool:
        """Whether the port is open now (False after it vanished, until a reconnect)."""
        return self._link.connected

    def fileno(self) -> int | None:
        """The port's file descriptor while it is open, else None (see :mod:`robots.guardian`)."""
        return self._link.fileno()

    def close(self) -> None:
        """Close the port (does not stop the robot: call :meth:`stop` first)."""
        self._link.close()

    def __enter__(self) -> Khepera:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Khepera({self.port!r})"
