"""The `actseg` command line: one subcommand per module in `actseg.client.cli.commands`.

Each command module defines ``add_parser(subparsers)`` (registering its arguments and a ``func``) so that a new
command is one new file; this dispatcher never needs editing.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from actseg.client.cli import commands

DESCRIPTION = """\
actseg: live action segmentation of joint-angle streams.

Exact Bayesian change-point inference (Endres et al. 2011's polynomial Gauss-Wishart segments, filtered online
by the run-length recursion of Fearnhead & Liu 2007 / Adams & MacKay 2007, or offline by exact Bayesian
binning). Start with `actseg demo`; `actseg COMMAND --help` explains each command.
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="actseg", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    result = args.func(args)
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
