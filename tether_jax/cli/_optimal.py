"""Command-line verbs of the optimal-thrust bound: `tether-jax optimal SCENARIO` (one study:
the paper's feedback as reference, several starts, the grid halved and doubled) and
`tether-jax optimal-report` (which regenerates docs/optimal.md from the studies).

Bad input raises `ValueError` before any compute, printed by the main entry point as one
line with exit code 2.  Ctrl-C keeps each run's checkpoint of its last finished
iteration; the same command with --resume continues.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from .. import optimal
from ..model import SCENARIOS
from ..reports.optimal_doc import study_label, write_report
from ._args import (
    CLIError,
    check_result_files,
    nonneg_int,
    positive_float,
    positive_int,
    read_values,
)


def _ints(text: str) -> tuple[int, ...]:
    try:
        out = tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None
    if any(v < 2 for v in out):
        raise argparse.ArgumentTypeError(f"every grid needs at least 2 knots, got {text!r}")
    return out


def _starts(text: str) -> tuple[str, ...]:
    out = tuple(t.strip() for t in text.split(",") if t.strip())
    bad = [s for s in out if s not in optimal.STARTS]
    if bad or not out:
        raise argparse.ArgumentTypeError(f"takes some of {','.join(optimal.STARTS)}, got {text!r}")
    return out


def cmd_optimal(args) -> int:
    """Run one study and print its table; write out/study.json (and the checkpoints).

    Args:
        args: the parsed arguments.

    Returns:
        0.
    """
    if args.scenario not in SCENARIOS:
        raise CLIError(f"unknown scenario {args.scenario!r} (one of {', '.join(SCENARIOS)})")
    settings = optimal.StudySettings(
        scenario=args.scenario,
        L_final_m=args.length_final,
        longitudinal=args.longitudinal,
        n_knots=args.knots,
        grid=args.grid,
        starts=args.starts,
        grids=args.grids,
        seed=args.seed,
        optimal=optimal.OptimalSettings(
            outer=args.outer,
            inner=args.inner,
            learning_rate=args.learning_rate,
            penalty=args.penalty,
        ),
    )
    compare = {}
    if args.tuned:
        compare["tuned"] = read_values(args.tuned, "--tuned")
    settings = dataclasses.replace(settings, compare=compare)
    out = Path(args.out) if args.out else None
    if out is None:
        suffix = "" if args.length_final is None else f"-{args.length_final:.0f}m"
        suffix += "" if args.grid == "s" else f"-{args.grid}"
        out = Path("out") / "optimal" / f"{args.scenario}{suffix}"
    study = optimal.run_study(settings, out=out, resume=args.resume, progress=args.progress)
    ref = study["reference"]["summary"]["impulse_total_Ns"]
    print(f"{study_label(study)}: the paper's feedback {ref:.1f} N s")
    for r in study["runs"]:
        met = (
            "meets every requirement"
            if r["met"]["all"]
            else "misses: " + ", ".join(k for k, v in r["met"].items() if k != "all" and not v)
        )
        print(
            f"  {r['label']:>12}: {r['summary']['impulse_total_Ns']:.1f} N s "
            f"({r['impulse_ratio_to_reference']:.3f} of the feedback), {met}"
        )
    print(f"best: {study['best']}; written {out / 'study.json'}")
    return 0


def cmd_optimal_report(args) -> int:
    """Regenerate the optimal-thrust page from study.json files (none: re-render).

    Args:
        args: the parsed arguments.

    Returns:
        0.
    """
    studies = check_result_files(args.studies, optimal.STUDY_FORMAT, "optimal-thrust study")
    path = write_report(
        studies,
        Path(args.out),
        Path(args.figures),
        Path(args.benchmark) if args.benchmark else None,
    )
    print(f"wrote {path}", file=sys.stderr)
    return 0


def add_commands(subparsers) -> None:
    """Register `optimal` and `optimal-report`.

    Args:
        subparsers: the `add_subparsers()` object of the main parser.
    """
    p = subparsers.add_parser(
        "optimal", help="the least-impulse open-loop thrust history (a bound for feedback laws)"
    )
    p.add_argument("scenario", help=f"scenario ({', '.join(SCENARIOS)})")
    p.add_argument(
        "--length-final",
        type=positive_float,
        default=None,
        dest="length_final",
        help="last length [m] (default: the paper's 250 m)",
    )
    p.add_argument("--longitudinal", choices=("full", "quasi_static"), default="full")
    p.add_argument("--knots", type=positive_int, default=24, help="knots per thruster")
    p.add_argument(
        "--grid",
        choices=optimal.GRIDS,
        default="s",
        help="knots uniform in s = ln(L_i/L) or in the paper run's time",
    )
    p.add_argument(
        "--starts", type=_starts, default=optimal.STARTS, help="comma-separated: paper,zero,random"
    )
    p.add_argument(
        "--grids",
        type=_ints,
        default=(12, 48),
        help="further knot counts from the paper's start (comma-separated; '' for none)",
    )
    p.add_argument("--outer", type=positive_int, default=6, help="augmented-Lagrangian rounds")
    p.add_argument("--inner", type=positive_int, default=10, help="Adam steps per round")
    p.add_argument("--learning-rate", type=positive_float, default=0.002, dest="learning_rate")
    p.add_argument("--penalty", type=positive_float, default=100.0, help="first penalty rho")
    p.add_argument("--seed", type=nonneg_int, default=0, help="seed of the random start")
    p.add_argument(
        "--tuned",
        default=None,
        help="JSON {field: value} (or a tune-report summary.json's 'tuned'): rated beside",
    )
    p.add_argument("--out", default=None, help="folder (default out/optimal/SCENARIO[-L m])")
    p.add_argument("--resume", action="store_true", help="continue each run's checkpoint")
    p.add_argument("--no-progress", action="store_false", dest="progress")
    p.set_defaults(func=cmd_optimal)

    r = subparsers.add_parser("optimal-report", help="write docs/optimal.md")
    r.add_argument("studies", nargs="*", help="study.json files (none: re-render the page)")
    r.add_argument("--out", default="docs/optimal.md")
    r.add_argument("--figures", default="docs/figures/optimal")
    r.add_argument(
        "--benchmark",
        default="benchmarks/results/optimal.json",
        help="the cost benchmark's results, rendered if the file exists ('' for none)",
    )
    r.set_defaults(func=cmd_optimal_report)
