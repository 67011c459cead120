"""`tether-jax reliability SPEC`: the probability of slack or of a tension below the floor,
by FORM and importance sampling (`tether_jax.reliability`), and
`tether-jax reliability-report` (docs/reliability.md from the analyses' result.json).

Bad input (a spec with a grid dispersion, settings out of range, an unreadable gains
file) is one line on stderr and exit code 2, before any compute.  Ctrl-C keeps the
committed sampling chunks; the same command resumes (a finished FORM is reused).
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..reliability import (
    RESULT_FORMAT,
    FormSettings,
    ReliabilitySettings,
    SubsetSettings,
    analyze,
)
from ..reports.reliability_doc import unconverged_note, write_report
from ..tuning import GradConfig, Objective
from ._args import (
    add_cpu_devices,
    check_result_files,
    default_cpu_devices,
    finite_float,
    nonneg_int,
    positive_float,
    positive_int,
    read_values,
    set_cpu_devices,
)
from ._sweep import spec_chunk

# FORM's tolerance on the margin [N]: 2.5 % of the 0.2 N floor, and a twentieth of how much
# the exact margin varies between neighbouring inputs near the limit state (about +-0.1 N,
# docs/reliability.md); a tighter one only makes the iteration creep (1e-3 N stalled
# three of four starts of the 0.77 N-floor analysis in 16 iterations at |g| ~ 2e-3 N)
FORM_TOL_N = 5e-3


def summary_lines(r: dict, label: str, path) -> list[str]:
    """The lines `tether-jax reliability` prints of one analysis's result: each design
    point (beta, the exact-margin root on its ray, P_FORM), or, for a start that did not
    converge, its end point with why it stopped and no P_FORM (its |u| is not a
    reliability index); then each estimate with its 95 % interval.

    Args:
        r: `analyze`'s result dict.
        label: the analysis's name.
        path: where the result was written.

    Returns:
        The lines, without newlines.
    """
    lines = [f"reliability {label}: results in {path}"]
    for d in r["form"]["design_points"]:
        be = d["beta_exact"]
        root = f"exact-margin root on its ray: {'none' if be is None else f'{be:.3f}'}"
        if not d["converged"]:  # an end point, not a design point: no P_FORM
            lines.append(
                f"  FORM end point (starts {d['starts']}; {unconverged_note(d)}): "
                f"|u| = {d['beta']:.3f} ({root})"
            )
            continue
        state = (
            "on the exact limit state"
            if d.get("on_exact", True)
            else f"on the smooth limit state, exact margin there {d['g_exact_N']:+.3f} N"
        )
        lines.append(
            f"  design point (starts {d['starts']}, {state}): beta "
            f"{d['beta']:.3f} ({root}), P_FORM {d['p_form']:.3g}"
        )
    if any(d.get("stop") == "line search" for d in r["form"]["design_points"]):
        loose = r.get("settings", {}).get("grad_rtol", 0.0) > 1e-7
        lines.append(
            "  (a failed line search: the margin's values did not follow its gradient "
            "along the step; "
            + (
                "on a long retrieval the gradient solve's own error can do that: try "
                "--rtol 1e-7 --atol 1e-9"
                if loose
                else "at this tight gradient solve the margin itself bends away from its "
                "linearization: subset simulation, which needs no gradient, answers there"
            )
            + "; see docs/reliability.md)"
        )
    for k in ("importance", "monte_carlo"):
        if k in r and "skipped" in r[k]:
            lines.append(f"  {k.replace('_', ' ')}: skipped: {r[k]['skipped']}")
        elif k in r:
            e = r[k]["estimate"]
            lines.append(
                f"  {k.replace('_', ' ')}: P = {e['p']:.3g} [{e['low']:.3g}, {e['high']:.3g}] "
                f"({e['failures']} failures in {e['samples']} samples)"
            )
    if "subset" in r:
        e = r["subset"]
        what = "upper estimate, no failure reached: P <=" if e["bound"] else "P ="
        lines.append(
            f"  subset simulation: {what} {e['p']:.3g} [{e['low']:.3g}, {e['high']:.3g}] "
            f"({len(e['levels'])} levels, {e['evaluations']} retrievals)"
        )
    return lines


def cmd_reliability(args) -> int:
    """Run (or resume) one analysis and print its probabilities.

    Args:
        args: the parsed arguments.

    Returns:
        0.
    """
    values = read_values(args.values, "--values") if args.values else None
    chunk = args.chunk if args.chunk is not None else spec_chunk(args.spec)
    if args.cpu_devices is not None:
        set_cpu_devices(args.cpu_devices)
    else:  # as `sweep`: one device per usable core, at most one per 4 rows of a chunk
        set_cpu_devices(default_cpu_devices(chunk), default=True)
    settings = ReliabilitySettings(
        starts=args.starts,
        start_radius=args.radius,
        seed=args.seed,
        form=FormSettings(max_iterations=args.iterations, tol_g=args.form_tol),
        samples=args.samples,
        monte_carlo=args.monte_carlo,
        chunk=args.chunk,
        subset=None
        if not args.subset
        else SubsetSettings(
            samples=args.subset,
            p0=args.subset_p0,
            max_levels=args.subset_levels,
            seed=args.seed,
        ),
        objective=Objective(tension_floor=args.tension_floor),
        config=GradConfig(rtol=args.rtol, atol=args.atol, slack_event=False),
    )
    label = args.label or Path(args.spec).stem
    out = Path(args.out) if args.out else Path("out") / "reliability" / label
    r = analyze(
        args.spec, out, values=values, settings=settings, label=label, progress=args.progress
    )
    print("\n".join(summary_lines(r, label, out / "result.json")), file=sys.stdout)
    return 0


def cmd_reliability_report(args) -> int:
    """Write docs/reliability.md (or --out) from analyses' result.json files.

    Args:
        args: the parsed arguments.

    Returns:
        0.
    """
    results = check_result_files(args.results, RESULT_FORMAT, "reliability result")
    path = write_report(results, Path(args.out), Path(args.figures))
    print(f"wrote {path}")
    return 0


def add_commands(subparsers) -> None:
    """Register `reliability` and `reliability-report`.

    Args:
        subparsers: the `add_subparsers()` object of the main parser.
    """
    p = subparsers.add_parser(
        "reliability",
        help="P(slack or tension below the floor) by FORM, importance sampling and subset "
        "simulation",
    )
    p.add_argument("spec", help="sweep spec (TOML) whose random dispersions are the inputs")
    p.add_argument(
        "--values",
        default=None,
        help="JSON {field: value} set on the spec (e.g. a tune output's 'tuned')",
    )
    p.add_argument("--label", default=None, help="name of the analysis (default: the spec's)")
    p.add_argument("--out", default=None, help="folder (default out/reliability/LABEL)")
    p.add_argument("--starts", type=positive_int, default=4, help="FORM starts")
    p.add_argument("--radius", type=positive_float, default=2.0, help="|u| of random starts")
    p.add_argument("--seed", type=nonneg_int, default=0, help="seed of the start directions")
    p.add_argument(
        "--iterations",
        type=positive_int,
        default=12,
        help="FORM iterations: smooth-margin gradients per start, at most",
    )
    p.add_argument(
        "--form-tol",
        type=positive_float,
        default=FORM_TOL_N,
        help=f"FORM converges where |g| <= this [N] (default {FORM_TOL_N})",
    )
    p.add_argument("--samples", type=nonneg_int, default=1000, help="importance samples")
    p.add_argument(
        "--monte-carlo",
        type=nonneg_int,
        default=0,
        dest="monte_carlo",
        help="plain Monte Carlo samples for comparison",
    )
    p.add_argument(
        "--subset",
        type=nonneg_int,
        default=0,
        help="subset simulation with this many samples per level (0: not run)",
    )
    p.add_argument(
        "--subset-p0",
        type=positive_float,
        default=0.1,
        dest="subset_p0",
        help="conditional probability of each subset level (<= 0.5)",
    )
    p.add_argument(
        "--subset-levels",
        type=positive_int,
        default=10,
        dest="subset_levels",
        help="subset levels at most (then an upper bound)",
    )
    p.add_argument("--chunk", type=positive_int, default=None, help="samples per batch")
    p.add_argument(
        "--tension-floor",
        type=finite_float,
        default=0.2,
        dest="tension_floor",
        help="tension floor [N]",
    )
    p.add_argument("--rtol", type=positive_float, default=1e-5, help="gradient solve rtol")
    p.add_argument("--atol", type=positive_float, default=1e-7, help="gradient solve atol")
    add_cpu_devices(p, "default: one per usable core, as sweep")
    p.add_argument("--no-progress", action="store_false", dest="progress")
    p.set_defaults(func=cmd_reliability)

    r = subparsers.add_parser("reliability-report", help="write docs/reliability.md")
    r.add_argument("results", nargs="*", help="result.json files (none: re-render the page)")
    r.add_argument("--out", default="docs/reliability.md")
    r.add_argument("--figures", default="docs/figures/reliability")
    r.set_defaults(func=cmd_reliability_report)
