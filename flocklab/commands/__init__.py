"""Sub-commands of ``flocklab``: one module each, discovered by :func:`flocklab.cli.build_parser`.

A module here defines ``register(subparsers: argparse._SubParsersAction) -> None``. Modules whose
name starts with an underscore are helpers, not commands.
"""
