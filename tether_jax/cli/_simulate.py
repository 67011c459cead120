"""`tether-jax simulate | modes | reproduce`: one preset, the natural frequencies, the paper."""

from __future__ import annotations

import json

from ..model import SCENARIOS, linear, paper_params
from ..reports import format_summary, reproduce, run_preset
from ..solve import SOLVERS, SolverConfig
from ._args import CLIError, finite_float, positive_float, positive_int

LONGITUDINAL = ("full", "quasi_static")


def solver_config(args) -> SolverConfig:
    """The `SolverConfig` of the solver options.

    Args:
        args: the parsed arguments (`--solver`, `--rtol`, `--atol`, `--max-steps`, and
            the progress flag); options not given keep `SolverConfig`'s defaults.

    Returns:
        The `SolverConfig`.
    """
    kw = dict(solver=args.solver, progress=args.progress)
    for name in ("rtol", "atol", "max_steps"):
        v = getattr(args, name)
        if v is not None:
            kw[name] = v
    return SolverConfig(**kw)


def cmd_simulate(args) -> int:
    """`tether-jax simulate`: run one preset (`run_preset`) and print its summary.

    Args:
        args: the parsed arguments.

    Returns:
        0.

    Raises:
        CLIError: an unknown scenario.
    """
    if args.scenario not in SCENARIOS:
        raise CLIError(
            f"unknown scenario {args.scenario!r}; known scenarios: {', '.join(sorted(SCENARIOS))}"
        )

    def show(summary):  # printed before the files are written
        if args.json:
            print(json.dumps(summary), flush=True)
        else:
            print(f"{args.scenario}:")
            print(format_summary(summary), flush=True)

    _, out = run_preset(
        args.scenario,
        solver_config(args),
        args.out,
        printed_equations=args.printed_equations,
        longitudinal=args.longitudinal,
        on_summary=show,
    )
    if not args.json:
        print(f"  wrote {out}/")
    return 0


def cmd_modes(args) -> int:
    """`tether-jax modes`: the natural frequencies and equilibrium tensions at one length.

    Args:
        args: the parsed arguments (`--length` [m], `--json`).

    Returns:
        0.

    Raises:
        CLIError: the length is outside (0, L_initial].
    """
    p = paper_params()
    if not (0 < args.length <= p.L_initial):
        raise CLIError(f"--length must lie in (0, {p.L_initial:g}] m, got {args.length:g}")
    freqs = linear.natural_frequencies(p, args.length)
    eq = linear.equilibrium(p, args.length)
    out = {
        "length_m": args.length,
        "frequencies": {k: float(v) for k, v in freqs.items()},
        "tension_N": {
            "shuttle": float(eq["tension_shuttle"]),
            "subsatellite": float(eq["tension_subsatellite"]),
        },
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"natural frequencies at L = {args.length:g} m (units of the orbital rate):")
        for k, v in out["frequencies"].items():
            print(f"  {k:<15} {v:12.4f}")
        t = out["tension_N"]
        print(
            f"equilibrium tension: shuttle {t['shuttle']:.4f} N, "
            f"subsatellite {t['subsatellite']:.4f} N"
        )
    return 0


def cmd_reproduce(args) -> int:
    """`tether-jax reproduce`: run every paper scenario and write the report (`reproduce`).

    Args:
        args: the parsed arguments.

    Returns:
        0.
    """
    reproduce(
        solver_config(args),
        out=args.out,
        report=args.report,
        readme=args.readme,
        printed_equations=args.printed_equations,
    )
    return 0


def add_commands(sub) -> None:
    """Register `simulate`, `modes` and `reproduce`.

    Args:
        sub: the `add_subparsers()` object of the main parser.
    """

    def solver_opts(sp):
        sp.add_argument("--solver", choices=tuple(SOLVERS), default="dopri8")
        sp.add_argument("--rtol", type=positive_float, default=None)
        sp.add_argument("--atol", type=positive_float, default=None)
        sp.add_argument("--max-steps", type=positive_int, default=None, dest="max_steps")
        sp.add_argument(
            "--printed-equations",
            action="store_true",
            help="use the paper's printed coefficients instead of the errata",
        )
        sp.add_argument(
            "--no-progress", action="store_false", dest="progress", help="hide the progress bar"
        )
        sp.add_argument("--out", default="out", help="output folder (default: out/)")

    s = sub.add_parser("simulate", help="simulate one scenario (fig2, ...)")
    s.add_argument("scenario")
    s.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    s.add_argument(
        "--longitudinal",
        choices=LONGITUDINAL,
        default="full",
        help="longitudinal model: 'full' resolves the stiff C2 mode, "
        "'quasi_static' slaves it (faster; docs/model.md)",
    )
    solver_opts(s)
    s.set_defaults(func=cmd_simulate)

    m = sub.add_parser("modes", help="natural frequencies of the fixed-length model")
    m.add_argument("--length", type=finite_float, required=True, help="tether length [m]")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=cmd_modes)

    r = sub.add_parser("reproduce", help="run every paper scenario and write the report")
    r.add_argument("--report", default="docs/reproduction.md", help="report path")
    r.add_argument(
        "--readme",
        default="README.md",
        help="README whose generated table block to refresh (if present)",
    )
    solver_opts(r)
    r.set_defaults(func=cmd_reproduce, out="docs/figures")
