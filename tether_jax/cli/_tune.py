"""Command-line verbs of gradient-based tuning: `tether-jax tune SPEC` and
`tether-jax tune-report` (which regenerates docs/tuning.md).

`add_commands(subparsers)` registers both on the `add_subparsers()` object of the main
parser.  Bad input (weights, settings, gains outside the stability region, an empty
batch) raises `ValueError` before any compute, printed by the main entry point as one
line with exit code 2.  Ctrl-C keeps the checkpoint of the last finished iteration, and
the same command with --resume continues it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .. import tuning
from ..io import write_json
from ..reports.tuning_doc import SPECS, TuningReportSettings, run_scenario, write_report
from ..solve import SOLVERS
from ..tuning import ADJOINTS, GradConfig, LossWeights, Objective
from ._args import (
    add_cpu_devices,
    finite_float,
    nonneg_int,
    optional_positive,
    positive_float,
    positive_int,
    set_cpu_devices,
)


def _f(v, fmt=".5g"):
    return "n/a" if v is None else f"{v:{fmt}}"


def objective_from(args) -> Objective:
    """The `tuning.Objective` of the weight and floor options.

    Args:
        args: the parsed arguments (`--w-*` weights, `--tension-floor`).

    Returns:
        The `Objective`.

    Raises:
        ValueError: invalid weights or floor (`Objective`'s checks).
    """
    w = LossWeights(
        impulse=args.w_impulse,
        tension=args.w_tension,
        rotation=args.w_rotation,
        vibration=args.w_vibration,
        time=args.w_time,
        incomplete=args.w_incomplete,
    )
    return Objective(weights=w, tension_floor=args.tension_floor)


def grad_config_from(args) -> GradConfig:
    """The `tuning.GradConfig` of the solver and smoothing options.

    The slack event is on unless the adjoint is "backsolve".

    Args:
        args: the parsed arguments.

    Returns:
        The `GradConfig`.

    Raises:
        ValueError: invalid settings (`GradConfig`'s checks).
    """
    return GradConfig(
        solver=args.solver,
        rtol=args.rtol,
        atol=args.atol,
        max_steps=args.max_steps,
        adjoint=args.adjoint,
        checkpoints=args.checkpoints,
        slack_event=args.adjoint != "backsolve",
        clip_sharpness=args.sharpness,
        gate_width=args.gate_width,
    )


def _fields(text):
    if text is None:
        return None
    return [f.strip() for f in text.split(",") if f.strip()]


def cmd_tune(args) -> int:
    """`tether-jax tune`: tune the gains of a spec, write tuned.json, print the result.

    Args:
        args: the parsed arguments.

    Returns:
        0.

    Raises:
        ValueError: bad input, before any compute (see the module docstring).
        KeyboardInterrupt: after Ctrl-C (the checkpoint keeps the last finished
            iteration; one line on stderr).
    """
    set_cpu_devices(args.cpu_devices)  # 1 device unless asked (not measured for tune)
    spec = tuning.as_spec(args.spec)
    objective, config = objective_from(args), grad_config_from(args)
    work = Path(args.out) if args.out else Path("out") / "tuning" / Path(args.spec).stem
    ckpt = Path(args.checkpoint) if args.checkpoint else work / "checkpoint.json"
    resume = args.resume and ckpt.exists()
    if args.resume and not ckpt.exists():
        print(f"tether-jax: no checkpoint at {ckpt}; starting afresh", file=sys.stderr)
    t0 = time.perf_counter()
    try:
        r = tuning.tune(
            spec,
            fields=_fields(args.fields),
            schedule=args.schedule,
            train=args.train,
            iterations=args.iterations,
            learning_rate=args.learning_rate,
            optimizer=args.optimizer,
            warmup=args.warmup,
            cvar=args.cvar,
            objective=objective,
            config=config,
            checkpoint=ckpt,
            resume=resume,
            progress=args.progress,
        )
    except KeyboardInterrupt:
        print(
            f"tether-jax: tuning interrupted; {ckpt} holds the last finished iteration "
            f"and the same command with --resume continues it",
            file=sys.stderr,
        )
        raise
    out = {
        "scenario": r.scenario,
        "checkpoint": str(ckpt),
        "best_iteration": r.best_iteration,
        "loss_initial": r.history[0]["loss"],
        "loss_best": r.history[r.best_iteration]["loss"]
        if r.best_iteration < len(r.history)
        else None,
        "initial": r.initial,
        "tuned": r.best,
        "final": r.final,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    if args.holdout:
        idx = tuning.holdout_indices(args.holdout)
        out["holdout"] = {
            "paper": tuning.summarize(tuning.evaluate(spec, None, idx), args.tension_floor),
            "tuned": tuning.summarize(tuning.evaluate(spec, r.best, idx), args.tension_floor),
        }
    path = work / "tuned.json"
    write_json(out, path)
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"tune {r.scenario}: best iteration {r.best_iteration}, loss "
            f"{out['loss_initial']:.5g} -> {out['loss_best']:.5g}; wrote {path}"
        )
        for k, v in r.best.items():
            if v != r.initial[k]:
                print(f"  {k:<28} {r.initial[k]:>12.6g} -> {v:.6g}")
        if "holdout" in out:
            for name in ("paper", "tuned"):
                h = out["holdout"][name]
                print(
                    f"  held-out {name}: {h['cases']} cases, mean impulse "
                    f"{_f(h['impulse_total_Ns_mean'])} N s, min tension "
                    f"{_f(h['min_tension_N_min'])} N, slack {h['slack']}"
                )
    return 0


def cmd_tune_report(args) -> int:
    """`tether-jax tune-report`: tune and evaluate each scenario, regenerate docs/tuning.md.

    Args:
        args: the parsed arguments.

    Returns:
        0.

    Raises:
        ValueError: an unknown scenario, or bad settings.
    """
    set_cpu_devices(args.cpu_devices)  # 1 device unless asked (not measured for tune)
    for s in args.scenarios:
        if s not in SPECS:
            raise ValueError(f"unknown scenario {s!r} for tune-report; known: {', '.join(SPECS)}")
    settings = TuningReportSettings(
        specs={**SPECS, **dict(args.spec_overrides or {})},
        train=args.train,
        iterations=args.iterations,
        learning_rate=args.learning_rate,
        cvar=args.cvar,
        holdout=args.holdout,
        rtol=args.rtol,
        atol=args.atol,
        L_final=args.L_final,
        chunk=args.chunk,
        work=args.work,
        figures=args.figures,
        progress=args.progress,
    )
    for s in args.scenarios:
        run_scenario(settings, s, objective_from(args), grad_config_from(args))
    path = write_report(Path(args.report), Path(args.figures))
    print(f"wrote {path}")
    return 0


def _scenario_spec(text: str) -> tuple[str, str]:
    scenario, sep, path = text.partition("=")
    if not sep or scenario not in SPECS or not path:
        raise argparse.ArgumentTypeError(
            f"expected SCENARIO=PATH with SCENARIO one of {', '.join(SPECS)}, got {text!r}"
        )
    if not Path(path).is_file():
        raise argparse.ArgumentTypeError(f"no such sweep spec: {path}")
    return scenario, path


def add_commands(subparsers) -> None:
    """Register `tune` and `tune-report`.

    Args:
        subparsers: the `add_subparsers()` object of the main parser.
    """

    def common(p):
        p.add_argument(
            "--train",
            type=positive_int,
            default=8,
            help="training cases (sample indices 0..N-1 of the spec)",
        )
        p.add_argument("--iterations", type=nonneg_int, default=30)
        p.add_argument(
            "--lr",
            type=positive_float,
            default=0.05,
            dest="learning_rate",
            help="peak learning rate in normalized units (0.05 = 5 %% per step)",
        )
        p.add_argument(
            "--cvar",
            type=positive_float,
            default=None,
            help="risk-aware: mean loss of the worst fraction BETA in (0, 1]",
        )
        p.add_argument("--solver", choices=tuple(SOLVERS), default="dopri8")
        p.add_argument("--rtol", type=positive_float, default=1e-6)
        p.add_argument("--atol", type=positive_float, default=1e-8)
        p.add_argument("--max-steps", type=positive_int, default=100_000, dest="max_steps")
        p.add_argument("--adjoint", choices=ADJOINTS, default="checkpoint")
        p.add_argument(
            "--checkpoints",
            type=positive_int,
            default=None,
            help="checkpoints of the 'checkpoint' adjoint (default: diffrax's)",
        )
        p.add_argument(
            "--sharpness",
            type=optional_positive,
            default=20.0,
            help="smooth-clip sharpness (or 'none': the hard clip)",
        )
        p.add_argument(
            "--gate-width",
            type=optional_positive,
            default=None,
            dest="gate_width",
            help="smooth switch-on width at L_on [m] "
            "(default none: the paper's step; needed to tune L_on / L1)",
        )
        p.add_argument(
            "--tension-floor",
            type=finite_float,
            default=0.2,
            dest="tension_floor",
            help="tension floor [N]",
        )
        for name, default, unit in (
            ("impulse", 1e-4, "1/(N s)"),
            ("tension", 10.0, "1/N"),
            ("rotation", 10.0, "1/rad^2"),
            ("vibration", 1e6, "-"),
            ("time", 1e-5, "1/s"),
            ("incomplete", 10.0, "-"),
        ):
            p.add_argument(
                f"--w-{name}",
                type=finite_float,
                default=default,
                dest=f"w_{name}",
                help=f"weight of the {name} term [{unit}]",
            )
        add_cpu_devices(p, "used by the held-out Monte Carlo")
        p.add_argument(
            "--no-progress",
            action="store_false",
            dest="progress",
            help="hide the per-iteration lines",
        )

    t = subparsers.add_parser("tune", help="tune the gains of a sweep spec's scenario")
    t.add_argument("spec", help="sweep spec (TOML), e.g. examples/sweeps/fig4-dispersions.toml")
    common(t)
    t.add_argument(
        "--fields",
        default=None,
        help="comma-separated field paths to tune (default: all gain terms)",
    )
    t.add_argument(
        "--schedule",
        action="store_true",
        help="also tune the schedule parameters (c~, L1, L2, Eq. 17 gains)",
    )
    t.add_argument("--optimizer", choices=("adam", "sgd"), default="adam")
    t.add_argument("--warmup", type=nonneg_int, default=3)
    t.add_argument(
        "--checkpoint", default=None, help="checkpoint JSON (default: OUT/checkpoint.json)"
    )
    t.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    t.add_argument(
        "--holdout",
        type=nonneg_int,
        default=0,
        help="then evaluate paper vs tuned on N held-out cases",
    )
    t.add_argument("--out", default=None, help="folder (default: out/tuning/<spec name>/)")
    t.add_argument("--json", action="store_true", help="print the outcome as one JSON object")
    t.set_defaults(func=cmd_tune, progress=True)

    r = subparsers.add_parser(
        "tune-report", help="tune Fig. 4 / Fig. 2 and regenerate docs/tuning.md"
    )
    common(r)
    r.add_argument(
        "--scenarios",
        nargs="+",
        default=["fig4", "fig2"],
        help="which of fig4, fig2 to (re)compute (others are read back)",
    )
    r.add_argument(
        "--spec",
        type=_scenario_spec,
        action="append",
        default=[],
        dest="spec_overrides",
        metavar="SCENARIO=PATH",
        help="sweep spec of a scenario instead of the shipped one, e.g. "
        "fig2=examples/sweeps/fig2-dispersions-qs.toml (repeatable)",
    )
    r.add_argument(
        "--holdout",
        type=positive_int,
        default=1000,
        help="held-out Monte Carlo cases (sample indices >= 1,000,000)",
    )
    r.add_argument("--chunk", type=positive_int, default=16, help="held-out batch size")
    r.add_argument(
        "--L-final",
        type=positive_float,
        default=None,
        dest="L_final",
        help="shorter retrievals for a quick look [m] (the report says so)",
    )
    r.add_argument("--work", default="out/tuning-report", help="checkpoints folder")
    r.add_argument(
        "--figures", default="docs/figures/tuning", help="plots and summary.json per scenario"
    )
    r.add_argument("--report", default="docs/tuning.md", help="report path")
    r.set_defaults(func=cmd_tune_report, progress=True)
    r.set_defaults(json=False)
