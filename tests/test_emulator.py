"""The Khepera II emulator, through real pseudo-terminals and pyserial, as a plain host would."""

from __future__ import annotations

import math
import os
import select
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import serial

from robots import protocol as p
from robots.emulator import EmulatorConfig, Faults, KheperaEmulator
from robots.emulator_fleet import EmulatorFleet
from robots.errors import EmulatorError, RobotConfigError
from robots.firmware import Firmware
from robots.world import EmulatedWorld, WorldConfig

REPLY_TIMEOUT = 5.0  # generous: the machine is shared and loaded


class Host:
    """A minimal host: pyserial on the emulator's path, the protocol's LineReader, no driver."""

    def __init__(self, path: str, *, terminator: bytes = b"\r") -> None:
        self.port = serial.Serial(path, 9600, stopbits=serial.STOPBITS_TWO, timeout=0.02)
        self.reader = p.LineReader()
        self.terminator = terminator
        self.junk: list[p.Junk] = []
        self.queue: list[p.Item] = []

    def close(self) -> None:
        self.port.close()

    def send(self, letter: str, *args: int | str) -> float:
        """Send one command; return the time just *before* writing it (a safe lower bound)."""
        before = time.monotonic()
        self.port.write(p.encode(letter, *args, terminator=self.terminator))
        return before

    def next_item(self, timeout: float = REPLY_TIMEOUT) -> p.Reply | p.NotFound | None:
        """The next non-junk line, or None after ``timeout``; junk lines are kept in ``junk``."""
        deadline = time.monotonic() + timeout
        while True:
            while self.queue:
                item = self.queue.pop(0)
                if not isinstance(item, p.Junk):
                    return item
                self.junk.append(item)
            if time.monotonic() > deadline:
                return None
            self.queue.extend(self.reader.feed(self.port.read(max(1, self.port.in_waiting))))

    def ask(self, letter: str, *args: int | str, timeout: float = REPLY_TIMEOUT) -> p.Reply:
        self.send(letter, *args)
        item = self.next_item(timeout)
        assert item is not None, f"no reply to {letter}"
        return p.check_reply(letter, item)

    def round_trip(self, letter: str, *args: int | str) -> float:
        sent = self.send(letter, *args)
        item = self.next_item()
        assert item is not None
        p.check_reply(letter, item)
        return time.monotonic() - sent

    def until_reply(
        self, letter: str, timeout: float = REPLY_TIMEOUT
    ) -> list[p.Reply | p.NotFound]:
        """Every non-junk line up to and including the first reply to ``letter``."""
        deadline = time.monotonic() + timeout
        items: list[p.Reply | p.NotFound] = []
        while (item := self.next_item(max(0.0, deadline - time.monotonic()))) is not None:
            items.append(item)
            if isinstance(item, p.Reply) and item.letter == letter.lower():
                return items
        raise AssertionError(f"no reply to {letter} among {items}")

    def silent_for(self, seconds: float) -> bool:
        """True if no valid line arrives within ``seconds`` (a lower bound: safe under load)."""
        return self.next_item(seconds) is None


def eventually(condition: Callable[[], bool], timeout: float = REPLY_TIMEOUT) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


@pytest.fixture
def emu() -> Iterator[KheperaEmulator]:
    with KheperaEmulator(EmulatorConfig(seed=1)) as emulator:
        yield emulator
    assert emulator.error is None


@pytest.fixture
def host(emu: KheperaEmulator) -> Iterator[Host]:
    h = Host(emu.path)
    yield h
    h.close()


SAMPLE_ARGS: dict[str, tuple[int | str, ...]] = {
    "A": (3800, 800, 100),
    "B": (),
    "C": (100, -100),
    "D": (5, -5),
    "E": (),
    "F": (3000, 20, 4000),
    "G": (0, 0),
    "H": (),
    "I": (3,),
    "J": (20, 64, 20, 64),
    "K": (),
    "L": (1, 2),
    "N": (),
    "O": (),
    "P": (100, -100),
    "R": (7,),
    "W": (9, 7),
    "T": (1, "D,20"),
}


def test_start_gives_a_stable_link_to_a_pty_and_stop_removes_it() -> None:
    emulator = KheperaEmulator()
    path = emulator.start()
    try:
        assert os.path.islink(path)
        assert os.readlink(path) == emulator.device
        assert emulator.device is not None and emulator.device.startswith("/dev/pts/")
        assert emulator.link_up
        with pytest.raises(EmulatorError, match="already started"):
            emulator.start()
    finally:
        emulator.stop()
    assert not os.path.exists(path)
    assert not os.path.exists(os.path.dirname(path))
    emulator.stop()  # idempotent
    with emulator:  # and it starts again
        h = Host(emulator.path)
        try:
            assert p.version(h.ask("B")) == ("5.02", "5.01")
        finally:
            h.close()


def test_banner_at_start_up() -> None:
    """A host that opens the port without flushing it (pyserial flushes) reads the banner."""
    with KheperaEmulator() as emulator:
        fd = os.open(emulator.path, os.O_RDWR | os.O_NOCTTY)
        try:
            reader = p.LineReader()
            items: list[p.Item] = []
            deadline = time.monotonic() + REPLY_TIMEOUT
            while len(items) < len(emulator.config.banner) and time.monotonic() < deadline:
                if select.select([fd], [], [], 0.1)[0]:
                    items.extend(reader.feed(os.read(fd, 256)))
        finally:
            os.close(fd)
    assert [i.raw.decode() for i in items] == list(EmulatorConfig().banner)
    assert all(isinstance(i, p.Junk) for i in items)


def test_hosts_may_close_and_reopen(emu: KheperaEmulator) -> None:
    for _ in range(3):
        h = Host(emu.path)
        try:
            assert p.version(h.ask("B")) == ("5.02", "5.01")
        finally:
            h.close()
    assert emu.link_up and len(emu.received) == 3


def test_sample_args_cover_the_table() -> None:
    assert set(SAMPLE_ARGS) == set(p.COMMANDS)


@pytest.mark.parametrize("letter", sorted(SAMPLE_ARGS))
def test_every_command_is_answered(host: Host, emu: KheperaEmulator, letter: str) -> None:
    reply = host.ask(letter, *SAMPLE_ARGS[letter])
    assert reply.letter == letter.lower()
    seen = emu.wait_for(lambda r: r.letter == letter, timeout=REPLY_TIMEOUT)
    assert seen is not None and seen.args == SAMPLE_ARGS[letter] and seen.applied


@pytest.mark.parametrize("letter", list("MQSUVXYZ"))
def test_unknown_letters_are_not_found(host: Host, letter: str) -> None:
    host.port.write(letter.encode() + b"\r")
    assert isinstance(host.next_item(), p.NotFound)


@pytest.mark.parametrize("line", [b"D,200,0", b"D,1", b"E,1", b"I,9", b"d,1,1", b"D,x,1"])
def test_bad_arguments_are_not_found_by_default(
    host: Host, emu: KheperaEmulator, line: bytes
) -> None:
    host.port.write(line + b"\r")
    assert isinstance(host.next_item(), p.NotFound)
    seen = emu.wait_for(lambda r: r.raw == line)
    assert seen is not None and seen.command is None and seen.letter == ""


def test_bad_arguments_can_be_silent() -> None:
    with KheperaEmulator(EmulatorConfig(bad_arguments="silent")) as emulator:
        h = Host(emulator.path)
        try:
            h.port.write(b"D,999,0\r")
            assert emulator.wait_for(lambda r: r.raw == b"D,999,0") is not None
            assert h.silent_for(0.2)
            h.port.write(b"Q\r")  # unknown letters are still answered
            assert isinstance(h.next_item(), p.NotFound)
        finally:
            h.close()


@pytest.mark.parametrize("terminator", [b"\r", b"\n", b"\r\n"])
def test_every_terminator_is_accepted(emu: KheperaEmulator, terminator: bytes) -> None:
    h = Host(emu.path, terminator=terminator)
    try:
        for _ in range(3):
            assert p.version(h.ask("B")) == ("5.02", "5.01")
    finally:
        h.close()
    assert [r.letter for r in emu.received] == ["B", "B", "B"]  # CRLF is one line, not two


def test_replies_end_with_crlf(host: Host) -> None:
    host.send("E")
    assert eventually(lambda: host.port.in_waiting >= 7)
    assert host.port.read(7) == b"e,0,0\r\n"


def test_drives_straight_and_counts_pulses(host: Host, emu: KheperaEmulator) -> None:
    host.ask("G", 0, 0)
    host.ask("D", 30, 30)
    assert eventually(lambda: p.speeds(host.ask("E")) == (30, 30))
    assert eventually(lambda: p.positions(host.ask("H"))[0] > 3000)
    host.ask("D", 0, 0)
    assert eventually(lambda: emu.wheel_speeds == (0, 0))
    left, right = p.positions(host.ask("H"))
    x, y, theta = emu.pose
    assert left == right
    assert x == pytest.approx(left / 12000, abs=1e-9)
    assert y == pytest.approx(0.0, abs=1e-12) and theta == pytest.approx(0.0, abs=1e-12)


def test_turns_on_the_spot(host: Host, emu: KheperaEmulator) -> None:
    host.ask("D", -10, 10)
    assert eventually(lambda: abs(emu.pose[2]) > 0.5)
    host.ask("D", 0, 0)
    assert eventually(lambda: emu.wheel_speeds == (0, 0))
    left, right = emu.counters
    x, y, theta = emu.pose
    assert left == -right
    assert math.hypot(x, y) == pytest.approx(0.0, abs=1e-9)
    turned = (right - left) / 12000 / 0.053
    assert theta == pytest.approx(math.remainder(turned, 2 * math.pi), abs=1e-9)


def test_counters_wrap_at_32_bits(host: Host) -> None:
    host.ask("G", 2**31 - 50, -(2**31) + 50)
    host.ask("D", 20, -20)
    assert eventually(lambda: p.positions(host.ask("H"))[0] < 0)
    left, right = p.positions(host.ask("H"))
    assert left < -(2**31) + 10_000 and right > 2**31 - 10_000
    host.ask("D", 0, 0)


def test_position_mode_reaches_its_target(host: Host) -> None:
    host.ask("G", 0, 0)
    host.ask("J", 40, 128, 40, 128)
    host.ask("C", 600, -300)
    assert eventually(lambda: all(w.on_target for w in vars(p.status(host.ask("K"))).values()))
    status = p.status(host.ask("K"))
    assert status.left.mode == 0 and status.left.error == 0
    assert p.positions(host.ask("H")) == (600, -300)
    host.ask("D", 0, 0)
    assert p.status(host.ask("K")).left.mode == 1


def test_leds_and_extension_bus(host: Host, emu: KheperaEmulator) -> None:
    host.ask("L", 0, 1)
    host.ask("L", 1, 2)
    assert emu.leds == (True, True)
    host.ask("L", 1, 2)
    host.ask("L", 0, 0)
    assert emu.leds == (False, False)
    host.ask("W", 200, 63)
    assert p.extension_byte(host.ask("R", 63)) == 200
    assert p.extension_byte(host.ask("R", 0)) == 0
    assert p.analog(host.ask("I", 0)) == 512
    assert p.ambient(host.ask("O")) == (480,) * 8


def test_pwm_drives_open_loop(host: Host, emu: KheperaEmulator) -> None:
    host.ask("P", 255, -255)
    assert eventually(lambda: emu.wheel_speeds == (127, -127))
    assert p.status(host.ask("K")).right.mode == 2
    host.ask("D", 0, 0)


def test_received_log_and_wait_for(host: Host, emu: KheperaEmulator) -> None:
    host.ask("D", 1, 2)
    mark = emu.mark()
    host.ask("D", 3, 4)
    host.ask("E")
    log = emu.received
    assert [r.raw for r in log] == [b"D,1,2", b"D,3,4", b"E"]
    assert all(a.t <= b.t for a, b in zip(log, log[1:], strict=False))
    first_d = emu.wait_for(lambda r: r.letter == "D", since=mark)
    assert first_d is not None and first_d.args == (3, 4)
    assert emu.wait_for(lambda r: r.letter == "Z", timeout=0.05) is None


def test_banner_on_reset(host: Host, emu: KheperaEmulator) -> None:
    host.ask("D", 40, 40)
    assert eventually(lambda: emu.counters[0] > 500)
    host.ask("L", 0, 1)
    emu.reset()
    assert p.speeds(host.ask("E")) == (0, 0)
    assert p.positions(host.ask("H")) == (0, 0)
    assert emu.leds == (False, False)
    banner = [j.raw.decode() for j in host.junk]
    assert banner == list(EmulatorConfig().banner)
    assert emu.pose[0] > 0  # a reset does not move the robot


def test_garbage_from_the_host_does_not_kill_the_robot(host: Host, emu: KheperaEmulator) -> None:
    import numpy as np

    noise = np.random.default_rng(7).integers(0, 256, size=4000, dtype=np.uint8).tobytes()
    host.port.write(noise + b"\r" + b"A" * 1000 + b"\r")
    host.send("B")
    answers = host.until_reply("B")
    assert all(isinstance(a, p.NotFound) for a in answers[:-1])
    assert p.version(answers[-1]) == ("5.02", "5.01")
    assert all(len(r.raw) <= emu.config.max_line for r in emu.received)
    assert emu.error is None


def test_firmware_without_a_port() -> None:
    """The command interpreter alone: custom K mode codes, settings kept until a reset."""
    world = EmulatedWorld()
    config = EmulatorConfig(mode_codes=(7, 8, 9), analog=(1, 2, 3, 4, 5, 6), ambient=450)
    firmware = Firmware(config, world, world.add_robot())
    run = firmware.execute
    assert run(p.Command("K", ())) == (1, 8, 0, 1, 8, 0)
    run(p.Command("C", (10, 10)))
    assert run(p.Command("K", ()))[1] == 7
    run(p.Command("P", (10, 10)))
    assert run(p.Command("K", ()))[4] == 9
    run(p.Command("A", (1, 2, 3)))
    run(p.Command("F", (4, 5, 6)))
    run(p.Command("W", (77, 5)))
    run(p.Command("L", (0, 1)))
    assert (firmware.speed_pid, firmware.position_pid) == ((1, 2, 3), (4, 5, 6))
    assert run(p.Command("R", (5,))) == (77,)
    assert run(p.Command("I", (5,))) == (6,)
    assert run(p.Command("O", ())) == (450,) * 8
    assert run(p.Command("T", (3, "G,1"))) == (3,)
    firmware.reset()
    assert firmware.speed_pid == config.speed_pid and firmware.position_pid == config.position_pid
    assert run(p.Command("R", (5,))) == (0,) and firmware.leds == [False, False]
    assert run(p.Command("K", ()))[1] == 8


# -- fault injection -------------------------------------------------------------------------


def test_latency_and_jitter_delay_replies(host: Host, emu: KheperaEmulator) -> None:
    emu.faults.latency_s = 0.15
    emu.faults.jitter_s = 0.05
    for _ in range(3):
        assert host.round_trip("E") >= 0.15  # a lower bound only: load can only make it later
    emu.faults.latency_s = 0.0
    emu.faults.jitter_s = 0.0
    assert p.speeds(host.ask("E")) == (0, 0)


def test_dropped_replies_still_take_effect(host: Host, emu: KheperaEmulator) -> None:
    emu.faults.drop_reply = 1.0
    host.send("D", 10, 10)
    assert host.silent_for(0.3)
    assert eventually(lambda: emu.wheel_speeds == (10, 10))
    emu.faults.drop_reply = 0.5
    for _ in range(20):
        host.send("E")
    replies: list[p.Reply | p.NotFound] = []
    while not (replies and isinstance(replies[-1], p.Reply) and replies[-1].letter == "b"):
        host.send("B")  # a barrier: replies come in order; a B whose reply was dropped is resent
        while (item := host.next_item(1.0)) is not None:
            replies.append(item)
            if isinstance(item, p.Reply) and item.letter == "b":
                break
    answered = sum(isinstance(r, p.Reply) and r.letter == "e" for r in replies)
    assert 0 < answered < 20  # seeded: neither all nor none
    emu.faults.drop_reply = 0.0
    host.ask("D", 0, 0)


def test_dropped_commands_have_no_effect(host: Host, emu: KheperaEmulator) -> None:
    emu.faults.drop_command = 1.0
    host.send("D", 10, 10)
    seen = emu.wait_for(lambda r: r.letter == "D")
    assert seen is not None and not seen.applied
    assert host.silent_for(0.2)
    assert emu.wheel_speeds == (0, 0)
    emu.faults.drop_command = 0.0
    host.ask("E")


def test_garbage_before_replies_is_junk_lines(host: Host, emu: KheperaEmulator) -> None:
    emu.faults.garbage_before_reply = 1.0
    for _ in range(10):
        assert p.speeds(host.ask("E")) == (0, 0)
    assert len(host.junk) == 10
    assert all(not isinstance(p.parse_line(j.raw), p.Reply) for j in host.junk)


def test_unterminated_garbage_corrupts_the_reply(host: Host, emu: KheperaEmulator) -> None:
    emu.faults.garbage_before_reply = 1.0
    emu.faults.garbage_terminated = False
    host.send("E")
    assert eventually(lambda: host.next_item(0.05) is None and len(host.junk) == 1)
    assert host.junk[0].raw.endswith(b"e,0,0")  # the corrupted reply
    emu.faults.garbage_before_reply = 0.0
    assert p.speeds(host.ask("E")) == (0, 0)


def test_spontaneous_garbage(host: Host, emu: KheperaEmulator) -> None:
    emu.faults.garbage_rate_hz = 50.0

    assert host.next_item(0.5) is None  # junk lines only, no reply
    assert eventually(lambda: host.next_item(0.05) is None and len(host.junk) >= 5)
    assert emu.received == []  # nobody asked
    emu.faults.garbage_rate_hz = 0.0
    assert p.speeds(host.ask("E")) == (0, 0)


def test_mute_robot_answers_nothing(host: Host, emu: KheperaEmulator) -> None:
    emu.faults.mute = True
    host.send("B")
    assert host.silent_for(0.2)
    assert emu.wait_for(lambda r: r.letter == "B") is not None
    emu.faults.mute = False
    assert p.version(host.ask("B"))


def test_wire_time_at_9600_baud(host: Host, emu: KheperaEmulator) -> None:
    emu.faults.baud = 9600
    # D,48,-48\r + d\r = 11 bytes of 11 bits (a reply is complete at its CR; its LF follows):
    # at least 12.6 ms (a lower bound: safe under load)
    assert host.round_trip("D", 48, -48) >= 11 * 11 / 9600
    # N\r + n,...\r (8 values 0 here) = 2 + 18 bytes
    assert host.round_trip("N") >= 20 * 11 / 9600
    assert emu.faults.byte_time_s == pytest.approx(11 / 9600)
    emu.faults.baud = None
    assert emu.faults.byte_time_s == 0.0


def test_reset_mid_run(host: Host, emu: KheperaEmulator) -> None:
    host.ask("D", 20, 20)
    assert eventually(lambda: emu.counters[0] > 200)
    emu.reset()
    assert emu.wheel_speeds == (0, 0)
    assert p.positions(host.ask("H")) == (0, 0)
    assert len(host.junk) == len(emu.config.banner)


def test_link_loss_and_return(emu: KheperaEmulator) -> None:
    path = emu.path
    h = Host(path)
    h.ask("D", 10, 10)
    emu.lose_link()
    assert not emu.link_up and emu.device is None
    assert not os.path.exists(path)
    with pytest.raises(serial.SerialException):
        for _ in range(100):  # the device vanished: reads fail
            h.port.read(1)
    h.close()
    with pytest.raises(serial.SerialException):
        serial.Serial(path)
    emu.restore_link()
    assert os.path.islink(path) and os.readlink(path) == emu.device
    h = Host(path)
    try:
        # the robot kept driving: no watchdog on board
        assert eventually(lambda: p.speeds(h.ask("E")) == (10, 10))
        h.ask("D", 0, 0)
    finally:
        h.close()


def test_link_comes_back_by_itself() -> None:
    config = EmulatorConfig(stop_on_link_loss=True)
    with KheperaEmulator(config) as emulator:
        h = Host(emulator.path)
        h.ask("D", 10, 10)
        h.close()
        emulator.lose_link(down_for=0.3)
        assert eventually(lambda: Path(emulator.path).exists())
        h = Host(emulator.path)
        try:
            assert eventually(lambda: p.speeds(h.ask("E")) == (0, 0))
        finally:
            h.close()


def test_fault_settings_are_validated(emu: KheperaEmulator) -> None:
    for name, value in [
        ("latency_s", -1.0),
        ("drop_reply", 1.5),
        ("baud", 0),
        ("mute", 1),
        ("latency_s", math.nan),
        ("garbage_max_bytes", 0),
    ]:
        with pytest.raises(EmulatorError, match=name):
            setattr(emu.faults, name, value)
    with pytest.raises(EmulatorError, match="unknown fault"):
        emu.faults.latency = 1.0  # type: ignore[attr-defined]
    with pytest.raises(EmulatorError):
        Faults(drop_command=-0.1)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("name", "a/b"),
        ("pose", (0.0, math.nan, 0.0)),
        ("reply_terminator", b";"),
        ("bad_arguments", "ignore"),
        ("analog", (0, 0, 0)),
        ("bios_version", "5,02"),
        ("profile", (200, 64, 20, 64)),
        ("banner", ("two\nlines",)),
        ("restart_command", "re\rstart"),
        ("restart_command", ""),
    ],
)
def test_config_is_validated(field: str, value: object) -> None:
    with pytest.raises(RobotConfigError, match=field):
        EmulatorConfig(**{field: value})  # type: ignore[arg-type]


def test_actions_need_a_started_emulator() -> None:
    with pytest.raises(EmulatorError, match="not started"):
        KheperaEmulator().reset()


# -- fleets and shared worlds ----------------------------------------------------------------


def test_fleet_shares_a_world_and_faults_stay_per_robot() -> None:
    with EmulatorFleet(3, config=EmulatorConfig(seed=3)) as fleet:
        assert len(set(fleet.paths)) == 3 and len(fleet) == 3
        assert [Path(q).name for q in fleet.paths] == ["khepera00", "khepera01", "khepera02"]
        hosts = [Host(q) for q in fleet.paths]
        try:
            fleet[1].faults.mute = True
            fleet[2].faults.garbage_before_reply = 1.0
            hosts[1].send("B")
            assert p.version(hosts[0].ask("B")) == ("5.02", "5.01")
            assert p.version(hosts[2].ask("B")) == ("5.02", "5.01")
            assert hosts[1].silent_for(0.2)
            assert hosts[0].junk == [] and len(hosts[2].junk) == 1
            assert len(fleet.world) == 3
            assert [e.pose[0] for e in fleet] == pytest.approx([0.0, 0.2, 0.4])
        finally:
            for h in hosts:
                h.close()
    assert all(not os.path.exists(q) for q in fleet.paths)


def test_proximity_sees_other_robots_and_walls() -> None:
    world = EmulatedWorld(WorldConfig.arena(-0.5, -0.5, 0.5, 0.5))
    poses = [(0.0, 0.0, 0.0), (0.1, 0.0, math.pi), (0.46, 0.3, 0.0)]
    with EmulatorFleet(3, world=world, poses=poses) as fleet:
        hosts = [Host(q) for q in fleet.paths]
        try:
            facing = p.proximity(hosts[0].ask("N"))
            assert facing[2] > 0 and facing[3] > 0  # the front pair sees robot 1, 3 cm ahead
            assert facing[0] == facing[5] == facing[6] == facing[7] == 0
            assert p.proximity(hosts[1].ask("N"))[2:4] == facing[2:4]  # symmetric scene
            at_wall = p.proximity(hosts[2].ask("N"))
            assert at_wall[2] > 0 and at_wall[3] > 0 and at_wall[6] == at_wall[7] == 0
        finally:
            for h in hosts:
                h.close()


def test_fleet_needs_matching_poses() -> None:
    with pytest.raises(EmulatorError, match="poses"):
        EmulatorFleet(2, poses=[(0.0, 0.0, 0.0)])
    with pytest.raises(EmulatorError, match="count"):
        EmulatorFleet(0)


@pytest.mark.slow
def test_thirty_robots_answer_together() -> None:
    with EmulatorFleet(30, config=EmulatorConfig(seed=5)) as fleet:
        hosts = [Host(q) for q in fleet.paths]
        try:
            for _ in range(20):
                for h in hosts:
                    h.send("D", 5, -5)
                for h in hosts:
                    item = h.next_item()
                    assert item is not None
                    p.check_reply("D", item)
            assert all(len(e.received) == 20 for e in fleet)
        finally:
            for h in hosts:
                h.close()


@pytest.mark.slow
def test_soak_every_fault_at_once_never_breaks_the_emulator() -> None:
    """Seven robots with every fault switched on and off at random; each recovers cleanly."""
    import numpy as np

    rng = np.random.default_rng(11)
    faults = Faults(
        latency_s=0.002, jitter_s=0.004, drop_reply=0.1, drop_command=0.05,
        garbage_before_reply=0.2, garbage_rate_hz=5.0, baud=115200,
    )
    with EmulatorFleet(7, config=EmulatorConfig(seed=21), faults=faults) as fleet:
        hosts: list[Host | None] = [Host(q) for q in fleet.paths]
        for round_ in range(60):
            k = int(rng.integers(7))
            event = rng.random()
            if event < 0.05:
                fleet[k].reset()
            elif event < 0.08 and fleet[k].link_up:
                fleet[k].lose_link(down_for=0.1)
                host = hosts[k]
                if host is not None:
                    host.close()
                hosts[k] = None
            elif event < 0.12:
                fleet[k].faults.garbage_terminated = not fleet[k].faults.garbage_terminated
            for j, host in enumerate(hosts):
                if host is None:
                    if Path(fleet.paths[j]).exists():
                        try:
                            hosts[j] = Host(fleet.paths[j])
                        except serial.SerialException:
                            pass  # the link went down again between the check and the open
                    continue
                try:
                    host.send("D", round_ % 20, -(round_ % 20))
                    host.next_item(0.05)
                except serial.SerialException:
                    host.close()
                    hosts[j] = None
        for emulator in fleet:
            emulator.faults = Faults()
            emulator.restore_link()
        for j, host in enumerate(hosts):
            if host is not None:
                host.close()
            clean = Host(fleet.paths[j])
            try:
                clean.send("B")
                assert p.version(clean.until_reply("B")[-1]) == ("5.02", "5.01")
            finally:
                clean.close()
        assert all(e.error is None for e in fleet)
        assert all(len(e.received) > 20 for e in fleet)


def test_wire_time_delivers_bytes_at_the_baud_rate_noise_first(emu: KheperaEmulator) -> None:
    # 9600 baud, 8N2: each byte leaves 11/9600 s after the previous one, so the host reads a noise
    # line whole well before the reply that follows it is complete (never in one write)
    emu.faults.baud = 9600
    emu.faults.garbage_before_reply = 1.0
    fd = os.open(emu.path, os.O_RDWR | os.O_NOCTTY)
    try:
        while select.select([fd], [], [], 0.2)[0]:  # the start-up banner
            os.read(fd, 4096)
        os.write(fd, b"E\r")
        arrivals: list[tuple[float, bytes]] = []
        deadline = time.monotonic() + REPLY_TIMEOUT
        while not b"".join(b for _, b in arrivals).endswith(b"e,0,0\r\n"):
            assert time.monotonic() < deadline, arrivals
            if select.select([fd], [], [], 0.5)[0]:
                arrivals.append((time.monotonic(), os.read(fd, 4096)))
    finally:
        os.close(fd)
    stream = b"".join(b for _, b in arrivals)
    noise_end = stream.index(b"\r\n") + 2
    assert stream[noise_end:] == b"e,0,0\r\n"
    assert len(arrivals) > 3  # piecewise, not one write
    received = 0
    for t, chunk in arrivals:
        received += len(chunk)
        if received >= noise_end:
            noise_at = t
            break
    # the reply's 7 bytes take 7.3 ms on the wire after the noise line (a lower bound: safe)
    assert arrivals[-1][0] - noise_at >= 6 * 11 / 9600


def test_restart_reboots_and_answers_with_the_banner(host: Host, emu: KheperaEmulator) -> None:
    host.ask("D", 20, 20)
    assert eventually(lambda: emu.counters[0] > 100)
    host.port.write(b"restart\r")
    assert eventually(lambda: host.next_item(0.05) is None and len(host.junk) >= 2)
    assert [j.raw.decode() for j in host.junk] == list(emu.config.banner)
    assert emu.world.targets(emu.index) == (0.0, 0.0)
    assert p.positions(host.ask("H")) == (0, 0)
    assert emu.received[-2].raw == b"restart"


def test_restart_unknown_to_the_firmware_is_not_found() -> None:
    with KheperaEmulator(EmulatorConfig(restart_command=None)) as emu:
        h = Host(emu.path)
        try:
            h.port.write(b"restart\r")
            assert isinstance(h.next_item(), p.NotFound)
        finally:
            h.close()
