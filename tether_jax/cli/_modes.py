"""`tether-jax mode-study SCENARIO...` (the paper's retrievals with the assumed-modes tether at
several mode counts, A1-A8 beside them) and `tether-jax mode-study-report` (docs/modes.md from
the studies).  Issue 17.

Bad input (an unknown scenario, a malformed --counts) is one line on stderr and exit code
2, before any compute.  A study keeps every finished case: the same command resumes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..model import SCENARIOS, SLACK_CRITERIA
from ..model import assumed_modes as am
from ..reports.modes_doc import (
    DEFAULT_COUNTS,
    STUDY_FORMAT,
    run_study,
    study_name,
    write_report,
)
from ._args import check_result_files


def _counts(text: str) -> tuple[tuple[int, int], ...]:
    out = []
    for part in (t.strip() for t in text.split(",") if t.strip()):
        try:
            m = am.ModeCounts.parse(part)
        except ValueError as e:
            raise argparse.ArgumentTypeError(
                f"expected NxP pairs like 2x2,3x3 (counts >= 1), got {text!r}: {e}"
            ) from None
        out.append((m.n, m.p))
    if not out:
        raise argparse.ArgumentTypeError(f"expected NxP pairs like 2x2,3x3, got {text!r}")
    return tuple(out)


def _scenario(text: str) -> str:
    if text not in SCENARIOS:
        raise argparse.ArgumentTypeError(
            f"unknown scenario {text!r}; known: {', '.join(SCENARIOS)}"
        )
    return text


def cmd_modes(args) -> int:
    """Run (or resume) one study per scenario.

    Args:
        args: the parsed arguments.

    Returns:
        0.
    """
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for scenario in args.scenarios:
        name = study_name(scenario, args.slack_criterion)
        path = out / f"{name}.json"
        print(f"mode-study {name}: A1-A8 and {len(args.counts)} mode counts -> {path}", flush=True)
        run_study(
            scenario,
            path,
            args.counts,
            slack_criterion=args.slack_criterion,
            progress=args.progress,
        )
    print(f"then: tether-jax mode-study-report {out}/*.json", file=sys.stdout)
    return 0


def cmd_modes_report(args) -> int:
    """Write docs/modes.md (or --out) from studies.

    Args:
        args: the parsed arguments.

    Returns:
        0.
    """
    studies = check_result_files(args.studies, STUDY_FORMAT, "mode study")
    path = write_report(studies, Path(args.out), Path(args.figures))
    print(f"wrote {path}")
    return 0


def add_commands(subparsers) -> None:
    """Register `mode-study` and `mode-study-report`.

    Args:
        subparsers: the `add_subparsers()` object of the main parser.
    """
    p = subparsers.add_parser(
        "mode-study", help="the retrievals with more tether modes (assumed modes) beside A1-A8"
    )
    p.add_argument("scenarios", nargs="+", type=_scenario, help="scenario names (fig2 fig3 fig4)")
    p.add_argument(
        "--counts",
        type=_counts,
        default=DEFAULT_COUNTS,
        help="mode counts n x p, comma-separated (default 2x2,3x3,4x4,6x4)",
    )
    p.add_argument(
        "--slack-criterion",
        choices=SLACK_CRITERIA,
        default=None,
        dest="slack_criterion",
        help="replace the scenario's slack criterion (the study is named SCENARIO-CRITERION)",
    )
    p.add_argument("--out", default="out/modes", help="folder of the studies (SCENARIO.json)")
    p.add_argument("--no-progress", action="store_false", dest="progress")
    p.set_defaults(func=cmd_modes)

    r = subparsers.add_parser("mode-study-report", help="write docs/modes.md")
    r.add_argument("studies", nargs="*", help="study JSON files (none: re-render the page)")
    r.add_argument("--out", default="docs/modes.md")
    r.add_argument("--figures", default="docs/figures/modes")
    r.set_defaults(func=cmd_modes_report)
