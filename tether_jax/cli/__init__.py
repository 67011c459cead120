"""Command-line interface: `tether-jax simulate | modes | reproduce | sweep | report | ...`.

The verbs: simulate, modes, reproduce, sweep, report, tune, tune-report, reliability,
reliability-report, optimal and optimal-report (`tether-jax --help`).

Bad input (unknown scenario, lengths outside (0, L_initial], malformed numbers) ends
with a one-line error on stderr and exit code 2; never a traceback.
"""

from __future__ import annotations

import sys

from . import _modes, _optimal, _reliability, _simulate, _sweep, _tune
from ._args import CLIError, Parser


def build_parser() -> Parser:
    """The parser of every verb.

    Returns:
        The `Parser` with the subcommands `simulate`, `modes`, `reproduce`, `sweep`,
        `report`, `tune`, `tune-report`, `reliability`, `reliability-report`, `optimal`,
        `optimal-report`, `mode-study` and `mode-study-report`, each with its handler as
        `func`.
    """
    p = Parser(prog="tether-jax", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    _simulate.add_commands(sub)
    _sweep.add_commands(sub)
    _tune.add_commands(sub)
    _reliability.add_commands(sub)
    _optimal.add_commands(sub)
    _modes.add_commands(sub)
    return p


def main(argv=None) -> int:
    """Run the `tether-jax` command.

    Args:
        argv: the arguments (None: `sys.argv[1:]`); `--json` turns the progress off.

    Returns:
        The exit code: the verb's (0, or 1 for a chunk failed on a Dask cluster), 2 for
        bad input (a `CLIError` or a `ValueError` of the Python API, printed as one line
        on stderr), 130 after Ctrl-C.
    """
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
