"""What the subcommand modules share: commands whose first argument picks one of their kinds.

A command group (`simtune bench`, `plot`, `pretrain`, `experiment`, `figures`, `study`) is a
command whose first argument picks one of its kinds; each kind has its own options and handler.
This module belongs to the library (it is what `simtune study` uses); running a planned set of
the reproduction's jobs is :mod:`simtune.cli.jobs`.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence

Handler = Callable[[argparse.Namespace], int]


def add_group(
    subparsers: argparse._SubParsersAction,
    name: str,
    help: str,
    *,
    description: str | None = None,
    dest: str = "kind",
) -> argparse._SubParsersAction:
    """Add the command `name` whose kinds are chosen by its first argument; return their parsers.

    The chosen kind is stored as `args.<dest>` and shown as `DEST` in the usage; it is required.
    """
    command = subparsers.add_parser(name, help=help, description=description)
    return command.add_subparsers(dest=dest, metavar=dest.upper(), required=True)


def add_kind(
    kinds: argparse._SubParsersAction,
    name: str,
    handler: Handler,
    *,
    help: str,
    description: str | None = None,
    parents: Sequence[argparse.ArgumentParser] = (),
) -> argparse.ArgumentParser:
    """Add the kind `name` of a group (:func:`add_group`), run by `handler(args)`.

    Returns:
        The kind's parser, for its options.
    """
    parser = kinds.add_parser(name, help=help, description=description, parents=list(parents))
    parser.set_defaults(handler=handler)
    return parser
