"""docs/tuning.md, generated: tune the gains of Fig. 4 and Fig. 2 from the paper's values,
evaluate paper against tuned on held-out dispersed cases, and render the report from the
per-scenario summary.json files (`tether-jax tune-report` drives it)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from pathlib import Path

from .. import tuning
from ..io import write_bytes_atomic, write_json
from ..plots import figure_for_file
from ..tuning import TERMS, Objective, describe
from ._markdown import table

SPECS = {
    "fig4": "examples/sweeps/fig4-dispersions.toml",
    "fig2": "examples/sweeps/fig2-dispersions.toml",
}


@dataclasses.dataclass(frozen=True)
class TuningReportSettings:
    """How `run_scenario` trains and evaluates (the `tune-report` command's options).

    Attributes:
        specs: the sweep spec per scenario (default `SPECS`).
        train: as in `tether_jax.tune`.
        iterations: as in `tether_jax.tune`.
        learning_rate: as in `tether_jax.tune`.
        cvar: as in `tether_jax.tune`.
        holdout: the held-out cases.
        rtol: the training solve's relative tolerance (recorded).
        atol: the training solve's absolute tolerance (recorded).
        L_final: shorter retrievals [m] (None: the spec's).
        chunk: the held-out batch size.
        work: the checkpoints folder.
        figures: the folder of the plots and summary.json per scenario.
        progress: print the iterations and the held-out progress.
    """

    specs: dict = dataclasses.field(default_factory=lambda: dict(SPECS))
    train: int = 8
    iterations: int = 30
    learning_rate: float = 0.05
    cvar: float | None = None
    holdout: int = 1000
    rtol: float = 1e-6
    atol: float = 1e-8
    L_final: float | None = None
    chunk: int = 16
    work: str = "out/tuning-report"
    figures: str = "docs/figures/tuning"
    progress: bool = True

    def record(self, scenario: str) -> dict:
        """The settings of one scenario as recorded in its summary.json.

        Args:
            scenario: a key of `specs`.

        Returns:
            {scenario, spec, train, iterations, learning_rate, holdout, train_rtol,
            train_atol, L_final}.
        """
        return {
            "scenario": scenario,
            "spec": self.specs[scenario],
            "train": self.train,
            "iterations": self.iterations,
            "learning_rate": self.learning_rate,
            "holdout": self.holdout,
            "train_rtol": self.rtol,
            "train_atol": self.atol,
            "L_final": self.L_final,
        }


def run_scenario(
    settings: TuningReportSettings, scenario: str, objective: Objective, config
) -> dict:
    """Tune one scenario from the paper's gains and evaluate paper vs tuned on the
    held-out cases; writes the figures folder's summary.json and loss_history.png.

    Args:
        settings: what to train and evaluate.
        scenario: "fig4" or "fig2".
        objective: the loss (`tuning.Objective`).
        config: the differentiable solve (`tuning.GradConfig`).

    Returns:
        The summary written to <figures>/<scenario>/summary.json.
    """
    s = settings
    spec = tuning.as_spec(s.specs[scenario])
    if s.L_final is not None:
        spec = dataclasses.replace(spec, set={**spec.set, "params.L_final": s.L_final})
    # one checkpoint folder per training setup (the iteration count may grow: resume)
    key = {k: v for k, v in s.record(scenario).items() if k not in ("iterations", "holdout")}
    key.update(objective=describe(objective), config=describe(config), cvar=s.cvar)
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:10]
    ckpt = Path(s.work) / f"{scenario}-{digest}" / "checkpoint.json"
    r = tuning.tune(
        spec,
        train=s.train,
        iterations=s.iterations,
        learning_rate=s.learning_rate,
        objective=objective,
        config=config,
        checkpoint=ckpt,
        resume=ckpt.exists(),
        progress=s.progress,
        cvar=s.cvar,
    )
    idx = tuning.holdout_indices(s.holdout)
    t0 = time.perf_counter()
    paper = tuning.evaluate(spec, None, idx, chunk=s.chunk, progress=s.progress)
    tuned = tuning.evaluate(spec, r.best, idx, chunk=s.chunk, progress=s.progress)
    t_eval = time.perf_counter() - t0
    floor = objective.tension_floor
    figdir = Path(s.figures) / scenario
    plot = _plot_history(r.history, figdir / "loss_history.png", scenario)
    history_keys = (
        "iteration",
        "loss",
        "terms",
        "impulse_Ns_mean",
        "grad_norm",
        "slack_cases",
        "seconds",
    )
    summary = {
        "settings": {**s.record(scenario), "options": dict(spec.options)},
        "objective": describe(objective),
        "config": describe(config),
        "best_iteration": r.best_iteration,
        "history": [{k: e[k] for k in history_keys} for e in r.history],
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

    it = [e["iteration"] for e in history]
    fig = figure_for_file(figsize=(10, 3.6))
    a, b = fig.subplots(1, 2)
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
    return path


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "/")


def _f(v, fmt=".5g"):
    return "n/a" if v is None else f"{v:{fmt}}"


# ---- rendering docs/tuning.md ----------------------------------------------------------

_INTRO = """\
# Gradient-based tuning of the thruster gains

<!-- generated by `tether-jax tune-report` (tether_jax/reports/tuning_doc.py); do not edit -->

Code: `tether_jax/tuning/` (objective, differentiable solve, gradients, stability
region, tuning loop, checkpoints, held-out evaluation), `tether_jax/cli/_tune.py`
(`tether-jax tune`, `tether-jax tune-report`), this report's generator
`tether_jax/reports/tuning_doc.py`, tests in `tests/test_tuning.py`, gradient benchmark
in `benchmarks/gradients.py`.

```
tether-jax tune examples/sweeps/fig4-dispersions.toml --train 8 --iterations 30 --holdout 64
tether-jax tune examples/sweeps/fig4-dispersions.toml --resume        # continue the checkpoint
tether-jax tune-report --scenarios fig4 --holdout 1000     # this page (see the end)
```

```python
import tether_jax.tuning as tu

r = tu.tune(
    "examples/sweeps/fig4-dispersions.toml",
    train=8,
    iterations=30,
    objective=tu.Objective(tension_floor=0.2),
    config=tu.GradConfig(rtol=1e-5),
    checkpoint="out/tune/fig4.json",
)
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

The acceleration solve of A1-A8 (the mass matrix in closed form, `model.mass_matrix`,
then eliminated) is differentiated by the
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
    """Render docs/tuning.md (`render_report`) and write it to `report`.

    Args:
        report: the Markdown file to write.
        figures: the folder of the per-scenario summary.json files.
        bench: the gradient benchmark JSON (default benchmarks/results/gradients.json).

    Returns:
        `report`.
    """
    text = render_report(report, figures, bench)
    report.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(report, text.encode())
    return report


def render_report(report: Path, figures: Path, bench: Path | None = None) -> str:
    """The text of docs/tuning.md.

    Args:
        report: the Markdown file the text is for (paths in the text are relative to it).
        figures: the folder of the per-scenario summary.json files (a scenario without
            one is marked "Not computed yet").
        bench: the gradient benchmark JSON (default benchmarks/results/gradients.json;
            a missing file is marked "Not measured yet").

    Returns:
        The Markdown text.
    """
    bench = Path("benchmarks/results/gradients.json") if bench is None else bench
    intro = _INTRO.replace(
        "{objective_table}", table(("term", "definition", "weight"), _OBJECTIVE_ROWS).rstrip("\n")
    ).replace(
        "{adjoint_table}",
        table(("adjoint", "what", "memory", "when it wins"), _ADJOINT_ROWS).rstrip("\n"),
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
    return "".join(parts)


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
