"""The command line's own contract: help, version, unknown commands."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from flocklab.cli import build_parser, main
from conftest import Spawn


def test_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for action in build_parser()._subparsers._group_actions:  # type: ignore[union-attr]
        for name in action.choices:
            assert name in out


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
