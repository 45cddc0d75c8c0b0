"""The ``flocklab`` command line.

Each sub-command lives in its own module under :mod:`flocklab.commands` (named as the command,
listed with its one-line help in :data:`flocklab.commands.COMMANDS`) and exposes
``register(subparsers)``, which adds its parser and sets ``handler`` with
``parser.set_defaults(handler=...)``. Only the module of the command being run is imported: the
top-level help and version need none. A handler takes the parsed namespace and returns an exit
code. Handlers raise :class:`CliError` for problems the operator can act on; it is printed as one
line naming the option, file, field or port, and its exit code is returned (2 for bad input, 1 for
a device or run-time failure).
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
from collections.abc import Sequence

from flocklab import __version__, commands


class CliError(Exception):
    """An error the operator can act on: printed as one line, then the process exits.

    Parameters
    ----------
    message:
        One line that names the option, file, field or port at fault.
    exit_code:
        2 for bad options or input files (argparse's convention), 1 for run-time failures
        such as a robot that does not answer.
    """

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def seed(text: str) -> int:
    """``--seed``'s type: a whole number >= 0 (what numpy's generators take)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is negative: a seed is a whole number >= 0")
    return value


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The top-level parser: every command of :data:`flocklab.commands.COMMANDS` by name and help,
    and the whole parser of ``command`` (its module imported) when it is one of them."""
    parser = argparse.ArgumentParser(
        prog="flocklab",
        description="Multi-robot flocking experiments with vision in the loop "
        "(NSB control, Khepera II robots, two overhead cameras).",
    )
    parser.add_argument("--version", action="version", version=f"flocklab {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, help_line in commands.COMMANDS.items():
        if name == command:
            importlib.import_module(f"{commands.__name__}.{name}").register(subparsers)
        else:  # listed in the help, never parsed: the command on the line is `command`
            subparsers.add_parser(name, help=help_line, add_help=False)
    return parser


def command_of(argv: Sequence[str]) -> str | None:
    """The command named on a command line: its first word that is not an option (the top-level
    options, ``--help`` and ``--version``, take no value)."""
    return next((word for word in argv if not word.startswith("-")), None)


def write_stdout(text: str) -> None:
    """Write a command's result to standard output and flush it.

    Raises
    ------
    CliError
        Standard output is closed (``>&-``) or cannot take the text (``> /dev/full``), exit code 1.
    """
    if sys.stdout is None:
        raise CliError("standard output is closed: nowhere to write the result", 1)
    try:
        sys.stdout.write(text)
        sys.stdout.flush()
    except BrokenPipeError:
        raise
    except OSError as exc:
        _silence_stdout()
        raise CliError(f"standard output: cannot write the result ({exc.strerror or exc})", 1) from None


def _silence_stdout() -> None:
    """Point standard output at /dev/null, so the interpreter's final flush does not fail again."""
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, AttributeError, ValueError):
        pass


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the process exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        # Building the parser imports the command's module: numpy, OpenCV... (up to a second). A
        # Ctrl-C inside a C extension's import comes out as an ImportError with a traceback
        # (numpy's "could not import module datetime"), so SIGINT waits until the imports are
        # done and then interrupts here, where it is caught.
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            parser = build_parser(command_of(argv))
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        args = parser.parse_args(argv)
    except KeyboardInterrupt:
        print("flocklab: interrupted", file=sys.stderr)
        return 130
    try:
        code = int(args.handler(args) or 0)
    except CliError as exc:
        print(f"flocklab {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"flocklab {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of our output went away (`flocklab sim --json | head`): not an error of ours.
        _silence_stdout()
        return 141
    try:
        if sys.stdout is not None:
            sys.stdout.flush()
    except BrokenPipeError:
        _silence_stdout()
        return 141
    except OSError as exc:  # ``> /dev/full``: what the command printed did not arrive
        _silence_stdout()
        print(f"flocklab {args.command}: error: standard output: cannot write ({exc.strerror})", file=sys.stderr)
        return 1
    return code


if __name__ == "__main__":  # pragma: no cover - exercised through the console script
    sys.exit(main())
