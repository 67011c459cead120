"""Command-line interface: `tether-jax simulate | modes | reproduce | sweep | report`.

Bad input (unknown scenario, lengths outside (0, L_initial], malformed numbers) ends
with a one-line error on stderr and exit code 2; never a traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

LONGITUDINAL = ("full", "quasi_static")


class CLIError(Exception):
    """A user error: printed as one line, exit code 2."""


def _finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return v


def _positive_float(text: str) -> float:
    v = _finite_float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump
        raise CLIError(message)


def _solver_config(args):
    from .simulation import SolverConfig

    kw = dict(solver=args.solver, progress=args.progress)
    for name in ("rtol", "atol", "max_steps"):
        v = getattr(args, name)
        if v is not None:
            kw[name] = v
    return SolverConfig(**kw)


def _run_scenario(name: str, args):
    from . import plots, store
    from .options import ModelOptions
    from .params import paper_params
    from .scenarios import get_scenario
    from .simulation import simulate, summary_to_json

    scenario = get_scenario(name)
    longitudinal = getattr(args, "longitudinal", "full")
    if args.printed_equations or longitudinal != "full":  # keep the scenario's slack criterion
        options = dataclasses.replace(scenario.options, longitudinal=longitudinal)
        if args.printed_equations:
            options = ModelOptions.printed(
                slack_criterion=scenario.options.slack_criterion, longitudinal=longitudinal
            )
        scenario = get_scenario(name, options=options)
    result = simulate(paper_params(), scenario, config=_solver_config(args))
    summary = summary_to_json(result)
    summary["scenario"] = name
    out = Path(args.out) / name
    store.write_json(summary, out / "summary.json")
    store.write_history_csv(result.history, out / "history.csv")
    plots.save_retrieval_figure(result.history, out / f"{name}.png", title=name, summary=summary)
    return summary, out


def _format_summary(s: dict) -> str:
    imp = s["impulse_Ns"]
    rows = [
        ("status", s["status"]),
        ("retrieval time", f"{s['retrieval_time_s']:.0f} s = {s['retrieval_time_s'] / 3600:.3f} h"),
        ("orbits", f"{s['orbits']:.3f}"),
        (
            "impulse alpha / gamma / c",
            f"{imp['alpha']:.0f} / {imp['gamma']:.0f} / {imp['c']:.0f} N s",
        ),
        ("impulse total", f"{imp['total']:.0f} N s"),
        ("min tension", f"{s['min_tension_N']:.3f} N at L = {s['min_tension_length_m']:.0f} m"),
        ("min tension below 3 km", _fmt_opt(s["min_tension_below_3km_N"], "N", ".3f")),
        ("slack length", _fmt_opt(s["slack_length_m"], "m", ".0f")),
        ("max |alpha - pi|", f"{s['max_abs_alpha_minus_pi_deg']:.2f} deg"),
        ("max |gamma|", f"{s['max_abs_gamma_deg']:.2f} deg"),
        ("solver steps", f"{s['steps']}"),
    ]
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"  {k:<{w}}  {v}" for k, v in rows)


def _fmt_opt(v, unit, fmt):
    return "none" if v is None else f"{v:{fmt}} {unit}"


def _num(v, fmt):
    return "n/a" if v is None else f"{v:{fmt}}"


def cmd_simulate(args) -> int:
    from .scenarios import SCENARIOS

    if args.scenario not in SCENARIOS:
        raise CLIError(
            f"unknown scenario {args.scenario!r}; known scenarios: {', '.join(sorted(SCENARIOS))}"
        )
    summary, out = _run_scenario(args.scenario, args)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{args.scenario}:")
        print(_format_summary(summary))
        print(f"  wrote {out}/")
    return 0


def cmd_modes(args) -> int:
    from . import linear
    from .params import paper_params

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
    from . import report

    return report.reproduce(args)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="tether-jax", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    from .simulation import SOLVERS

    def solver_opts(sp):
        sp.add_argument("--solver", choices=tuple(SOLVERS), default="dopri8")
        sp.add_argument("--rtol", type=_positive_float, default=None)
        sp.add_argument("--atol", type=_positive_float, default=None)
        sp.add_argument("--max-steps", type=_positive_int, default=None, dest="max_steps")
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
    m.add_argument("--length", type=_finite_float, required=True, help="tether length [m]")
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

    from . import sweep_cli, tune_cli

    sweep_cli.add_commands(sub)
    tune_cli.add_commands(sub)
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


if __name__ == "__main__":
    sys.exit(main())
