"""A fleet of Khepera II robots over real pseudo-terminals: one slow or dead robot delays nobody."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from robots.emulator_fleet import EmulatorFleet
from robots.emulator_config import EmulatorConfig, Faults
from robots.errors import PortError, RobotConfigError, RobotError
from robots.fleet import Fleet, FleetConfig, RobotHealth, Ticker, TickDelivery
from robots.khepera import KheperaConfig
from robots.model import KheperaModel

# A reply timeout far beyond a healthy robot's round trip on a loaded machine (tens of ms at
# worst), so that a healthy robot never times out, and a generous period for the same reason.
ROBOT = KheperaConfig(reply_timeout=0.5, retries=1, reconnect_initial=0.02, reconnect_max=0.1)
CONFIG = FleetConfig(
    robot=ROBOT, period=0.1, watchdog_timeout=5.0, lost_after=1.0, stop_timeout=2.0
)


@pytest.fixture
def emulators() -> Iterator[EmulatorFleet]:
    with EmulatorFleet(5, config=EmulatorConfig(seed=3)) as fleet:
        yield fleet
        assert all(e.error is None for e in fleet)


def d_args(emu: object, since: int = 0) -> list[tuple[int | str, ...]]:
    return [r.args for r in emu.received[since:] if r.letter == "D"]  # type: ignore[attr-defined]


def wait_all(
    emulators: EmulatorFleet, args: tuple[int, int], *, since: list[int] | None = None
) -> None:
    for k, emu in enumerate(emulators):
        got = emu.wait_for(lambda r: r.letter == "D" and r.args == args, 10.0,
                           since=since[k] if since else 0)
        assert got is not None, f"robot {k} never received D,{args[0]},{args[1]}"


def run_ticks(
    fleet: Fleet,
    ticks: int,
    v: np.ndarray,
    omega: np.ndarray,
    *,
    until: Callable[[tuple[RobotHealth, ...]], bool] | None = None,
    max_ticks: int = 300,
) -> list[TickDelivery]:
    """Send ``ticks`` ticks, then more (up to ``max_ticks``) until ``until(fleet.health())``."""
    for tick, _ in Ticker(fleet.config.period, max_ticks):
        if tick >= ticks and (until is None or until(fleet.health())):
            break
        fleet.send(v, omega)
    fleet.halt()
    return fleet.deliveries()


def test_every_robot_gets_its_own_command(emulators: EmulatorFleet) -> None:
    v = np.linspace(0.0, 0.2, len(emulators))
    omega = np.linspace(-0.5, 0.5, len(emulators))
    wheels_first, _ = KheperaModel().wheel_commands(v, omega)  # the first tick carries nothing
    with Fleet(emulators.paths, CONFIG) as fleet:
        tick = fleet.send(v, omega)
        assert tick == 0
        for k, emu in enumerate(emulators):
            expected = (int(wheels_first[k, 0]), int(wheels_first[k, 1]))
            assert emu.wait_for(lambda r: r.args == expected and r.letter == "D", 10.0)
        wheels = np.array([[3, 4]] * len(emulators))
        assert fleet.send_wheel_speeds(wheels) == 1
        wait_all(emulators, (3, 4))
        health = fleet.health()
    assert [h.port for h in health] == emulators.paths
    assert all(isinstance(h, RobotHealth) for h in health)
    # closing halted the fleet: every robot's last command is a confirmed stop
    assert all(d_args(emu)[-1] == (0, 0) for emu in emulators)


def test_ticks_delivered_to_a_healthy_fleet(emulators: EmulatorFleet) -> None:
    n = len(emulators)
    with Fleet(emulators.paths, CONFIG) as fleet:
        deliveries = run_ticks(fleet, 12, np.full(n, 0.05), np.zeros(n))
        health = fleet.health()
    assert [d.tick for d in deliveries] == list(range(12))
    assert all(d.delivered.shape == (n,) for d in deliveries)
    # on a loaded machine a tick may be late; most must get through to every robot
    share = np.mean([d.all_delivered for d in deliveries])
    assert share >= 0.5
    assert all(h.commands_confirmed >= 6 for h in health)
    assert all(h.state in ("ok", "degraded") for h in health)
    assert all(h.rtt_median > 0 for h in health)


def test_a_slow_robot_delays_nobody(emulators: EmulatorFleet) -> None:
    slow = 2
    emulators[slow].faults.latency_s = 1.5  # far beyond the period and the reply timeout
    n = len(emulators)
    with Fleet(emulators.paths, CONFIG) as fleet:
        deliveries = run_ticks(fleet, 12, np.full(n, 0.05), np.zeros(n))
        health = fleet.health()
    delivered = np.array([d.delivered for d in deliveries])
    others = np.delete(np.arange(n), slow)
    # (a late 'd' can pass for the reply to a newer D: the protocol cannot tell them apart)
    assert delivered[:, slow].mean() < 0.5
    assert delivered[:, others].mean() >= 0.5
    assert health[slow].state != "ok" and health[slow].timeouts > 0
    assert health[slow].ticks_skipped > 0  # its thread skipped to the newest command
    assert all(health[k].timeouts == 0 for k in others)


FAULTS = {
    "dropped replies": {"drop_reply": 0.3},
    "dropped commands": {"drop_command": 0.3},
    "garbage on replies": {"garbage_before_reply": 0.3, "garbage_terminated": False},
    "garbage bursts": {"garbage_rate_hz": 50.0},
    "latency and jitter": {"latency_s": 0.01, "jitter_s": 0.02},
    "9600 baud wire time": {"baud": 9600},
    "mute": {"mute": True},
}


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_a_fault_on_one_robot_leaves_the_others_alone(
    emulators: EmulatorFleet, fault: str
) -> None:
    faulty = 3
    for name, value in FAULTS[fault].items():
        setattr(emulators[faulty].faults, name, value)
    n = len(emulators)
    config = FleetConfig(
        robot=KheperaConfig(reply_timeout=0.5, retries=3), period=0.1, stop_timeout=2.0
    )

    def faulty_done(health: tuple[RobotHealth, ...]) -> bool:
        # a fault costs the faulty robot whole reply timeouts: give it ticks until it shows
        if fault == "mute":
            return "no reply" in health[faulty].last_error
        return health[faulty].commands_confirmed >= 5

    with Fleet(emulators.paths, config) as fleet:
        deliveries = run_ticks(fleet, 10, np.full(n, 0.05), np.zeros(n), until=faulty_done)
        health = fleet.health()
    delivered = np.array([d.delivered for d in deliveries])
    others = np.delete(np.arange(n), faulty)
    assert delivered[:, others].mean() >= 0.5
    assert all(health[k].timeouts == 0 and health[k].last_error == "" for k in others)
    if fault == "mute":  # reported: no reply, lost
        assert health[faulty].commands_confirmed == 0 and health[faulty].state == "lost"
        assert "no reply" in health[faulty].last_error
    else:  # recovered: the robot got its commands
        assert health[faulty].commands_confirmed >= 5


def test_a_reset_mid_run_is_survived(emulators: EmulatorFleet) -> None:
    n = len(emulators)
    with Fleet(emulators.paths, CONFIG) as fleet:
        for tick, _ in Ticker(CONFIG.period, 10):
            if tick == 4:
                emulators[0].reset()  # banner, motors stopped, counters zero
            fleet.send_wheel_speeds(np.full((n, 2), 10 + tick))
        marks = [e.mark() for e in emulators]
        fleet.send_wheel_speeds(np.full((n, 2), 33))
        wait_all(emulators, (33, 33), since=marks)  # the reset robot is driven again


def test_a_dead_port_delays_nobody_and_is_lost(emulators: EmulatorFleet) -> None:
    dead = 1
    n = len(emulators)
    with Fleet(emulators.paths, CONFIG) as fleet:
        fleet.send(np.zeros(n), np.zeros(n))
        wait_all(emulators, (0, 0))
        emulators[dead].lose_link()
        deliveries = run_ticks(fleet, 10, np.full(n, 0.05), np.zeros(n))
        health = fleet.health()
        report = fleet.halt()
    delivered = np.array([d.delivered for d in deliveries])
    others = np.delete(np.arange(n), dead)
    assert not delivered[1:, dead].any()
    assert delivered[:, others].mean() >= 0.5
    assert health[dead].state == "lost"
    assert "no such device" in health[dead].last_error or "link lost" in health[dead].last_error
    assert not report.confirmed[dead] and emulators.paths[dead] in report.unconfirmed()[0]
    assert all(report.confirmed[k] for k in others)


def test_a_lost_robot_reconnects_and_recovers(emulators: EmulatorFleet) -> None:
    n = len(emulators)
    with Fleet(emulators.paths, CONFIG) as fleet:
        fleet.send(np.zeros(n), np.zeros(n))
        wait_all(emulators, (0, 0))
        emulators[0].lose_link(down_for=0.3)
        marks = [e.mark() for e in emulators]
        for tick, _ in Ticker(CONFIG.period, 200):
            fleet.send_wheel_speeds(np.full((n, 2), 5))
            health = fleet.health()
            if health[0].reconnects and health[0].state == "ok" and tick > 5:
                break
        assert health[0].reconnects == 1
        wait_all(emulators, (5, 5), since=marks)


def test_the_watchdog_stops_a_robot_when_commands_stop(emulators: EmulatorFleet) -> None:
    config = FleetConfig(robot=ROBOT, period=0.08, watchdog_timeout=0.3)
    n = len(emulators)
    with Fleet(emulators.paths, config) as fleet:
        fleet.send_wheel_speeds(np.full((n, 2), 20))
        wait_all(emulators, (20, 20))
        marks = [e.mark() for e in emulators]
        # the controller falls silent: within the watchdog time every robot gets D,0,0
        wait_all(emulators, (0, 0), since=marks)
        deadline = time.monotonic() + 10.0
        while not all(h.watchdog_stops == 1 for h in fleet.health()):
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert all(e.world.targets(e.index) == (0.0, 0.0) for e in emulators)
        # commands arriving again re-arm it
        fleet.send_wheel_speeds(np.full((n, 2), 7))
        wait_all(emulators, (7, 7), since=marks)


def test_halt_stops_everyone_and_refuses_more(emulators: EmulatorFleet) -> None:
    n = len(emulators)
    fleet = Fleet(emulators.paths, CONFIG)
    try:
        fleet.send_wheel_speeds(np.full((n, 2), 9))
        report = fleet.halt()
        assert report.all_confirmed and report.ports == tuple(emulators.paths)
        assert all(d_args(e)[-1] == (0, 0) for e in emulators)
        with pytest.raises(RobotError, match="halted"):
            fleet.send(np.zeros(n), np.zeros(n))
        assert fleet.halt() is report
    finally:
        fleet.close()


def test_replies_wait_for_before_replies_while_the_commands_are_already_out(emulators: EmulatorFleet) -> None:
    n = len(emulators)
    seen: dict[str, object] = {}
    with Fleet(emulators.paths, CONFIG) as fleet:
        marks = [e.mark() for e in emulators]
        confirmed = [h.commands_confirmed for h in fleet.health()]

        def hold() -> None:
            # every robot has its command (the ticker's write); no robot's thread has read a reply
            seen["received"] = [
                e.wait_for(lambda r: r.letter == "D" and r.args == (7, -7), 10.0, since=m) is not None
                for e, m in zip(emulators, marks, strict=True)
            ]
            time.sleep(0.05)  # the replies are in the ports' buffers by now
            seen["confirmed"] = [h.commands_confirmed for h in fleet.health()]

        tick = fleet.send_wheel_speeds(np.tile([7, -7], (n, 1)), before_replies=hold)
        assert seen["received"] == [True] * n
        assert seen["confirmed"] == confirmed
        assert fleet.wait_done(tick, 5.0).all()  # read after the hold, no retry needed
        assert all(h.retries == 0 for h in fleet.health())


def test_a_halt_during_before_replies_is_the_last_command(emulators: EmulatorFleet) -> None:
    n = len(emulators)
    fleet = Fleet(emulators.paths, CONFIG)
    try:
        report: list[object] = []
        fleet.send_wheel_speeds(np.full((n, 2), 5), before_replies=lambda: report.append(fleet.halt()))
        assert report[0].all_confirmed  # type: ignore[attr-defined]
        assert all(d_args(e)[-1] == (0, 0) for e in emulators)
    finally:
        fleet.close()


def test_a_missing_port_fails_the_fleet_naming_it(emulators: EmulatorFleet) -> None:
    ports = [*emulators.paths[:2], "/dev/does-not-exist"]
    with pytest.raises(PortError, match="/dev/does-not-exist"):
        Fleet(ports, CONFIG)
    # the ports opened before it were closed again: they can be opened now
    with Fleet(emulators.paths[:2], CONFIG) as fleet:
        assert len(fleet) == 2


def test_bad_input_is_refused(emulators: EmulatorFleet) -> None:
    with pytest.raises(RobotConfigError, match="twice"):
        Fleet([emulators.paths[0]] * 2, CONFIG)
    with pytest.raises(RobotConfigError, match="watchdog_timeout"):
        FleetConfig(period=0.08, watchdog_timeout=0.05)
    with Fleet(emulators.paths, CONFIG) as fleet:
        with pytest.raises(RobotConfigError, match="wheels"):
            fleet.send_wheel_speeds(np.zeros((2, 2), dtype=int))
        with pytest.raises(RobotConfigError, match="wheels"):
            fleet.send_wheel_speeds(np.zeros((len(emulators), 2)))  # floats are not wheel units
        with pytest.raises(ValueError, match="finite"):
            fleet.send(np.full(len(emulators), np.nan), np.zeros(len(emulators)))


def test_ticker_keeps_an_absolute_schedule() -> None:
    period = 0.01
    lateness = []
    for tick, late in Ticker(period, 6):
        lateness.append(late)
        if tick == 1:
            time.sleep(4 * period)  # a control step that overran: later ticks catch up
    assert len(lateness) == 6
    # never early (lower bounds only: they hold however loaded the machine is)
    assert all(late >= 0 for late in lateness)
    # tick 2 was due at 2 periods but the step of tick 1 ended after 5: it is late, not shifted
    assert lateness[2] >= 3 * period - 1e-3
    with pytest.raises(RobotConfigError):
        Ticker(0.0)


@pytest.mark.slow
def test_soak_30_robots_with_faults_on_a_third() -> None:
    """30 robots for 150 ticks at 80 ms, faults switching on and off; healthy ones keep up."""
    rng = np.random.default_rng(11)
    n = 30
    faulty = rng.choice(n, size=10, replace=False)
    healthy = np.setdiff1d(np.arange(n), faulty)
    kinds = list(FAULTS.items())
    config = FleetConfig(robot=KheperaConfig(reply_timeout=0.05, retries=2, reconnect_initial=0.05))
    with EmulatorFleet(n, config=EmulatorConfig(seed=12)) as emulators:
        with Fleet(emulators.paths, config) as fleet:
            for tick, _ in Ticker(config.period, 150):
                if tick % 30 == 0:  # every 2.4 s a new fault on each faulty robot
                    for k in faulty:
                        emu = emulators[int(k)]
                        emu.faults = Faults()
                        if emu.link_up and rng.random() < 0.1:
                            emu.lose_link(down_for=0.5)
                        for name, value in kinds[int(rng.integers(len(kinds)))][1].items():
                            setattr(emu.faults, name, value)
                fleet.send_wheel_speeds(np.full((n, 2), tick % 40 - 20))
            for emu in emulators:  # every robot answers again before the final stop
                emu.faults = Faults()
                if not emu.link_up:
                    emu.restore_link()
            deliveries = fleet.deliveries()
            report = fleet.halt(timeout=10.0)
        delivered = np.array([d.delivered for d in deliveries])
        assert delivered[:, healthy].mean() >= 0.8
        assert report.all_confirmed, report.unconfirmed()
        assert all(
            [r.args for r in e.received if r.letter == "D"][-1] == (0, 0) for e in emulators
        )
        assert all(e.error is None for e in emulators)


def test_send_carries_the_rounding_error_and_direct_wheels_clear_it(emulators: EmulatorFleet) -> None:
    """2 mm/s is a quarter wheel step: the carry makes every fourth tick or so a one-unit step, as
    the simulator's model does; wheel speeds sent directly start the carry afresh."""
    model = KheperaModel()
    n = len(emulators)
    v, omega = np.full(n, 0.002), np.zeros(n)
    with Fleet(emulators.paths, CONFIG) as fleet:
        since = [emu.mark() for emu in emulators]
        carry = None
        expected = []
        for _ in range(6):
            wheels, carry = model.wheel_commands(v, omega, carry)
            expected.append(tuple(wheels[0].tolist()))
            fleet.send(v, omega)
            wait_all(emulators, expected[-1], since=since)
            since = [emu.mark() for emu in emulators]
        assert any(w != (0, 0) for w in expected)
        fleet.send_wheel_speeds(np.zeros((n, 2), dtype=int))
        wait_all(emulators, (0, 0), since=since)
        since = [emu.mark() for emu in emulators]
        fleet.send(v, omega)  # a fresh carry: 2 mm/s alone rounds to a stop
        wait_all(emulators, (0, 0), since=since)
        assert all(d_args(emu, since[k])[0] == (0, 0) for k, emu in enumerate(emulators))
