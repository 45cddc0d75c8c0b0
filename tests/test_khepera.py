"""The Khepera II driver and its transport, end to end over real pseudo-terminals.

Every test talks through real pyserial to :class:`robots.emulator.KheperaEmulator` serving the
protocol on an ``os.openpty`` pair; faults are injected in the emulator at run time.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots import protocol
from robots.emulator import KheperaEmulator
from robots.emulator_config import EmulatorConfig
from robots.errors import (
    NotAKhepera,
    PortError,
    ProtocolError,
    RobotConfigError,
    RobotError,
    RobotTimeout,
)
from robots.khepera import Khepera, KheperaConfig
from robots.safety import StopOnExit
from robots.transport import SerialSettings, Transport
from robots.model import KheperaModel

# Fast reconnects; a reply timeout far beyond a round trip on a loaded machine (tens of ms at
# worst), so that only an injected fault makes an attempt time out.
FAST = KheperaConfig(reply_timeout=1.0, reconnect_initial=0.02, reconnect_max=0.1)


@pytest.fixture
def emulator() -> Iterator[KheperaEmulator]:
    emu = KheperaEmulator(EmulatorConfig(seed=1))
    emu.start()
    yield emu
    emu.stop()
    assert emu.error is None


@pytest.fixture
def robot(emulator: KheperaEmulator) -> Iterator[Khepera]:
    with Khepera(emulator.path, FAST) as k:
        yield k


def last_args(emu: KheperaEmulator, letter: str) -> tuple[int | str, ...]:
    return [r for r in emu.received if r.letter == letter][-1].args


# ------------------------------------------------------------------ every command


def test_version_and_banner_survived(robot: Khepera) -> None:
    # the emulator printed its reset banner before the driver opened the port
    assert robot.version() == ("5.02", "5.01")
    assert robot.stats().replies == 1


def test_set_speed_sends_quantised_wheel_speeds(robot: Khepera, emulator: KheperaEmulator) -> None:
    sent = robot.set_speed(0.1, 0.5)
    expected = tuple(KheperaModel().wheel_commands(0.1, 0.5, feedback=False)[0][0].tolist())
    assert sent == expected == last_args(emulator, "D")
    # saturation: never beyond the paper's 40 cm/s however fast the controller asks
    fast = robot.set_speed(5.0, 0.0)
    assert fast == (48, 48) == last_args(emulator, "D")


def test_read_speeds_follows_the_command(robot: Khepera, emulator: KheperaEmulator) -> None:
    robot.set_wheel_speeds(12, -6)
    unit = KheperaModel().speed_unit_mps
    expected = pytest.approx((12 * unit, -6 * unit))
    # the emulated motors accelerate at a few units per 10 ms: poll (generously) until there
    deadline = time.monotonic() + 10.0
    seen = [robot.read_speeds()]
    while seen[-1] != expected and time.monotonic() < deadline:
        seen.append(robot.read_speeds())
    assert seen[-1] == expected
    assert seen[0][0] <= seen[-1][0]  # it accelerated towards the target, never beyond


def test_encoders_in_metres_and_reset(robot: Khepera, emulator: KheperaEmulator) -> None:
    robot.reset_encoders()
    assert emulator.counters == (0, 0)
    assert robot.read_encoders() == (0.0, 0.0)
    emulator.world.set_counters(emulator.index, 12000, -24000)  # 1 m forward, 2 m back
    assert robot.read_encoders() == pytest.approx((1.0, -2.0))


def test_encoders_unwrap_the_32_bit_counters(robot: Khepera, emulator: KheperaEmulator) -> None:
    emulator.world.set_counters(emulator.index, 2**31 - 600, -(2**31) + 1200)
    first = robot.read_encoders()
    emulator.world.set_counters(emulator.index, -(2**31) + 600, 2**31 - 1200)  # both wrapped
    second = robot.read_encoders()
    mpp = KheperaModel().metres_per_pulse
    assert second[0] - first[0] == pytest.approx(1200 * mpp)
    assert second[1] - first[1] == pytest.approx(-2400 * mpp)


def test_sensors_status_and_leds(robot: Khepera, emulator: KheperaEmulator) -> None:
    prox = robot.proximity()
    assert prox.shape == (8,) and prox.dtype == np.int64
    assert np.all((prox >= 0) & (prox <= 1023))
    amb = robot.ambient()
    assert amb.shape == (8,) and np.all(amb == emulator.config.ambient)
    status = robot.motion_status()
    assert status.left.mode == emulator.config.mode_codes[1]  # speed mode after reset
    robot.set_led(1, True)
    assert emulator.leds == (False, True)
    robot.set_led(1, False)
    assert emulator.leds == (False, False)


def test_stop_sends_d_0_0_and_is_confirmed(robot: Khepera, emulator: KheperaEmulator) -> None:
    robot.set_wheel_speeds(20, 20)
    robot.stop()
    assert last_args(emulator, "D") == (0, 0)
    assert emulator.world.targets(emulator.index) == (0.0, 0.0)


VALID_ARGS = {
    "A": (3800, 800, 100), "B": (), "C": (100, -100), "D": (5, -5), "E": (), "F": (3000, 20, 4000),
    "G": (7, 8), "H": (), "I": (3,), "J": (20, 64, 20, 64), "K": (), "L": (0, 1), "N": (),
    "O": (), "P": (40, -40), "R": (5,), "W": (9, 5), "T": (1, "X"),
}


@pytest.mark.parametrize("letter", sorted(protocol.COMMANDS))
def test_every_command_gets_its_checked_reply(
    letter: str, robot: Khepera, emulator: KheperaEmulator
) -> None:
    reply = robot.command(letter, *VALID_ARGS[letter])
    assert reply.letter == letter.lower()
    protocol.check_reply(letter, reply)
    assert emulator.received[-1].letter == letter
    assert emulator.received[-1].args == VALID_ARGS[letter]


def test_bad_arguments_never_reach_the_wire(robot: Khepera, emulator: KheperaEmulator) -> None:
    mark = emulator.mark()
    with pytest.raises(ProtocolError, match=emulator.path):
        robot.set_wheel_speeds(128, 0)
    with pytest.raises(ProtocolError):
        robot.command("I", 9)
    with pytest.raises(ProtocolError):
        robot.command("Q")
    assert emulator.mark() == mark


@settings(max_examples=25, deadline=None)
@given(
    v=st.floats(-1.0, 1.0, allow_nan=False),
    omega=st.floats(-4.0, 4.0, allow_nan=False),
)
def test_any_velocity_reaches_the_robot_as_the_units_law_says(v: float, omega: float) -> None:
    with KheperaEmulator() as emu, Khepera(emu.path, FAST) as k:
        sent = k.set_speed(v, omega)
        got = emu.received[-1].args
    assert got == sent == tuple(KheperaModel().wheel_commands(v, omega, feedback=False)[0][0].tolist())
    assert all(abs(w) <= 127 for w in got)


def test_cr_lf_terminators_and_8n1(emulator: KheperaEmulator) -> None:
    for terminator in (b"\n", b"\r\n"):
        config = KheperaConfig(serial=SerialSettings(terminator=terminator, stopbits=1))
        with Khepera(emulator.path, config) as k:
            assert k.version() == ("5.02", "5.01")
            k.set_wheel_speeds(3, 4)
        assert last_args(emulator, "D") == (3, 4)


# ------------------------------------------------------------------ contract, emulator or real robot
# As pyserial's own suite runs on loop:// by default and on an adapter when given one, these run
# against the emulator, and also against a real Khepera II when FLOCKLAB_KHEPERA_PORT names its
# port (it drives a few millimetres at 1 speed unit and always ends stopped).


@pytest.fixture(params=["emulator", "real robot"])
def any_robot(request: pytest.FixtureRequest) -> Iterator[Khepera]:
    if request.param == "real robot":
        port = os.environ.get("FLOCKLAB_KHEPERA_PORT")
        if not port:
            pytest.skip("set FLOCKLAB_KHEPERA_PORT to a Khepera II's port to run against it")
        with Khepera(port) as k, StopOnExit([k]):
            yield k
        return
    with KheperaEmulator() as emu, Khepera(emu.path, FAST) as k, StopOnExit([k]):
        yield k


def test_contract_version(any_robot: Khepera) -> None:
    bios, proto = any_robot.version()
    assert bios and proto


def test_contract_drive_read_and_stop(any_robot: Khepera) -> None:
    any_robot.reset_encoders()
    assert any_robot.read_encoders() == (0.0, 0.0)
    any_robot.set_wheel_speeds(1, 1)
    unit = any_robot.config.model.speed_unit_mps
    speeds = any_robot.read_speeds()
    assert all(0.0 <= s <= unit for s in speeds)
    any_robot.stop()
    deadline = time.monotonic() + 10.0
    while any_robot.read_speeds() != (0.0, 0.0):
        assert time.monotonic() < deadline, "the wheels never stopped"
    left, right = any_robot.read_encoders()
    assert 0.0 <= left < 0.05 and 0.0 <= right < 0.05


def test_contract_sensors(any_robot: Khepera) -> None:
    assert any_robot.proximity().shape == (8,)
    assert any_robot.ambient().shape == (8,)
    any_robot.motion_status()
    any_robot.set_led(0, True)
    any_robot.set_led(0, False)


# ------------------------------------------------------------------ injected faults


def test_latency_and_jitter_within_the_timeout(robot: Khepera, emulator: KheperaEmulator) -> None:
    emulator.faults.latency_s = 0.03
    emulator.faults.jitter_s = 0.02
    for _ in range(5):
        robot.read_speeds()
    stats = robot.stats()
    assert stats.timeouts == 0 and stats.retries == 0
    assert stats.rtt_median >= 0.03


def test_latency_beyond_the_timeout_is_reported(emulator: KheperaEmulator) -> None:
    emulator.faults.latency_s = 1.0  # the late 'e' must come after the next command was sent
    with Khepera(emulator.path, KheperaConfig(reply_timeout=0.05, retries=0)) as k:
        with pytest.raises(RobotTimeout, match=rf"{emulator.path}: no reply to 'E'.*1 attempt"):
            k.read_speeds()
        assert k.stats().timeouts == 1
    emulator.faults.latency_s = 0.0
    # the late 'e' arrives while the next command waits for its own reply: its letter is checked
    with Khepera(emulator.path, KheperaConfig(reply_timeout=2.0)) as k:
        assert k.version() == ("5.02", "5.01")
        assert k.stats().stale_replies == 1


def test_dropped_replies_are_retried(emulator: KheperaEmulator) -> None:
    emulator.faults.drop_reply = 0.3
    with Khepera(emulator.path, KheperaConfig(reply_timeout=0.3, retries=4)) as robot:
        for k in range(20):
            robot.set_wheel_speeds(k, -k)
        stats = robot.stats()
    assert stats.failures == 0
    assert stats.timeouts > 0 and stats.retries == stats.timeouts
    assert last_args(emulator, "D") == (19, -19)


def test_dropped_commands_are_retried(emulator: KheperaEmulator) -> None:
    emulator.faults.drop_command = 0.3
    with Khepera(emulator.path, KheperaConfig(reply_timeout=0.3, retries=4)) as robot:
        for _ in range(15):
            robot.read_encoders()
        assert robot.stats().failures == 0 and robot.stats().retries > 0


@pytest.mark.parametrize("terminated", [True, False])
def test_garbage_before_replies_is_resynchronised(
    emulator: KheperaEmulator, terminated: bool
) -> None:
    emulator.faults.garbage_before_reply = 0.2
    emulator.faults.garbage_terminated = terminated
    with Khepera(emulator.path, KheperaConfig(retries=5)) as robot:
        for k in range(20):
            robot.set_wheel_speeds(k, k)
            robot.read_speeds()
        stats = robot.stats()
    assert stats.failures == 0 and stats.junk_lines > 0
    if not terminated:
        # noise ran into the reply and spoilt it: resynchronise (bare terminator, flush, B probe)
        assert stats.resyncs > 0 and stats.retries > 0
        assert any(r.letter == "B" for r in emulator.received)


def test_spontaneous_garbage_between_commands(robot: Khepera, emulator: KheperaEmulator) -> None:
    # Bursts of unterminated noise (200 Hz) arrive while the host is idle between commands; the
    # next command must not take them for (part of) its reply. Noise that runs into a reply is
    # test_garbage_before_replies_is_resynchronised: per reply, so independent of machine load.
    emulator.faults.garbage_terminated = False
    for k in range(30):
        emulator.faults.garbage_rate_hz = 200.0
        time.sleep(0.02)
        emulator.faults.garbage_rate_hz = 0.0
        robot.set_wheel_speeds(k % 10, 0)
    assert robot.stats().failures == 0
    assert last_args(emulator, "D") == (9, 0)


def test_reset_mid_run_banner_and_recovery(robot: Khepera, emulator: KheperaEmulator) -> None:
    robot.set_wheel_speeds(30, 30)
    robot.read_encoders()
    emulator.reset()  # banner lines arrive unrequested; the motors stopped, counters are zero
    robot.set_wheel_speeds(30, 30)
    assert last_args(emulator, "D") == (30, 30)
    assert robot.version() == ("5.02", "5.01")
    assert robot.stats().failures == 0


banner_line = st.one_of(
    st.text(st.characters(min_codepoint=0, max_codepoint=127, blacklist_characters="\r\n"),
            max_size=300),
    st.sampled_from(["d", "e,1,2", "b,5.02,5.01", "Command not found", "h,x", "ROM of KHEPERA"]),
)


@settings(max_examples=15, deadline=None)
@given(banner=st.lists(banner_line, min_size=1, max_size=4))
def test_any_banner_mid_run_is_survived(banner: list[str]) -> None:
    # whatever a rebooting robot prints, the driver raises nothing but its own errors and
    # works again on the next command
    config = EmulatorConfig(banner=tuple(banner), seed=2)
    with KheperaEmulator(config) as emu, Khepera(emu.path, FAST) as k:
        k.set_wheel_speeds(9, 9)
        emu.reset()
        try:
            k.read_speeds()
        except RobotError:
            pass
        assert k.version() == ("5.02", "5.01")
        k.set_wheel_speeds(4, 4)
        assert last_args(emu, "D") == (4, 4)


def test_mute_robot_times_out_naming_the_port(emulator: KheperaEmulator) -> None:
    emulator.faults.mute = True
    with Khepera(emulator.path, KheperaConfig(reply_timeout=0.05)) as k:
        with pytest.raises(RobotTimeout, match=emulator.path):
            k.version()


def test_port_vanishes_and_comes_back(robot: Khepera, emulator: KheperaEmulator) -> None:
    robot.set_wheel_speeds(5, 5)
    emulator.lose_link()
    with pytest.raises(PortError, match=emulator.path):
        robot.set_wheel_speeds(6, 6)
    assert not robot.connected
    with pytest.raises(PortError, match="no such device|reconnect"):
        robot.set_wheel_speeds(6, 6)
    emulator.restore_link()
    reply = None
    deadline = time.monotonic() + 30.0  # back-off is 20..100 ms: it reconnects within a second
    while reply is None and time.monotonic() < deadline:
        try:
            reply = robot.version()
        except PortError:
            emulator.wait_for(lambda r: False, timeout=0.01)
    assert reply == ("5.02", "5.01")
    robot.set_wheel_speeds(7, 7)
    assert last_args(emulator, "D") == (7, 7)
    stats = robot.stats()
    assert stats.reconnects == 1 and stats.port_faults == 1 and stats.connected


def test_wire_time_at_9600_baud(emulator: KheperaEmulator) -> None:
    emulator.faults.baud = 9600
    with Khepera(emulator.path, FAST) as k:
        values = k.proximity()
        # "N\r" out, "n,v0,...,v7\r" back (the reply is complete at its CR; the LF follows),
        # 11 bits a byte (8N2): the round trip cannot be shorter than that (the lower bound
        # holds however loaded the machine is)
        reply = b"n," + b",".join(str(v).encode() for v in values) + b"\r"
        assert k.stats().rtt_last >= (2 + len(reply)) * 11 / 9600
        assert k.stats().timeouts == 0


# ------------------------------------------------------------------ ports, URLs, config


def test_missing_port_names_the_port(tmp_path: os.PathLike[str]) -> None:
    missing = os.path.join(tmp_path, "rfcomm9")
    with pytest.raises(PortError, match=rf"{missing}: no such device") as info:
        Khepera(missing)
    assert info.value.port == missing


def test_busy_port(robot: Khepera, emulator: KheperaEmulator) -> None:
    with pytest.raises(PortError, match=rf"{emulator.path}: busy"):
        Khepera(emulator.path)
    # the refused second opener did not disturb the first
    robot.set_wheel_speeds(1, 2)


@pytest.mark.parametrize("cls", ["PosixPollSerial", "VTIMESerial"])
def test_pyserial_url(emulator: KheperaEmulator, cls: str) -> None:
    # alt:// picks another of pyserial's port classes for the same device (spy:// would do too,
    # but pyserial 3.5 never closes spy's log file)
    with Khepera(f"alt://{emulator.path}?class={cls}", FAST) as k:
        assert k.version() == ("5.02", "5.01")
        k.set_wheel_speeds(2, 3)
    assert last_args(emulator, "D") == (2, 3)


def test_loop_url_is_not_a_khepera() -> None:
    with Khepera("loop://", KheperaConfig(reply_timeout=0.02)) as k:
        with pytest.raises(NotAKhepera, match="loop://"):
            k.version()


def test_unknown_url_scheme() -> None:
    with pytest.raises(PortError, match="nope://x"):
        Khepera("nope://x")


def test_silent_pty_is_a_timeout_not_a_crash() -> None:
    master, slave = os.openpty()
    try:
        with Khepera(os.ttyname(slave), KheperaConfig(reply_timeout=0.02, retries=1)) as k:
            with pytest.raises(RobotTimeout):
                k.version()
    finally:
        os.close(master)
        os.close(slave)


def test_transport_reports_a_vanished_port(emulator: KheperaEmulator) -> None:
    t = Transport(emulator.path)
    emulator.lose_link()
    with pytest.raises(PortError, match=emulator.path):
        t.write(b"B\r")
    assert not t.is_open
    t.close()


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"reply_timeout": 0.0}, "reply_timeout"),
        ({"retries": -1}, "retries"),
        ({"reconnect_initial": 1.0, "reconnect_max": 0.5}, "reconnect_max"),
        ({"rtt_window": 0}, "rtt_window"),
    ],
)
def test_config_errors_name_the_field(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(RobotConfigError, match=field):
        KheperaConfig(**kwargs)


@pytest.mark.parametrize(
    "kwargs, field",
    [({"baudrate": 1234}, "baudrate"), ({"stopbits": 3}, "stopbits"), ({"parity": "X"}, "parity"),
     ({"terminator": b";"}, "terminator")],
)
def test_serial_settings_errors_name_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(RobotConfigError, match=field):
        SerialSettings(**kwargs)  # type: ignore[arg-type]


def test_errors_are_robot_errors() -> None:
    for cls in (NotAKhepera, PortError, ProtocolError, RobotTimeout, RobotConfigError):
        assert issubclass(cls, RobotError)


def test_a_noise_line_ahead_of_every_reply_at_9600_baud_8n2(emulator: KheperaEmulator) -> None:
    # bytes paced at 9600 baud 8N2: the noise line arrives whole, and separately, before the
    # reply; the driver skips it (counted as junk) and waits for the reply within its deadline
    emulator.faults.baud = 9600
    emulator.faults.bits_per_byte = 11
    emulator.faults.garbage_before_reply = 1.0
    with Khepera(emulator.path, KheperaConfig(reply_timeout=0.3)) as k:
        for speed in range(10):
            k.set_wheel_speeds(speed, -speed)
        stats = k.stats()
    assert stats.replies == 10 and stats.failures == 0
    assert stats.retries == 0 and stats.resyncs == 0
    assert stats.junk_lines == 10
    assert [r.args for r in emulator.received if r.letter == "D"] == [(s, -s) for s in range(10)]


def test_junk_then_the_reply_from_a_hand_written_peer() -> None:
    # a peer that answers every line with a banner line, a pause, then the reply
    master, slave = os.openpty()
    try:
        import tty

        tty.setraw(slave)
        with Khepera(os.ttyname(slave), KheperaConfig(reply_timeout=0.5)) as k:
            import threading

            def peer() -> None:
                line = b""
                while not line.endswith(b"\r"):
                    line += os.read(master, 64)
                os.write(master, b"ROM of minirobot KHEPERA, version 5.02\r")
                time.sleep(0.05)
                os.write(master, b"b,5.02,5.01\r\n")

            thread = threading.Thread(target=peer, daemon=True)
            thread.start()
            assert k.version() == ("5.02", "5.01")
            thread.join(5.0)
            assert k.stats().junk_lines == 1 and k.stats().retries == 0
    finally:
        os.close(master)
        os.close(slave)
