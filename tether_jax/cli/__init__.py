"""Command-line interface: `tether-jax simulate | modes | reproduce | sweep | report`.

Bad input (unknown scenario, lengths outside (0, L_initial], malformed numbers) ends
with a one-line error on stderr and exit code 2; never a traceback.
"""

from __future__ import annotations

import sys

from . import _simulate, _sweep, _tune
from ._args import CLIError, Parser


def build_parser() -> Parser:
    """The parser of every verb (`simulate`, `modes`, `reproduce`, `sweep`, `report`,
    `tune`, `tune-report`)."""
    p = Parser(prog="tether-jax", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    _simulate.add_commands(sub)
    _sweep.add_commands(sub)
    _tune.add_commands(sub)
    return p


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if getattr(args, "json", False):
            args.progress = False
        return args.func(args)
    except CLIError as e:
        print(f"tether-jax: error: {e}", file=sys.stderr)
        return 2
    except ValueError as e:  # validation errors from the Python API
        print(f"tether-jax: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tether-jax: interrupted", file=sys.stderr)
        return 130


__all__ = ["CLIError", "build_parser", "main"]
