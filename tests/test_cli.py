"""The command line's own contract: help, version, unknown commands."""

from __future__ import annotations

import os
import pkgutil
import subprocess
import sys

import pytest

from flocklab import commands
from flocklab.cli import build_parser, main
from conftest import Spawn

HEAVY = ("numpy", "scipy", "cv2", "rerun", "pyarrow", "dask", "distributed", "matplotlib", "mcap")


def test_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for action in build_parser()._subparsers._group_actions:  # type: ignore[union-attr]
        for name in action.choices:
            assert name in out
            assert commands.COMMANDS[name].split()[0] in out


def test_every_command_module_is_registered_and_every_registered_command_has_a_module() -> None:
    modules = {m.name for m in pkgutil.iter_modules(commands.__path__) if not m.name.startswith("_")}
    assert modules == set(commands.COMMANDS), "list each flocklab/commands/NAME.py in commands.COMMANDS"


@pytest.mark.parametrize("name", sorted(commands.COMMANDS))
def test_each_command_builds_its_own_parser(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: flocklab {name} ")


@pytest.mark.parametrize("argv", [["--help"], ["--version"], []])
def test_the_top_level_help_imports_no_command_and_nothing_heavy(argv: list[str]) -> None:
    # -X importtime lists every module the interpreter imported, on standard error.
    done = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "flocklab", *argv],
        capture_output=True, text=True, check=False, timeout=60,
    )
    assert done.returncode == (2 if not argv else 0)
    imported = {line.split("|")[-1].strip() for line in done.stderr.splitlines() if line.startswith("import time:")}
    assert "flocklab.cli" in imported  # the listing is read
    heavy = sorted(m for m in imported if m.split(".")[0] in HEAVY)
    command_modules = sorted(m for m in imported if m.startswith("flocklab.commands."))
    assert not heavy and not command_modules, f"`flocklab {' '.join(argv)}` imported {heavy + command_modules}"


def test_unknown_command_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["no-such-command"])
    assert exc.value.code == 2
    assert "no-such-command" in capsys.readouterr().err


def test_module_entry_point_runs() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "flocklab", "--version"],
        capture_output=True, text=True, check=False, timeout=60,
    )
    assert done.returncode == 0
    assert done.stdout.startswith("flocklab ")


def test_a_closed_output_pipe_is_not_a_traceback(spawn: Spawn) -> None:
    # `flocklab sim ... --json | head -c 1`: the reader is gone before the JSON is written
    reader, writer = os.pipe()
    try:
        proc = spawn(
            [sys.executable, "-m", "flocklab", "sim", "paper-7", "--steps", "20", "--json"],
            stdout=writer,
        )
    finally:
        os.close(writer)
        os.close(reader)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 141
    assert "Traceback" not in err
