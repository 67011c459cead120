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
import dataclasses
import hashlib
import json
import sys
import time
from pathlib import Path

from .cli import _finite_float, _positive_float, _positive_int  # cli imports us lazily

SPECS = {
    "fig4": "examples/sweeps/fig4-dispersions.toml",
    "fig2": "examples/sweeps/fig2-dispersions.toml",
}


def _nonneg_int(text: str) -> int:
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def _optional_positive(text: str) -> float | None:
    return None if text.lower() == "none" else _positive_float(text)


def _set_devices(n):
    if n is None:
        return
    import jax

    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:
        raise ValueError(
            "--cpu-devices must be given before JAX starts; set "
            "XLA_FLAGS=--xla_force_host_platform_device_count=N "
            "instead"
        ) from None


def objective_from(args):
    from .tuning import LossWeights, Objective

    w = LossWeights(
        impulse=args.w_impulse,
        tension=args.w_tension,
        rotation=args.w_rotation,
        vibration=args.w_vibration,
        time=args.w_time,
        incomplete=args.w_incomplete,
    )
    return Objective(weights=w, tension_floor=args.tension_floor)


def grad_config_from(args):
    import diffrax

    from .tuning import GradConfig

    solver = {"dopri8": diffrax.Dopri8, "dopri5": diffrax.Dopri5, "tsit5": diffrax.Tsit5}
    return GradConfig(
        solver=solver[args.solver](),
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
    _set_devices(args.cpu_devices)
    from . import tuning

    spec = tuning._load_spec(args.spec)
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
    from .store import write_json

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


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "/")


def _f(v, fmt=".5g"):
    return "n/a" if v is None else f"{v:{fmt}}"


# ---- the report (docs/tuning.md) --------------------------------------------------------


def _spec_path(args, scenario: str) -> str:
    """The sweep spec of a scenario: `--spec SCENARIO=PATH` or the shipped one."""
    return dict(getattr(args, "spec_overrides", None) or {}).get(scenario, SPECS[scenario])


def _report_settings(args, scenario: str) -> dict:
    return {
        "scenario": scenario,
        "spec": _spec_path(args, scenario),
        "train": args.train,
        "iterations": args.iterations,
        "learning_rate": args.learning_rate,
        "holdout": args.holdout,
        "train_rtol": args.rtol,
        "train_atol": args.atol,
        "L_final": args.L_final,
    }


def run_scenario(args, scenario: str) -> dict:
    """Tune one scenario from the paper's gains and evaluate paper vs tuned on the
    held-out cases; writes the figures folder's summary.json and loss_history.png."""
    from . import tuning
    from .store import write_json

    spec = tuning._load_spec(_spec_path(args, scenario))
    if args.L_final is not None:
        spec = dataclasses.replace(spec, set={**spec.set, "params.L_final": args.L_final})
    objective, config = objective_from(args), grad_config_from(args)
    # one checkpoint folder per training setup (the iteration count may grow: resume)
    key = {
        k: v
        for k, v in _report_settings(args, scenario).items()
        if k not in ("iterations", "holdout")
    }
    key.update(objective=tuning.describe(objective), config=tuning.describe(config), cvar=args.cvar)
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:10]
    ckpt = Path(args.work) / f"{scenario}-{digest}" / "checkpoint.json"
    r = tuning.tune(
        spec,
        train=args.train,
        iterations=args.iterations,
        learning_rate=args.learning_rate,
        objective=objective,
        config=config,
        checkpoint=ckpt,
        resume=ckpt.exists(),
        progress=args.progress,
        cvar=args.cvar,
    )
    idx = tuning.holdout_indices(args.holdout)
    t0 = time.perf_counter()
    paper = tuning.evaluate(spec, None, idx, chunk=args.chunk, progress=args.progress)
    tuned = tuning.evaluate(spec, r.best, idx, chunk=args.chunk, progress=args.progress)
    t_eval = time.perf_counter() - t0
    floor = objective.tension_floor
    figdir = Path(args.figures) / scenario
    plot = _plot_history(r.history, figdir / "loss_history.png", scenario)
    summary = {
        "settings": {**_report_settings(args, scenario), "options": dict(spec.options)},
        "objective": tuning.describe(objective),
        "config": tuning.describe(config),
        "best_iteration": r.best_iteration,
        "history": [
            {
                k: e[k]
                for k in (
                    "iteration",
                    "loss",
                    "terms",
                    "impulse_Ns_mean",
                    "grad_norm",
                    "slack_cases",
                    "seconds",
                )
            }
            for e in r.history
        ],
        "initial": r.initial,
        "tuned": r.best,
        "paper": tuning.summarize(paper, floor),
        "tuned_holdout": tuning.summarize(tuned, floor),
        # the sum over the checkpointed run's iterations (compile included), which
        # stays the training cost when a finished checkpoint is only resumed
        "train_seconds": round(sum(e["seconds"] for e in r.history), 1),
        "holdout_seconds": round(t_eval, 1),
        "plot": str(plot),
    }
    write_json(summary, figdir / "summary.json")
    return summary


def _plot_history(history, path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .tuning import TERMS

    it = [e["iteration"] for e in history]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    a.plot(it, [e["loss"] for e in history], "k-o", ms=3, label="batch loss")
    for t in TERMS:
        vals = [e["terms"][t] for e in history]
        if max(vals) > 1e-6 * max(e["loss"] for e in history):
            a.plot(it, vals, "--", label=t)
    a.set_xlabel("iteration")
    a.set_ylabel("loss (weighted terms)")
    a.set_yscale("log")
    a.legend(fontsize=7)
    b.plot(it, [e["impulse_Ns_mean"] for e in history], "b-o", ms=3)
    b.set_xlabel("iteration")
    b.set_ylabel("mean total impulse, training batch [N s]")
    fig.suptitle(f"{title}: tuning history")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def cmd_tune_report(args) -> int:
    _set_devices(args.cpu_devices)
    for s in args.scenarios:
        if s not in SPECS:
            raise ValueError(f"unknown scenario {s!r} for tune-report; known: {', '.join(SPECS)}")
    for s in args.scenarios:
        run_scenario(args, s)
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
    """Register `tune` and `tune-report` on an argparse subparsers object."""

    def common(p):
        from .tuning import ADJOINTS

        p.add_argument(
            "--train",
            type=_positive_int,
            default=8,
            help="training cases (sample indices 0..N-1 of the spec)",
        )
        p.add_argument("--iterations", type=_nonneg_int, default=30)
        p.add_argument(
            "--lr",
            type=_positive_float,
            default=0.05,
            dest="learning_rate",
            help="peak learning rate in normalized units (0.05 = 5 %% per step)",
        )
        p.add_argument(
            "--cvar",
            type=_positive_float,
            default=None,
            help="risk-aware: mean loss of the worst fraction BETA in (0, 1]",
        )
        p.add_argument("--solver", choices=("dopri8", "dopri5", "tsit5"), default="dopri8")
        p.add_argument("--rtol", type=_positive_float, default=1e-6)
        p.add_argument("--atol", type=_positive_float, default=1e-8)
        p.add_argument("--max-steps", type=_positive_int, default=100_000, dest="max_steps")
        p.add_argument("--adjoint", choices=ADJOINTS, default="checkpoint")
        p.add_argument(
            "--checkpoints",
            type=_positive_int,
            default=None,
            help="checkpoints of the 'checkpoint' adjoint (default: diffrax's)",
        )
        p.add_argument(
            "--sharpness",
            type=_optional_positive,
            default=20.0,
            help="smooth-clip sharpness (or 'none': the hard clip)",
        )
        p.add_argument(
            "--gate-width",
            type=_optional_positive,
            default=None,
            dest="gate_width",
            help="smooth switch-on width at L_on [m] "
            "(default none: the paper's step; needed to tune L_on / L1)",
        )
        p.add_argument(
            "--tension-floor",
            type=_finite_float,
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
                type=_finite_float,
                default=default,
                dest=f"w_{name}",
                help=f"weight of the {name} term [{unit}]",
            )
        p.add_argument(
            "--cpu-devices",
            type=_positive_int,
            default=None,
            dest="cpu_devices",
            help="split the CPU into N JAX devices (held-out Monte Carlo)",
        )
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
    t.add_argument("--warmup", type=_nonneg_int, default=3)
    t.add_argument(
        "--checkpoint", default=None, help="checkpoint JSON (default: OUT/checkpoint.json)"
    )
    t.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    t.add_argument(
        "--holdout",
        type=_nonneg_int,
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
        type=_positive_int,
        default=1000,
        help="held-out Monte Carlo cases (sample indices >= 1,000,000)",
    )
    r.add_argument("--chunk", type=_positive_int, default=16, help="held-out batch size")
    r.add_argument(
        "--L-final",
        type=_positive_float,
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


# ---- rendering docs/tuning.md ----------------------------------------------------------

_INTRO = """\
# Gradient-based tuning of the thruster gains

<!-- generated by `tether-jax tune-report` (tether_jax/tune_cli.py): do not edit by hand -->

Code: `tether_jax/tuning.py` (objective, differentiable solve, gradients, stability
region, tuning loop, checkpoints, held-out evaluation), `tether_jax/tune_cli.py`
(`tether-jax tune`, `tether-jax tune-report`), tests in `tests/test_tuning.py`, gradient
benchmark in `benchmarks/gradients.py`.

```
tether-jax tune examples/sweeps/fig4-dispersions.toml --train 8 --iterations 30 --holdout 64
tether-jax tune examples/sweeps/fig4-dispersions.toml --resume        # continue the checkpoint
tether-jax tune-report --scenarios fig4 --holdout 1000     # this page (see the end)
```

```python
import tether_jax.tuning as tu
r = tu.tune("examples/sweeps/fig4-dispersions.toml", train=8, iterations=30,
            objective=tu.Objective(tension_floor=0.2), config=tu.GradConfig(rtol=1e-5),
            checkpoint="out/tune/fig4.json")
cols = tu.evaluate("examples/sweeps/fig4-dispersions.toml", r.best, tu.holdout_indices(1000))
```

## The objective (SI)

Per retrieval, with weights `LossWeights` (defaults in brackets) and scales `Objective`:

{objective_table}

The tension term is tau softplus((T_floor - T_soft)/tau) of the log-sum-exp soft minimum
T_soft = T_floor - tau log(int (e^{z_0} + e^{z_1}) dtheta / W) of both end tensions over
the whole run: zero while the tension stays a few tau above the floor, about
(T_floor - min tension) + tau ln(time below / W) once it dips below. The smooth |T|
undercounts the impulse by at most delta per thruster and second (< 0.1 % here). In the
quasi-static longitudinal model (`ModelOptions(longitudinal="quasi_static")`) the
impulse integrand is the model's own phase average of |T| and the tensions are the lower
envelope of the fast-mode swing. Zero or negative weights where positive ones are
required, non-positive scales, non-finite values: `ValueError` before any compute.

## Gradients

`solve_case` integrates the model in s = ln(L_initial / L) instead of theta (theta is a
state, d/ds = -(1/eta') d/dtheta; eta' < 0 in a retrieval), with the smooth impulse and
the tension integral as extra states. The end L = L_final is then a fixed end point: no
terminal event, an exact terminal sensitivity, and every diffrax adjoint applies. The
slack event is a diffrax `Event` (Newton root find, differentiated through the implicit
function theorem). While differentiating, the saturation is the smooth clip
`ThrustLimit(sharpness=20)`; the switch-on at L_on stays the paper's step unless L_on
is tuned (directly or through L1), which needs the logistic `Control(gate_width=w)`
(`GradConfig.clip_sharpness`, `gate_width`; None keeps the paper's hard clip and step,
which forward-only runs such as `simulate` and the held-out evaluation below always
use). A lesson from the first Fig. 4 run: gains tuned with a 100 m switch-on ramp went
slack in 20 % of the held-out runs with the paper's step at 20 km (the step excites the
longitudinal mode that the tuned, lower K_c no longer damps); training with the step
removes that mismatch.

The acceleration solve of A1-A8 (the mass matrix is assembled by forward-mode
differentiation of the affine residual, then eliminated) is differentiated by the
implicit function theorem (`dynamics.implicit_solution`, used by `system.vector_field`;
`GradConfig.implicit_solve`): one JVP of
the residual at the solution and one solve with the same matrix, instead of
differentiating through the assembly and the elimination. Same numbers to rounding
(tested); the VJP of the vector field becomes ~10x cheaper (measured 4.8 against 42-110
us per evaluation in a batch of 1000), which took the gradient of a Fig. 4 solve from
~20x to ~5x the forward cost in batches.

Adjoints (`GradConfig.adjoint`):

{adjoint_table}

Gradient tests (`tests/test_tuning.py`): the gradient of the batch loss on a short Fig. 4
retrieval (100 -> 15 km with a 2 N thrust limit, so the alpha thruster saturates; the
Eq. 17 phase, the smooth switch-on at L_on = L1, schedule fields L1 and c~ among the
tuned ones) matches central finite differences (h = 1e-4 in x, rtol 1e-9) to a relative
1e-3 along random directions and for the largest components (measured: 1e-4 to 5e-4;
on Fig. 2 100 -> 50 km, 1e-5); the gradient through a slack event (Fig. 2 at
c~ = -2, which cannot stay taut) matches to 1e-3; vmap(grad) equals grad(vmap) to
1e-10; loss and gradient over the whole Fig. 4 retrieval (~11k steps) are finite.

"""

_TUNING = """\
## Tuning

`tune(spec, ...)` / `tether-jax tune SPEC`: Adam (`optax`; or SGD) on normalized
coordinates x, value = initial + scale x (scale = |initial|, at least 1 for gain terms),
with a warm-up cosine learning-rate schedule and gradient clipping to global norm 10.
Tuned by default: the three terms (const, per_nu, per_inv_eta) of the seven gains, K_c
and L_T (23 fields); `--schedule` adds the schedule's own parameters (Fig. 2: c~;
Fig. 4: L1 (which moves L_on with it), L2, the Eq. 17 c~ and gains).

Stability region (`StabilityRegion`): on a grid of lengths from L_final to
min(L_initial, L_on) along the nominal retrieval (eta'(L) of the schedule at the
undisturbed state, nu(L), omega_c(L)), every bounded gain must satisfy the paper's
conditions K_gamma, K_alpha > 2, K_A1, K_B1 > 3/k, K_A2, K_B2 > 6/k (at gamma = 0, with a
relative margin of 1e-3) and K_c omega_c + 2 eta' > 0. After each optimizer step the
gains are projected back (a deficient gain's const term is raised by its deficit, K_c
to its bound); schedule parameters are clipped to boxes (c~ in [-2, -0.05],
L2 + 1 km <= L1 <= 0.95 L_initial, L2 >= 2 L_final, L_T in [0, L_initial]). Gains outside
the region at the start: `ValueError` listing each violated condition, before any
compute. These are the paper's first-order conditions (docs/model.md: necessary, not
sufficient at 250 m); the held-out Monte Carlo is the real check.

Batch: the training cases are sample indices 0..n-1 of the sweep spec (the same draws
as `tether-jax sweep`); the loss is their mean, or with `--cvar BETA` the mean of the
worst ceil(BETA n) (CVaR). A tuned field that the spec disperses with mode "scale" or
"offset" keeps its dispersion relative to the tuned value; mode "absolute" is refused.
The held-out cases are indices >= 1,000,000, never in a training batch. An empty
batch is refused. Each iteration prints one line and rewrites the checkpoint JSON
(values, normalized coordinates, optimizer state, history) atomically; `--resume`
continues it (a checkpoint of different settings is refused, naming what differs).
The result is the iterate with the lowest training loss.

The weights decide what "better" means, and the residual rotation needs a heavier one
than the default where the impulse can fall far. A lesson from the first Fig. 2 run
(default weights; its summary is kept in `figures/tuning/fig2-default-weights/`): the
tuned gains cut the held-out mean impulse by 56 % (32,958 -> 14,391 N s) and removed
every slack case, but left a residual pitch of 11.5 deg at 250 m (95th percentile,
against 0.01 deg with the paper's gains): at w_R = 10 per rad^2 an 11 deg pitch costs
0.4 in the loss, the saved impulse 1.9. The Fig. 2 result below uses w_R = 1000 per
rad^2, which keeps the end rotations at the paper's level. The Fig. 4 result uses the
defaults; its final pitch (95th percentile 2.6 deg against 0.15 deg) says that it, too,
would want a heavier w_R if the capture needs the paper's attitude at 250 m.

"""


def _table(header: tuple[str, ...], rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


_OBJECTIVE_ROWS = (
    (
        "impulse",
        "sum over the three thrusters of int (sqrt(T^2 + delta^2) - delta) dt "
        "[N s], delta = 1e-3 N",
        "w_I [1e-4 per N s], > 0",
    ),
    (
        "tension",
        "tau log(1 + int (e^{z_0} + e^{z_1}) dtheta / W), z_j = (T_floor - "
        "tension_j) / tau at the shuttle and subsatellite ends [N]; T_floor = 0.2 N, "
        "tau = 0.02 N, W = 1e-3 rad",
        "w_T [10 per N], > 0",
    ),
    (
        "rotation",
        "((alpha - pi)^2 + gamma^2 + alpha'^2 + gamma'^2) at the end [rad^2]",
        "w_R [10 per rad^2], >= 0",
    ),
    ("vibration", "(A1^2 + A2^2 + B1^2 + B2^2) at the end [-]", "w_V [1e6], >= 0"),
    ("time", "retrieval time t_end [s]", "w_t [1e-5 per s], >= 0"),
    (
        "incomplete",
        "ln(L_end / L_final) (> 0 only if the run stopped early, e.g. slack)",
        "w_L [10], >= 0",
    ),
)
_ADJOINT_ROWS = (
    (
        "`checkpoint` (default)",
        "`RecursiveCheckpointAdjoint(checkpoints)`: backpropagation "
        "through the solver steps with online binomial checkpointing",
        "O(checkpoints), not "
        "O(steps); recomputation grows once the steps outnumber the checkpoints",
        "many parameters (cost independent of their number): gain tuning",
    ),
    (
        "`forward`",
        "`ForwardMode` + `jax.jacfwd`: one tangent per tuned field",
        "O(1) in the steps",
        "a handful of fields (e.g. schedule parameters only): its cost "
        "grows with their number (~8x the forward solve with 23 fields)",
    ),
    (
        "`direct`",
        "`DirectAdjoint`",
        "O(max_steps)",
        "only when forward and reverse mode are both needed; the slowest here",
    ),
    (
        "`backsolve`",
        "`BacksolveAdjoint`: adjoint ODE solved backwards",
        "O(1)",
        "not for this model: the backward solve of the stiff, lightly damped longitudinal "
        "mode diverges (see the benchmark); no events",
    ),
)


def _bench_section(path: Path) -> str:
    if not path.exists():
        return (
            "### Cost of a gradient\n\nNot measured yet: `python benchmarks/gradients.py` "
            "writes `benchmarks/results/gradients.json`.\n\n"
        )
    b = json.loads(path.read_text())
    lines = [
        "### Cost of a gradient (`benchmarks/gradients.py`)",
        "",
        f"{b.get('description', '')} {b.get('date', '')}.",
        "",
        "| adjoint | batch | L_final [m] | steps | forward [s] | gradient [s] | "
        "gradient / forward | simulate_batch [s] | peak RSS forward / gradient [MiB] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    order = {"checkpoint": 0, "forward": 1, "direct": 2, "backsolve": 3}
    rows = sorted(
        b["rows"],
        key=lambda r: (
            order.get(r["adjoint"].split(" ")[0], 9),
            r["adjoint"],
            r["batch"],
            -r.get("L_final_m", 0),
        ),
    )
    for r in rows:
        if "error" in r:
            lines.append(
                f"| {r['adjoint']} | {r['batch']} | failed: "
                f"{_cell(r['error'][-120:])} | | | | | | |"
            )
            continue
        mem = (
            f"{_f(r.get('peak_rss_forward_mib'), '.0f')} / "
            f"{_f(r.get('peak_rss_gradient_mib'), '.0f')}"
        )
        ok = " ✓" if r.get("ratio") is not None and r["ratio"] <= 5.0 else ""
        lines.append(
            f"| {r['adjoint']} | {r['batch']} | {r['L_final_m']:.0f} | {r['steps']} | "
            f"{_f(r.get('forward_s'), '.3g')} | {_f(r.get('gradient_s'), '.3g')} | "
            f"{_f(r.get('ratio'), '.1f')}{ok} | {_f(r.get('simulate_s'), '.3g')} | "
            f"{mem} |"
        )
    met = [r for r in b["rows"] if r.get("ratio") is not None and r["ratio"] <= 5.0]
    lines += [
        "",
        "Target gradient <= 5x forward (✓ above): met by "
        + (
            ", ".join(
                f"`{r['adjoint']}` at batch {r['batch']} ({r['ratio']:.1f}x, {r['steps']} steps)"
                for r in met
            )
            or "no row"
        )
        + ". Rows without a `measured` time in the JSON (`checkpoint (100 ckpts)`, "
        "`direct`, `backsolve`) were taken while other heavy jobs shared the 2 "
        "cores (the batch-1 `checkpoint` program read 14.5-18x then, 5.2-5.6x on "
        "the quieter machine): read them as upper bounds of their ratios. "
        "Forward mode (one tangent per field) costs ~8x with 23 fields and "
        "would win with a handful. `backsolve` diverges (its gradient norm is "
        "~1e14 against ~2 for the others).",
    ]
    for note in b.get("notes", []):
        lines += ["", note]
    return "\n".join(lines) + "\n\n"


_ROWS = (
    ("mean total impulse [N s]", "impulse_total_Ns_mean", ".1f"),
    ("median total impulse [N s]", "impulse_total_Ns_median", ".1f"),
    ("95th percentile total impulse [N s]", "impulse_total_Ns_p95", ".1f"),
    ("worst minimum tension [N]", "min_tension_N_min", ".3f"),
    ("1st percentile of the minimum tension [N]", "min_tension_N_p01", ".3f"),
    ("cases below the tension floor", "below_floor", "d"),
    ("slack cases", "slack", "d"),
    ("P(slack)", "p_slack", ".4f"),
    ("failed / incomplete cases", None, None),
    ("mean retrieval time [s]", "retrieval_time_s_mean", ".0f"),
    ("95th percentile final abs(alpha - pi) [deg]", "final_abs_alpha_minus_pi_deg_p95", ".2f"),
    ("95th percentile final abs(gamma) [deg]", "final_abs_gamma_deg_p95", ".3f"),
)


def _smoothing(cfg: dict) -> str:
    clip = cfg.get("clip_sharpness")
    gate = cfg.get("gate_width")
    a = "the hard clip" if clip is None else f"the smooth clip (sharpness {clip:g})"
    b = "the paper's switch-on step" if gate is None else f"a {gate:g} m switch-on ramp"
    return f"{a} and {b}"


def _weights_line(objective: dict) -> str:
    """The loss weights of a run, the non-default ones named as such."""
    from .tuning import Objective, describe

    default = describe(Objective())["weights"]
    w = objective.get("weights", default)
    changed = {k: v for k, v in w.items() if v != default.get(k)}
    text = ", ".join(f"{k} {v:g}" for k, v in w.items())
    if not changed:
        return f"Loss weights: the defaults ({text})."
    names = ", ".join(f"{k} {v:g} instead of {default[k]:g}" for k, v in changed.items())
    return f"Loss weights: {text} (non-default: {names})."


def _scenario_section(scenario: str, s: dict | None, figures: Path, report: Path) -> str:
    title = {"fig4": "Fig. 4 (mixed strategy)", "fig2": "Fig. 2 (thrusters alone)"}[scenario]
    if s is None:
        return (
            f"## Result: {title}\n\nNot computed yet. Command: `tether-jax tune-report "
            f"--scenarios {scenario} --holdout 1000 --cpu-devices 2` (see the estimate "
            f"below).\n\n"
        )
    st, p, t = s["settings"], s["paper"], s["tuned_holdout"]
    cut = None
    if p["impulse_total_Ns_mean"] and t["impulse_total_Ns_mean"]:
        cut = 1.0 - t["impulse_total_Ns_mean"] / p["impulse_total_Ns_mean"]
    floor = p["tension_floor_N"]
    short = (
        ""
        if st.get("L_final") is None
        else (f" **Quick look: retrievals end at L_final = {st['L_final']:.0f} m, not 250 m.**")
    )
    out = [
        f"## Result: {title}",
        "",
        f"Spec `{st['spec']}`; {st['train']} training cases (indices 0-{st['train'] - 1}), "
        f"{st['iterations']} iterations, peak learning rate {st['learning_rate']}, training "
        f"solve {s.get('config', {}).get('solver', 'Dopri8')} rtol {st['train_rtol']:g} / "
        f"atol {st['train_atol']:g} with "
        f"{_smoothing(s.get('config', {}))}; held-out: {p['cases']} dispersed cases (indices "
        f"1,000,000-{1_000_000 + p['cases'] - 1}), the paper's hard clip and the default "
        f"`SolverConfig` (Dopri8, rtol 1e-6, atol 1e-8). Training took "
        f"{s['train_seconds']:.0f} s (its iterations, compiles included), the held-out "
        f"runs {s['holdout_seconds']:.0f} s (both sets).{short}",
        "",
    ]
    out += [_weights_line(s.get("objective", {})), ""]
    if st.get("options", {}).get("longitudinal") == "quasi_static":
        out += [
            "Model: the quasi-static longitudinal model (`ModelOptions(longitudinal="
            '"quasi_static")`, docs/model.md). The training solve uses the reduced '
            "model from the start (on the nominal Fig. 2 retrieval: total impulse "
            "0.14 %, per thruster up to 2.2 % from the full model, benchmarks/stiff.py, "
            "ratio 0); the held-out runs use `simulate`'s two-phase solve (full model "
            "until omega_fast / omega_slow = 15): against the full model on 32 cases of the "
            "same spec (indices 0-31), the same status in every case and the total impulse "
            'within 0.003 % (docs/performance.md, "Throughput"), so the held-out '
            "numbers are those of the paper's model to that accuracy.",
            "",
        ]
    if cut is not None:
        ok_t = t["below_floor"] == 0
        verb = (
            f"cut the mean total impulse by {100 * cut:.1f} %"
            if cut >= 0
            else (f"raise the mean total impulse by {-100 * cut:.1f} %")
        )
        out.append(
            f"**The tuned gains {verb}** "
            f"({p['impulse_total_Ns_mean']:.0f} -> {t['impulse_total_Ns_mean']:.0f} N s); "
            f"minimum tension above the {floor:g} N floor in "
            f"{'every' if ok_t else 'not every'} held-out case "
            f"({t['below_floor']} below), {t['slack']} slack."
        )
        if p["reached"] < p["cases"] or t["reached"] < t["cases"]:
            out.append(
                f"(Impulse statistics are over the cases that reached "
                f"L_final: {p['reached']} with the paper's gains, {t['reached']} "
                f"with the tuned ones; a slack run stops early, with less impulse.)"
            )
        out.append("")
    out += ["| held-out | paper gains | tuned gains |", "|---|---|---|"]
    for label, key, fmt in _ROWS:
        if key is None:
            out.append(
                f"| {label} | {p['failed']} / {p['incomplete']} | "
                f"{t['failed']} / {t['incomplete']} |"
            )
            continue
        out.append(f"| {label} | {_f(p[key], fmt)} | {_f(t[key], fmt)} |")
    out += [
        "",
        f"Best training iterate: {s['best_iteration']} (loss "
        f"{s['history'][0]['loss']:.4g} -> {s['history'][s['best_iteration']]['loss']:.4g})."
        "",
        "",
        "| field | paper | tuned |",
        "|---|---|---|",
    ]
    for k, v in s["tuned"].items():
        v0 = s["initial"][k]
        if abs(v - v0) > 1e-9 * max(1.0, abs(v0)):
            out.append(f"| `{k}` | {v0:.6g} | {v:.6g} |")
    rel = Path(s["plot"])
    try:
        rel = rel.relative_to(report.parent)
    except ValueError:
        pass
    out += ["", f"![loss history]({rel.as_posix()})", ""]
    return "\n".join(out) + "\n"


def write_report(report: Path, figures: Path, bench: Path | None = None) -> Path:
    """Render docs/tuning.md from the per-scenario summary.json files and the gradient
    benchmark JSON."""
    bench = Path("benchmarks/results/gradients.json") if bench is None else bench
    intro = _INTRO.replace(
        "{objective_table}", _table(("term", "definition", "weight"), _OBJECTIVE_ROWS)
    ).replace(
        "{adjoint_table}", _table(("adjoint", "what", "memory", "when it wins"), _ADJOINT_ROWS)
    )
    parts = [intro, _bench_section(bench), _TUNING]
    for scenario in ("fig4", "fig2"):
        f = figures / scenario / "summary.json"
        parts.append(
            _scenario_section(
                scenario, json.loads(f.read_text()) if f.exists() else None, figures, report
            )
        )
    parts.append(_ESTIMATE)
    report.parent.mkdir(parents=True, exist_ok=True)
    report.write_text("".join(parts))
    return report


_ESTIMATE = """\
## Re-running, and what it costs (2-core development machine)

The two results above, each resuming its training checkpoint in out/tuning-report/:

```
tether-jax tune-report --scenarios fig4 --train 4 --iterations 20 --lr 0.1 \\
    --rtol 1e-5 --atol 1e-7 --holdout 1000 --chunk 64 --cpu-devices 2
tether-jax tune-report --scenarios fig2 --spec fig2=examples/sweeps/fig2-dispersions-qs.toml \\
    --train 8 --iterations 20 --lr 0.1 --rtol 1e-5 --atol 1e-7 --holdout 1000 \\
    --chunk 128 --cpu-devices 2
```

Fig. 4 uses the full model: ~17 min of training (4 cases; an iteration 25-70 s, the
first with the compile ~2 min) and ~18 min for the two held-out sets of 1,000 (with
another job on the machine). Fig. 2 with the full model would take ~15x the steps per
case (~174k at rtol 1e-6), i.e. hours for training and ~2 x 56 min for the held-out
sets; with the quasi-static longitudinal model (the `-qs` spec) its training iteration
takes ~12 s (8 cases) after a ~2.5 min compile, and a held-out set of 1,000 ~2.5 min
(`docs/performance.md`, "Throughput").
"""
