"""``flocklab run``: the all-emulated example end to end, ``--check`` on the lab template, bad input.

The emulated runs use ``--fast`` (a simulated clock: deterministic, independent of the machine's
load); the emulators, ptys and driver threads are ended by the demo rig inside the command, also
when it fails.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from flocklab.cli import main
from flocklab.loop_record import recontrol_loop
from recordings import schema
from recordings.reader import RunLog

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "flocklab" / "experiments"


def test_the_emulated_demo_runs_stops_every_robot_and_its_recording_reads_back(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    record = tmp_path / "run.mcap"
    assert main(["run", "demo-7", "--fast", "--duration", "4", "--record", str(record), "--json"]) == 0
    out, err = capsys.readouterr()
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["scenario"] == "demo-7" and summary["agents"] == 7 and summary["clock"] == "simulated"
    assert summary["robots_stopped"] == [1, 2, 3, 4, 5, 6, 7] and summary["stop_confirmed"]
    assert summary["collisions"] == 0 and summary["recording"] == str(record)
    run = RunLog.open(record)
    assert run.torn is None and run.tick_count >= summary["steps"]  # the stop closes one more tick
    assert run.manifest["command"] == "run"
    assert run.manifest["config"]["experiment"]["name"] == "demo-7"
    stops = [p for topic, _, _, p in run.messages([schema.EVENTS]) if p.get("kind") == "stop"]
    assert stops, "the end of the run is recorded as a stop event"
    report = recontrol_loop(run)
    assert report.identical, report


def test_a_dry_run_sends_nothing_and_still_records_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    record = tmp_path / "dry.mcap"
    assert main(["run", "demo-obstacle", "--fast", "--dry-run", "--duration", "2", "--record", str(record), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["dry_run"] and summary["stop_confirmed"]
    commands = [p for _, _, _, p in RunLog.open(record).messages([schema.COMMANDS])]
    assert commands and len(commands) == summary["steps"]


def test_check_on_the_lab_template_reports_the_missing_ports(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", str(EXPERIMENTS / "lab-7.toml"), "--check", "--no-record"]) == 1
    out, err = capsys.readouterr()
    for k in range(7):
        assert f"MISSING robot {k + 1}: /dev/rfcomm{k} does not exist" in out
    assert "robots (7, on serial ports)" in out and "controller nsb: d 0.25 m, r 0.3 m" in out
    assert err.count("\n") == 1 and "lab-7.toml" in err and "MISSING" in err


def test_check_passes_when_every_port_exists(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "exp"
    shutil.copytree(EXPERIMENTS / "lab-7", folder / "lab-7")
    (tmp_path / "configs").mkdir()
    shutil.copy(ROOT / "flocklab" / "configs" / "markers-7.toml", tmp_path / "configs")
    text = (EXPERIMENTS / "lab-7.toml").read_text()
    ports = []
    for k in range(7):
        port = tmp_path / f"rfcomm{k}"
        port.write_bytes(b"")
        ports.append(port)
        text = text.replace(f'"/dev/rfcomm{k}"', f'"{port}"')
    text = text.replace("device = 0", f'device = "{tmp_path / "video0"}"').replace("device = 1", f'device = "{tmp_path / "video1"}"')
    for name in ("video0", "video1"):
        (tmp_path / name).write_bytes(b"")
    (folder / "lab.toml").write_text(text)
    assert main(["run", str(folder / "lab.toml"), "--check", "--record", str(tmp_path / "r.mcap")]) == 0
    out = capsys.readouterr().out
    assert "MISSING" not in out and out.rstrip().endswith("output folder is present")
    assert f"recording: {tmp_path / 'r.mcap'}" in out


@pytest.mark.parametrize(
    ("edit", "named"),
    [
        (("port = \"/dev/rfcomm2\"", "port = \"/dev/rfcomm1\""), "robots[2].port"),
        (("vision = 0.1 ", "vision = -1 "), "rates.vision"),
        (("kind = \"nsb\"", "kind = \"olfati\""), "controller.kind"),
    ],
)
def test_bad_files_exit_2_naming_file_and_field(edit: tuple[str, str], named: str, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    text = (EXPERIMENTS / "demo-7.toml").read_text()
    if "rfcomm" in edit[0]:
        text = (EXPERIMENTS / "lab-7.toml").read_text()
        shutil.copytree(EXPERIMENTS / "lab-7", tmp_path / "lab-7")
    assert edit[0] in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(edit[0], edit[1], 1))
    assert main(["run", str(path), "--check"]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and named in err and err.count("\n") == 1


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["demo-7", "--duration", "-1"], "--duration"),
        (["demo-7", "--duration", "nan"], "--duration"),
        (["lab-7", "--fast", "--check"], "--fast"),
        (["demo-7", "--record", "x.mcap", "--no-record"], "--record"),
        (["demo-7", "--record", "/no/such/folder/x.mcap"], "--record"),
        (["nope"], "nope"),
    ],
)
def test_bad_options_exit_2_naming_the_option(argv: list[str], named: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", *argv]) == 2
    err = capsys.readouterr().err
    assert named in err and err.count("\n") == 1


def test_robots_on_ports_that_do_not_exist_exit_1_naming_the_port(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A lab file whose cameras are a rendered dataset and whose robots are on absent ports."""

    assert main(["render", "-o", str(tmp_path / "ds"), "--robots", "7", "--frames", "3"]) == 0
    capsys.readouterr()
    text = "\n".join([
        "[experiment]\nduration = 1.0",
        "[[cameras]]\nname = \"cam0\"\nfile = \"ds\"", "[[cameras]]\nname = \"cam1\"\nfile = \"ds\"",
        *[f"[[robots]]\nid = {k + 1}\nport = \"{tmp_path / f'absent{k}'}\"" for k in range(7)],
    ])
    (tmp_path / "lab.toml").write_text(text)
    assert main(["run", str(tmp_path / "lab.toml"), "--no-record"]) == 1
    err = capsys.readouterr().err
    assert "absent0" in err and err.count("\n") == 1


def _lab_on_ports(folder: Path, ports: list[str], *, duration: float, extra: tuple[str, ...] = ()) -> Path:
    """``lab.toml`` in ``folder``: both cameras on the rendered dataset ``ds``, the built-in
    markers, robot ``k + 1`` on ``ports[k]``, then the ``extra`` tables (TOML text)."""
    text = "\n".join([
        f"[experiment]\nduration = {duration}",
        "[[cameras]]\nname = \"cam0\"\nfile = \"ds\"", "[[cameras]]\nname = \"cam1\"\nfile = \"ds\"",
        "[markers]\nbuiltin = true",
        *[f"[[robots]]\nid = {k + 1}\nport = \"{port}\"" for k, port in enumerate(ports)],
        *extra,
    ])
    (folder / "lab.toml").write_text(text)
    return folder / "lab.toml"


def _guardians() -> list[int]:
    """Pids of this process's children that run ``robots.guardian``."""
    import os

    found = []
    for entry in Path("/proc").iterdir():
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == os.getpid() and b"robots.guardian" in cmdline:
            found.append(int(entry.name))
    return found


@pytest.mark.slow
def test_a_lab_run_on_ports_drives_the_robots_and_ends_with_every_robot_stopped(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The real lab path: robots on serial ports (emulated Khepera IIs on ptys, as a lab's
    /dev/rfcommN), cameras from recorded frames (a rendered dataset), the guardian on, real time."""
    from robots.emulator import EmulatorConfig
    from robots.emulator_fleet import EmulatorFleet

    assert main(["render", "-o", str(tmp_path / "ds"), "--robots", "3", "--frames", "40"]) == 0
    capsys.readouterr()
    with EmulatorFleet(3, config=EmulatorConfig(seed=1)) as robots:
        _lab_on_ports(tmp_path, robots.paths, duration=2.0, extra=(
            "[link]\nreply_timeout = 0.5\nwatchdog_timeout = 1.0",
            "[guardian]\nsilence = 2.0\nheartbeat_period = 0.05",
        ))
        record = tmp_path / "lab.mcap"
        assert main(["run", str(tmp_path / "lab.toml"), "--record", str(record), "--json"]) == 0
        summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert summary["steps"] > 0 and summary["command_ticks"] > 0 and summary["stop_confirmed"]
        assert summary["stopped_by"] == "duration" and not summary["dry_run"]
        assert not _guardians(), "the run's guardian outlived it"
        for emulator in robots:
            drives = [r.args for r in emulator.received if r.letter == "D"]
            assert len(drives) > 5, emulator.path  # commanded all along
            assert drives[-1] == (0, 0), (emulator.path, drives[-3:])  # and stopped at the end
    run = RunLog.open(record)
    assert run.torn is None and run.tick_count > 0
    sent = [m for _, _, _, m in run.messages([schema.COMMANDS])]
    assert sent and all(m["sent"] for m in sent)


@pytest.mark.slow
def test_a_lab_run_whose_frames_lag_its_clock_still_drives_the_robots(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Frames timed on another clock than the run's (a replay's recording time; here 1 s behind,
    as a loaded machine's skipped vision ticks leave it): a pose's age is what makes it stale, not
    the difference of the two clocks (which stopped every robot for the whole run)."""
    from robots.emulator import EmulatorConfig
    from robots.emulator_fleet import EmulatorFleet

    assert main(["render", "-o", str(tmp_path / "ds"), "--robots", "3", "--frames", "40"]) == 0
    capsys.readouterr()
    index = tmp_path / "ds" / "truth.jsonl"
    rows = [json.loads(line) for line in index.read_text().splitlines()]
    index.write_text("".join(json.dumps(row | {"t": row["t"] - 1.0}) + "\n" for row in rows))
    with EmulatorFleet(3, config=EmulatorConfig(seed=1)) as robots:
        _lab_on_ports(tmp_path, robots.paths, duration=2.0, extra=("[link]\nreply_timeout = 0.5\nwatchdog_timeout = 1.0",))
        assert main(["run", str(tmp_path / "lab.toml"), "--no-record", "--json"]) == 0
        moving = [sum(r.letter == "D" and r.args != (0, 0) for r in e.received) for e in robots]
        assert sum(moving) > 5, f"moving commands per robot: {moving}"
        for emulator in robots:
            assert [r.args for r in emulator.received if r.letter == "D"][-1] == (0, 0)


def _guardian_of(controller: int) -> int | None:
    """Pid of the running ``robots.guardian`` that guards ``controller``, None when there is none."""
    for entry in Path("/proc").iterdir():
        try:
            cmdline = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"robots.guardian" in cmdline and b"--controller" in cmdline:
            if cmdline[cmdline.index(b"--controller") + 1] == str(controller).encode():
                return int(entry.name)
    return None


def _holders(pid: int, fd_flag: str) -> str:
    """Which processes hold the pipe behind ``pid``'s descriptor given as ``--<fd_flag>``."""
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        fd = cmdline[cmdline.index(f"--{fd_flag}".encode()) + 1].decode()
        pipe = os.readlink(f"/proc/{pid}/fd/{fd}")
    except (OSError, ValueError):
        return "(guardian gone)"
    found = []
    for entry in Path("/proc").iterdir():
        try:
            for link in (entry / "fd").iterdir():
                if os.readlink(link) == pipe and int(entry.name) != pid:
                    name = (entry / "cmdline").read_bytes().replace(b"\0", b" ")[:80].decode(errors="replace")
                    found.append(f"pid {entry.name} fd {link.name} ({name})")
        except OSError:
            continue
    return f"{pipe} also held by: " + ("; ".join(found) or "nobody")


def _after_kill(robots, killed: float, guardian: int | None, stderr: Path) -> str:  # noqa: ANN001
    """What happened after the kill, for a failure message: each robot's lines, the guardian."""
    lines = []
    for emulator in robots:
        got = [f"{r.t - killed:+.3f} {r.raw!r}" for r in emulator.received if r.t >= killed - 0.3]
        lines.append(f"  {emulator.path} from -0.3 s: {', '.join(got) or 'nothing'} (error {emulator.error!r})")
    state = "gone"
    if guardian is not None:
        try:
            stat = Path(f"/proc/{guardian}/stat").read_text().rpartition(")")[2].split()
            wchan = Path(f"/proc/{guardian}/wchan").read_text()
            state = f"state {stat[0]}, wchan {wchan}; heartbeat {_holders(guardian, 'heartbeat-fd')}"
        except OSError:
            pass
    text = stderr.read_text(errors="replace").strip().splitlines()
    return "\n".join([
        "after the kill:", *lines, f"  guardian pid {guardian}: {state}",
        "  stderr of the run and its guardian (last 15 lines):", *[f"    {t}" for t in text[-15:]],
    ])


@pytest.mark.slow
def test_a_killed_lab_run_leaves_no_robot_moving(tmp_path: Path, spawn) -> None:  # noqa: ANN001
    """SIGKILL of ``flocklab run`` (nothing of it runs any more): its guardian stops every robot.

    Every robot's last command is ``D,0,0`` once the guardian has ended, and the guardian says it
    acted on end of file (at once) with every stop confirmed. A failure says what each robot
    received around the kill, whether the guardian still runs (and who else holds its heartbeat
    pipe) and what it printed."""
    import signal
    import sys
    import time

    from robots.emulator import EmulatorConfig
    from robots.emulator_fleet import EmulatorFleet

    assert main(["render", "-o", str(tmp_path / "ds"), "--robots", "3", "--frames", "100"]) == 0
    with EmulatorFleet(3, config=EmulatorConfig(seed=1)) as robots:
        _lab_on_ports(tmp_path, robots.paths, duration=60.0,
                      extra=("[link]\nreply_timeout = 0.5\nwatchdog_timeout = 5.0",))  # the driver's watchdog dies too
        stderr = tmp_path / "stderr.txt"  # a file: the guardian inherits it, and it never fills up
        with stderr.open("w") as err:
            run = spawn([sys.executable, "-m", "flocklab", "run", str(tmp_path / "lab.toml"), "--no-record"],
                        stderr=err)
        moving = robots[0].wait_for(lambda r: r.letter == "D" and r.args != (0, 0), timeout=120)
        if moving is None:
            ended = "still runs" if run.poll() is None else f"ended with exit code {run.returncode}"
            got = [r.raw for r in robots[0].received]
            pytest.fail(f"robot 1 was never driven in 120 s (the run {ended}); it received {len(got)} lines, "
                        f"the last {got[-3:]}; stderr: {stderr.read_text()[-2000:]!r}")
        guardian = _guardian_of(run.pid)
        assert guardian is not None, f"the run has no guardian: {stderr.read_text()}"
        # Marks and clock before the kill: the guardian's D,0,0 can reach a robot (~5 ms after the
        # kill) before this thread, preempted on a loaded machine, reads the clock after os.kill.
        marks = [emulator.mark() for emulator in robots]
        killed = time.monotonic()
        os.kill(run.pid, signal.SIGKILL)
        run.wait(timeout=30)
        def why() -> str:
            return _after_kill(robots, killed, guardian, stderr)

        for emulator, mark in zip(robots, marks, strict=True):
            stop = emulator.wait_for(lambda r: r.letter == "D" and r.args == (0, 0), timeout=10, since=mark)
            assert stop is not None, f"{emulator.path} was never stopped\n{why()}"
            assert stop.t - killed < 2.0, (emulator.path, stop.t - killed)  # 0.5 s idle; margin for load
        deadline = time.monotonic() + 10
        while _guardian_of(run.pid) is not None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert _guardian_of(run.pid) is None, f"the guardian did not end\n{why()}"
        time.sleep(0.3)  # the robots have handled every line written to them
        for emulator in robots:
            last = [r.args for r in emulator.received if r.letter == "D"][-1]
            assert last == (0, 0), f"{emulator.path} moved again\n{why()}"
        report = stderr.read_text()
        assert "exited or was killed" in report and "confirmed by 3 of 3" in report, why()
