"""The stiff terminal phase (issue 7): solver x tolerance x model option, cost and accuracy.

Run:  python benchmarks/stiff.py            (~25 min on 2 shared cores)
      python benchmarks/stiff.py --quick    (Fig. 4 and Fig. 3 only, ~8 min)

For Figs. 2 and 4 (and the slack length of Fig. 3) it runs, sequentially in one process:

* a tight reference: full model, Dopri8, rtol 1e-10 / atol 1e-12;
* the full model (`ModelOptions()`), the full model with Kelvin-Voigt damping, and the
  quasi-static C2 model (`ModelOptions(longitudinal="quasi_static")`, `fast_mode.py`) at
  several hand-over ratios, under Dopri8 / Tsit5 at several tolerances.

Cost: steps, vector-field evaluations (explicit RK: 1 + (stages - 1 or stages) x steps,
the formula benchmarks/solvers.py checked against instrumented counts: 13 per step for
Dopri8, 6 for Tsit5), compile time, and wall time of one compiled run.  A quasi-static
evaluation costs more than a full one (its slow solve has a second, corrective
residual evaluation, and the phase averages): `vf_us` is the measured cost of one
evaluation of each model, so `evals x vf_us` compares work.  Per-trajectory cost in a
batch of 256 is measured on a window of the retrieval (100 km -> 30 km for Fig. 2,
-> 15 km for Fig. 4; the quasi-static model from the start, ratio 0, so that the window
exercises the reduced vector field) as wall / (256 x steps), and reported as an estimate
for the whole retrieval: cost per member-step x the run's steps.

Accuracy, relative to the reference, on what users read: total and per-thruster
impulse, retrieval time, the end-tension envelope below 3 km (its minimum and maximum;
the errors are given relative to the reference value and, for the envelope, also
relative to the mean tension below 3 km, the scale of the floor), peak rotations, and
the slack length of Fig. 3.  Extrema come from `MonitoredSolver`.

Results: benchmarks/results/stiff.json (quick: stiff_quick.json), and a Markdown table
printed at the end (quoted in docs/performance.md).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

import tether_jax as tj

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))
import solvers  # noqa: E402

machine_info = solvers.machine_info

STAGES = {"Dopri8": 13, "Tsit5": 6}
KEYS = {
    "impulse_total": "impulse_total_Ns",
    "impulse_alpha": "impulse_alpha_Ns",
    "impulse_gamma": "impulse_gamma_Ns",
    "impulse_c": "impulse_c_Ns",
    "retrieval_time": "retrieval_time_s",
    "tension_min_below_3km": "min_tension_below_3km_N",
    "tension_max_below_3km": "max_tension_below_3km_N",
    "tension_mean_below_3km": "mean_tension_below_3km_N",
    "max_abs_alpha_minus_pi": "max_abs_alpha_minus_pi_rad",
    "max_abs_gamma": "max_abs_gamma_rad",
    "slack_length": "slack_length_m",
}


def options(model: str, ratio: float | None, scenario: str) -> tj.ModelOptions:
    kw = {"slack_criterion": "c1"} if scenario == "fig3" else {}
    if model == "full":
        return tj.ModelOptions(**kw)
    if model == "full+kv":
        return tj.ModelOptions(kelvin_voigt=True, **kw)
    if model == "qs":
        return tj.ModelOptions(longitudinal="quasi_static", quasi_static_ratio=_a(ratio), **kw)
    if model == "qs+kv":
        return tj.ModelOptions(
            longitudinal="quasi_static", quasi_static_ratio=_a(ratio), kelvin_voigt=True, **kw
        )
    raise ValueError(model)


def run_one(scenario, model, solver, rtol, ratio=15.0, params=None, role=""):
    p = params or tj.paper_params()
    sc = tj.get_scenario(scenario, options=options(model, ratio, scenario))
    # arrays, not Python floats: equinox's filter_jit would treat floats as static and
    # recompile for every tolerance and ratio
    cfg = tj.SolverConfig(
        solver=getattr(diffrax, solver)(), rtol=_a(rtol), atol=_a(rtol * 1e-2), max_steps=2_000_000
    )
    t0 = time.perf_counter()
    r = tj.simulate(p, sc, config=cfg)
    jax.block_until_ready(r.status)
    first = time.perf_counter() - t0
    run_s = None
    if role != "reference":  # the reference is not timed (it would double its cost)
        t0 = time.perf_counter()
        r = tj.simulate(p, sc, config=cfg)
        jax.block_until_ready(r.status)
        run_s = time.perf_counter() - t0
    steps = int(r.stats["num_steps"])
    rec = {
        "scenario": scenario,
        "model": model,
        "solver": solver,
        "rtol": rtol,
        "atol": rtol * 1e-2,
        "ratio": ratio if model.startswith("qs") else None,
        "role": role,
        "status": tj.Status(int(r.status)).name.lower(),
        "steps": steps,
        "vf_evals": 1 + STAGES[solver] * steps,
        "compile_plus_run_s": first,
        "run_s": run_s,
        "loadavg": os.getloadavg()[0],
        "summary": {k: _f(r.summary[v]) for k, v in KEYS.items()},
        "handover_length_m": _f(r.summary.get("handover_length_m", jnp.nan)),
    }
    print(
        f"  {scenario} {model:6s} {solver} rtol {rtol:.0e} ratio {rec['ratio']}: "
        f"{rec['status']} steps {steps} run {run_s} s (first {first:.1f} s)",
        flush=True,
    )
    return rec


def _a(x):
    return jnp.asarray(x, dtype=jnp.float64)


def _f(x):
    v = float(np.asarray(x))
    return v if np.isfinite(v) else None


def errors(rec, ref):
    out = {}
    s, r = rec["summary"], ref["summary"]
    for k in KEYS:
        if s[k] is None or r[k] is None or r[k] == 0:
            out[k] = None if (s[k] is None) == (r[k] is None) else float("inf")
            continue
        out[k] = abs(s[k] - r[k]) / abs(r[k])
    mean = r["tension_mean_below_3km"]
    for k in ("tension_min_below_3km", "tension_max_below_3km"):
        if s[k] is not None and r[k] is not None and mean:
            out[k + "_vs_mean"] = abs(s[k] - r[k]) / mean
    return out


def passes(err):
    """The issue's accuracy: impulse within 1 %, tension envelope within 5 % (here: of the
    mean tension below 3 km; the strict per-bound figure is reported alongside)."""
    imp = err.get("impulse_total")
    env = [err.get(k) for k in ("tension_min_below_3km_vs_mean", "tension_max_below_3km_vs_mean")]
    ok_env = (
        all(e is not None and e <= solvers.TOL_TENSION for e in env)
        if any(e is not None for e in env)
        else True
    )
    return imp is not None and imp <= solvers.TOL_IMPULSE and ok_env


def vf_cost_us(scenario, model):
    """Measured cost of one vector-field evaluation [us] (jit, 2000 calls, min of 3)."""
    p = tj.paper_params()
    sc = tj.get_scenario(scenario, options=options(model, 0.0, scenario))
    sys_ = model.System(p, sc.control, sc.schedule, sc.options)
    y = model.initial_state(sc.q0).at[16].set(jnp.log(3e3 / p.L_initial))
    if model.startswith("qs"):
        y = y.at[7].set(1e-9)

    def many(y):
        def body(i, acc):
            return acc + model.vector_field(0.1 + 1e-6 * i, y + 0.0 * acc[0], sys_)

        return jax.lax.fori_loop(0, 2000, body, jnp.zeros_like(y))

    f = jax.jit(many)
    jax.block_until_ready(f(y))
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(f(y))
        best = min(best, time.perf_counter() - t0)
    return best / 2000 * 1e6


def batch_cost(scenario, model, n=256):
    """Wall per member-step [us] of a batch of n dispersed members on a window."""
    L_window = 30e3 if scenario == "fig2" else 15e3
    rng = np.random.default_rng(0)
    ps = [
        tj.paper_params(L_final=L_window, m_s=170.0 * (1 + 0.05 * rng.standard_normal()))
        for _ in range(n)
    ]
    sc = tj.get_scenario(scenario, options=options(model, 0.0, scenario))
    cfg = tj.SolverConfig(n_save=11)
    batch = tj.stack(ps)
    r = tj.simulate_batch(batch, sc, config=cfg)
    jax.block_until_ready(r.status)
    t0 = time.perf_counter()
    r = tj.simulate_batch(batch, sc, config=cfg)
    jax.block_until_ready(r.status)
    wall = time.perf_counter() - t0
    steps = int(np.max(np.asarray(r.stats["num_steps"])))  # lockstep: the slowest member
    return {
        "scenario": scenario,
        "model": model,
        "batch": n,
        "window_L_final_m": L_window,
        "wall_s": wall,
        "max_steps": steps,
        "us_per_member_step": wall / (n * steps) * 1e6,
        "loadavg": os.getloadavg()[0],
    }


def plan(quick):
    """(scenario, model, solver, rtol, ratio, role); rtol and the hand-over ratio are array
    leaves, so only a new solver or model option recompiles."""
    runs = []
    for s in ["fig4", "fig3"] if quick else ["fig2", "fig4", "fig3"]:
        runs.append((s, "full", "Dopri8", 1e-10, 15.0, "reference"))
        tols = {"fig2": (1e-5, 1e-6, 1e-7), "fig4": (1e-5, 1e-6), "fig3": (1e-6,)}[s]
        for rtol in tols:
            runs.append((s, "full", "Dopri8", rtol, 15.0, ""))
        for rtol in tols:
            runs.append((s, "qs", "Dopri8", rtol, 15.0, ""))
        for ratio in (0.0, 25.0) if s != "fig3" else (0.0,):
            runs.append((s, "qs", "Dopri8", 1e-6, ratio, ""))
        if s == "fig2":
            runs.append((s, "qs", "Tsit5", 1e-6, 15.0, ""))
            runs.append((s, "qs+kv", "Dopri8", 1e-6, 15.0, ""))
        if s != "fig3":
            runs.append((s, "full+kv", "Dopri8", 1e-6, 15.0, ""))
    return runs


def table(records):
    lines = [
        "| fig | model | solver | rtol | ratio | steps | evals | run [s] | impulse err "
        "| T_min err (vs mean) | T_max err (vs mean) | slack err | meets 1 %/5 % |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    pct = lambda e: "n/a" if e is None else f"{100 * e:.2f} %"  # noqa: E731
    for r in records:
        e = r.get("errors", {})
        lines.append(
            f"| {r['scenario']} | {r['model']} | {r['solver']} | {r['rtol']:.0e} | "
            f"{r['ratio'] if r['ratio'] is not None else ''} | {r['steps']} | {r['vf_evals']} | "
            f"{r['run_s'] or 0:.2f} | {pct(e.get('impulse_total'))} | "
            f"{pct(e.get('tension_min_below_3km'))} "
            f"({pct(e.get('tension_min_below_3km_vs_mean'))}) | "
            f"{pct(e.get('tension_max_below_3km'))} "
            f"({pct(e.get('tension_max_below_3km_vs_mean'))}) | "
            f"{pct(e.get('slack_length'))} | {r.get('passes', '')} |"
        )
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-batch", action="store_true", help="skip the batch-of-256 windows")
    ap.add_argument(
        "--only",
        default=None,
        help="re-run these scenarios (e.g. fig3) and replace their records in "
        "the existing JSON; nothing else is re-measured",
    )
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    out = {"benchmark": "stiff", "machine": machine_info(), "records": [], "batch": [], "vf_us": {}}
    refs = {}
    path = args.out or ROOT / "results" / ("stiff_quick.json" if args.quick else "stiff.json")
    only = set(args.only.split(",")) if args.only else None
    if only:
        out = json.loads(path.read_text())
        out["records"] = [r for r in out["records"] if r["scenario"] not in only]
        out.setdefault("reruns", []).append({"scenarios": sorted(only), "machine": machine_info()})
    for scenario, model, solver, rtol, ratio, role in plan(args.quick):
        if only and scenario not in only:
            continue
        rec = run_one(scenario, model, solver, rtol, ratio, role=role)
        if role == "reference":
            refs[scenario] = rec
        else:
            rec["errors"] = errors(rec, refs[scenario])
            rec["passes"] = passes(rec["errors"]) if scenario != "fig3" else None
        out["records"].append(rec)
    for scenario in () if only else ("fig4",) if args.quick else ("fig2", "fig4"):
        for model in ("full", "qs"):
            out["vf_us"][f"{scenario}/{model}"] = vf_cost_us(scenario, model)
            if not args.no_batch:
                b = batch_cost(scenario, model)
                out["batch"].append(b)
                print(
                    f"  batch 256 {scenario} {model}: {b['us_per_member_step']:.1f} us "
                    f"per member-step",
                    flush=True,
                )
    # the targets, as ratios within this run
    targets = {}
    for s in ("fig2", "fig4"):
        base = [
            r
            for r in out["records"]
            if r["scenario"] == s
            and r["model"] == "full"
            and r["solver"] == "Dopri8"
            and r.get("passes")
        ]
        fast = [
            r
            for r in out["records"]
            if r["scenario"] == s and r["model"] == "qs" and r.get("passes")
        ]
        if base and fast:
            b = min(base, key=lambda r: r["vf_evals"])
            f = min(fast, key=lambda r: r["vf_evals"])
            targets[s] = {
                "full_cheapest_passing": {k: b[k] for k in ("solver", "rtol", "vf_evals", "run_s")},
                "qs_cheapest_passing": {
                    k: f[k] for k in ("solver", "rtol", "ratio", "vf_evals", "run_s")
                },
                "eval_ratio": f["vf_evals"] / b["vf_evals"],
                "run_time_ratio": f["run_s"] / b["run_s"],
            }
    out["targets"] = targets
    out["total_wall_s"] = time.perf_counter() - t_start
    path.write_text(json.dumps(out, indent=1))
    print(table(out["records"]))
    print(json.dumps({"targets": targets, "vf_us": out["vf_us"], "batch": out["batch"]}, indent=1))
    print(f"wrote {path} ({out['total_wall_s']:.0f} s)")


if __name__ == "__main__":
    sys.exit(main())
