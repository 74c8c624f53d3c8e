"""What the command modules share: choices read on demand, commands with a parser of their own,
and the error exit.

Building the parser must not import Drake (``mpic-drake --help`` answers at once): a command's
choices that live in Drake-importing modules are :class:`LazyChoices`.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence


class LazyChoices(Sequence):
    """The names in ``module.attribute``, imported the first time argparse checks or shows them.

    Give the argument a ``metavar``: without one, argparse lists the choices as it adds it.

    Args:
        module: the module's import path.
        attribute: the name of a sequence or mapping of names in it.
    """

    def __init__(self, module: str, attribute: str):
        self._where = (module, attribute)
        self._names: list[str] | None = None

    def names(self) -> list[str]:
        """The choices (imports their module on the first call)."""
        if self._names is None:
            module, attribute = self._where
            self._names = list(getattr(importlib.import_module(module), attribute))
        return self._names

    def __getitem__(self, i):
        return self.names()[i]

    def __len__(self) -> int:
        return len(self.names())

    def __contains__(self, name) -> bool:
        return name in self.names()


def add_forwarded_command(subparsers, name: str, target: str, words: int, help: str) -> None:
    """A subcommand whose own ``main(argv)`` parses its arguments (``--help`` included).

    ``mpic-drake`` lists it, and hands it everything after its ``words`` command words.

    Args:
        subparsers: the ``add_subparsers`` object to add it to.
        name: the subcommand's name.
        target: ``"module:function"``, a function ``(argv: list[str]) -> int``.
        words: how many words name the command (``validate``: 1, ``bench mpc``: 2).
        help: its one-line help.
    """
    parser = subparsers.add_parser(name, help=help, add_help=False,
                                   description=f"{help} (options: {name} --help)")
    parser.add_argument("arguments", nargs=argparse.REMAINDER, help="its own options")
    parser.set_defaults(forward=(target, words))


def run_forwarded(forward: tuple[str, int], argv: list[str]) -> int:
    """Calls a forwarded command (see :func:`add_forwarded_command`) with its part of ``argv``."""
    target, words = forward
    module, function = target.split(":")
    return int(getattr(importlib.import_module(module), function)(argv[words:]) or 0)


def fail(command: str, message: str) -> int:
    """Prints ``mpic-drake COMMAND: MESSAGE`` on stderr and returns 2 (bad input)."""
    print(f"mpic-drake {command}: {message}", file=sys.stderr)
    return 2
