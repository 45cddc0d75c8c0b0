"""Sub-commands of ``flocklab``: one module each, named as the command, imported only when it runs.

``flocklab --help`` lists the commands from :data:`COMMANDS` alone, without importing a single
command module (they import numpy, OpenCV, rerun...). Only the command given on the command line
has its module imported and its parser built (:func:`flocklab.cli.build_parser`), so a command
module may import whatever it needs at its top.

To add a command ``NAME``:

1. write ``flocklab/commands/NAME.py`` with ``register(subparsers)``, which calls
   ``parser = add_command(subparsers, "NAME", description=...)``, adds the options and sets the
   handler with ``parser.set_defaults(handler=...)`` (see :mod:`flocklab.cli` for handlers);
2. add ``"NAME": "one-line help"`` to :data:`COMMANDS`, in alphabetical order.

Modules whose name starts with an underscore are helpers, not commands. A test checks that every
command module is listed here and that ``flocklab --help`` imports none of them.

>>> from flocklab.commands import COMMANDS
>>> sorted(COMMANDS) == list(COMMANDS), COMMANDS["sim"]
(True, 'run a flocking scenario in the kinematic simulator')
"""

from __future__ import annotations

import argparse

__all__ = ["COMMANDS", "add_command"]

COMMANDS: dict[str, str] = {
    "calibrate": "calibrate cameras (intrinsics, pose on the floor, stereo), marker colours; check them",
    "demo": "the whole lab without hardware: cameras, tracker, controllers, driver, emulated robots",
    "export": "export a recorded run to Parquet tables, a rerun .rrd file or figures",
    "render": "write a synthetic dataset of camera frames with ground truth",
    "replay": "replay a recorded run into rerun, re-track its frames or re-control its poses",
    "robots": "check, drive and stop Khepera II robots over their serial links, or emulate some",
    "run": "run an experiment file (cameras, robots, controller, recording)",
    "sim": "run a flocking scenario in the kinematic simulator",
    "sweep": "run a scenario over parameters and seeds on a Dask cluster, results in Parquet",
    "track": "track the robots' markers and print their poses",
}
"""Command name -> its one-line help in ``flocklab --help``; the module is ``flocklab.commands.NAME``."""


def add_command(subparsers: argparse._SubParsersAction, name: str, **options: object) -> argparse.ArgumentParser:
    """The parser of command ``name`` with its help from :data:`COMMANDS`; ``options`` go to
    :meth:`argparse._SubParsersAction.add_parser` (``description=...``)."""
    return subparsers.add_parser(name, help=COMMANDS[name], **options)
