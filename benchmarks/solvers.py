"""Solver/tolerance benchmark for the Fig. 2 retrieval (100 km -> 250 m, ~4.2 h).

Run:  python benchmarks/solvers.py              (full set; 32 min on 2 shared CPU cores,
                                                 ~13 min of it the instrumented runs)
      python benchmarks/solvers.py --no-count   (full set without them, ~19 min)
      python benchmarks/solvers.py --quick      (fewer configurations, ~8 min)

For every configuration it measures, in one process and sequentially:

* compile time, split into trace+lower (`jax.jit(...).lower`) and XLA compile
  (`Lowered.compile`), then run time of the compiled executable with
  `jax.block_until_ready` on the *outputs*;
* accepted / rejected steps (diffrax statistics);
* vector-field evaluations.  Explicit RK (FSAL): 1 + (stages - 1) x num_steps (every
  attempted step, accepted or rejected, costs stages - 1 new evaluations; the initial
  FSAL evaluation is the 1).  This formula is checked against an instrumented run
  (see below).  Implicit / IMEX solvers: counted by an instrumented run of the same
  configuration -- the vector field is wrapped in a `jax.custom_jvp` whose primal
  rule and jvp rule each fire a `jax.debug.callback` that increments a Python counter,
  so plain evaluations and linearisations (Jacobians; one jvp-rule call per
  materialised Jacobian, since its primal is unbatched under `jacfwd`'s vmap) are
  counted apart.  Instrumented runs are compiled separately and never timed;
* errors of the user-facing outputs (total and per-thruster impulse, retrieval time,
  tension floor, peak |alpha - pi| and |gamma|) relative to a tight-tolerance reference
  (Dopri8, rtol 1e-10), whose own convergence is checked against rtol 1e-11
  (full mode) or 1e-9 (quick mode).

Implicit solvers are far slower here (compile ~1 min; Kvaerno5 must linearise the whole
vector field, itself built with a jacfwd, several times per step), so they run a
*truncated* retrieval (`paper_params(L_final=...)`, default 3 km) next to explicit
solvers on the same truncated run, with their own truncated reference.

Two things needed workarounds without touching tether_jax, and the counts one public
extension point:

* diffrax's default root finder VeryChord flags spurious "Nonlinear solve diverged"
  (the step is then rejected): its contraction-rate test divides two rounding-level
  Newton updates once the predictor is good, which is always so for a linear implicit
  part.  With the IMEX split below it rejected 59 % of steps and took ~250x more steps
  than with `optimistix.Chord` (Cauchy termination, no such test) on 100 -> 90 km, so
  Chord is used by default.  For Kvaerno5 (nonlinear implicit part) the effect is
  smaller and Chord, which re-linearises at every stage, costs more per step; both are
  in the full run (Kvaerno5+VeryChord not counted, for time).
* KenCarp5 (IMEX) needs `MultiTerm(explicit, implicit)` while `tether_jax.solve` builds one
  `ODETerm`.  `IMEXSplit` is a wrapped solver that receives that ODETerm and hands
  the inner solver `MultiTerm(ODETerm(f - g), ODETerm(g))`, with g the linear
  longitudinal spring part of the C1/C2 equations (rows A7/A8: omega_c^2 (C1 + C2)
  and -0.8 Omega^2 C2, through the C-block of the mass matrix, plus the kinematic
  rows C'), which carries the stiff C2 mode exactly: with it removed the largest
  |eigenvalue| of the Jacobian drops from ~57,800 to ~7,520 (the transverse A2/B2
  modes) at 250 m, from ~4,800 to ~630 at 3 km.

* Vector-field evaluations are counted by a longitudinal model registered for the
  instrumented runs (`tether_jax.model.register_model`): the full model with a counter on
  its vector field, selected by `ModelOptions(longitudinal="full-counted")`.

Results go to benchmarks/results/solvers_fig2.json (or solvers_fig2_quick.json).
Timings are wall-clock on a shared machine: compare ratios within one run; the load
average is recorded next to every timing, and in full mode one executable is re-run at
the end as a noise probe.  Vector-field evaluations are the noise-free cost measure.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import datetime
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

import tether_jax as tj
from tether_jax.model import FullModel, length, nd_groups, orbit_at, register_model
from tether_jax.solve import state_norm

RESULTS_DIR = Path(__file__).resolve().parent / "results"

# Acceptance thresholds for the recommended default (relative errors vs the reference).
TOL_IMPULSE = 0.01
TOL_TIME = 0.01
TOL_TENSION = 0.05

# Output metrics: (key in the JSON / table, summary field).  The tension floor is the
# minimum below 3 km for full runs and the overall minimum for truncated runs (which
# end at or above 3 km, so the "below 3 km" window is empty).
METRICS = (
    ("impulse_total", "impulse_total_Ns"),
    ("impulse_alpha", "impulse_alpha_Ns"),
    ("impulse_gamma", "impulse_gamma_Ns"),
    ("impulse_c", "impulse_c_Ns"),
    ("retrieval_time", "retrieval_time_s"),
    ("tension_floor", None),
    ("max_abs_alpha_minus_pi", "max_abs_alpha_minus_pi_rad"),
    ("max_abs_gamma", "max_abs_gamma_rad"),
)
SUMMARY_KEYS = (
    "impulse_total_Ns",
    "impulse_alpha_Ns",
    "impulse_gamma_Ns",
    "impulse_c_Ns",
    "retrieval_time_s",
    "min_tension_N",
    "min_tension_length_m",
    "min_tension_below_3km_N",
    "max_abs_alpha_minus_pi_rad",
    "max_abs_gamma_rad",
    "final_length_m",
)


# --------------------------------------------------------------------------------------
# Solver wrappers (benchmark-side; tether_jax is not modified)
# --------------------------------------------------------------------------------------


def stiff_longitudinal(theta, y, sys_):
    """g(theta, y): the linear longitudinal-spring part of dy/dtheta (stiff C modes).

    Rows A7/A8 contain omega_c^2 (C1 + C2) and -0.8 Omega^2 C2; rows A1-A6 contain no
    C'' so the mass matrix is block lower triangular and M^-1 applied to a C-row force
    is M_cc^-1 of it, M_cc = [[1 + nu/3, 1 + nu/5], [2/15, 2/35]].  The kinematic rows
    C' belong to g as well, otherwise g alone is nilpotent and not stiff at all."""
    p = sys_.params
    orbit = orbit_at(p, theta)
    nd = nd_groups(p, length(p, y[16]), orbit.thetadot)
    c1, c2 = y[6], y[7]
    r1 = nd.omega_c2 * (c1 + c2)
    r2 = -0.8 * nd.Omega2 * c2
    m11, m12, m21, m22 = 1.0 + nd.nu / 3.0, 1.0 + nd.nu / 5.0, 2.0 / 15.0, 2.0 / 35.0
    det = m11 * m22 - m12 * m21
    acc1 = -(m22 * r1 - m12 * r2) / det
    acc2 = -(-m21 * r1 + m11 * r2) / det
    return jnp.zeros_like(y).at[6].set(y[14]).at[7].set(y[15]).at[14].set(acc1).at[15].set(acc2)


class _ExplicitPart(eqx.Module):
    term: Any
    stiff: Any = eqx.field(static=True)

    def __call__(self, t, y, args):
        return self.term.vf(t, y, args) - self.stiff(t, y, args)


class IMEXSplit(diffrax.AbstractAdaptiveSolver, diffrax.AbstractWrappedSolver):
    """Take the single ODETerm of `_solve`; give `solver` MultiTerm(f - g, g).

    Forward time only (t1 > t0), which is all `_solve` does."""

    solver: diffrax.AbstractSolver
    stiff: Any = eqx.field(static=True, default=stiff_longitudinal)

    term_structure = diffrax.AbstractTerm

    @property
    def interpolation_cls(self):  # pyright: ignore
        return self.solver.interpolation_cls

    @property
    def root_finder(self):
        return self.solver.root_finder

    @property
    def root_find_max_steps(self):
        return self.solver.root_find_max_steps

    def _split(self, terms):
        return diffrax.MultiTerm(
            diffrax.ODETerm(_ExplicitPart(terms, self.stiff)), diffrax.ODETerm(self.stiff)
        )

    def order(self, terms):
        return self.solver.order(terms)

    def error_order(self, terms):
        return self.solver.error_order(terms)

    def init(self, terms, t0, t1, y0, args):
        return self.solver.init(self._split(terms), t0, t1, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        return self.solver.step(self._split(terms), t0, t1, y0, args, solver_state, made_jump)

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)


# --------------------------------------------------------------------------------------
# Evaluation counting (instrumented runs only)
# --------------------------------------------------------------------------------------

COUNTS: collections.Counter = collections.Counter()


def counted(fn, name):
    """Wrap fn(t, y, args); count plain calls as `name`, linearisations as `name_jvp`."""

    def tick(key):
        def cb(_):
            COUNTS[key] += 1

        return cb

    def wrapped(t, y, args):
        @jax.custom_jvp
        def core(t, y):
            jax.debug.callback(tick(name), t)
            return fn(t, y, args)

        @core.defjvp
        def core_jvp(primals, tangents):
            jax.debug.callback(tick(name + "_jvp"), primals[0])
            return jax.jvp(lambda a, b: fn(a, b, args), primals, tangents)

        return core(t, y)

    return wrapped


class CountedFullModel(FullModel):
    """The full model with its vector-field evaluations counted (as "f")."""

    name: ClassVar[str] = "full-counted"

    def vector_field(self, theta, y, sys):
        return counted(lambda t, yy, s: FullModel.vector_field(self, t, yy, s), "f")(theta, y, sys)


register_model(CountedFullModel())


# --------------------------------------------------------------------------------------
# Configurations
# --------------------------------------------------------------------------------------

EXPLICIT_STAGES = {"Tsit5": 7, "Dopri5": 7, "Dopri8": 14}  # all FSAL in diffrax


@dataclass
class Config:
    solver: str  # Tsit5 | Dopri5 | Dopri8 | Kvaerno5 | KenCarp5-IMEX
    rtol: float
    L_final: float = 250.0
    max_steps: int = 2_000_000
    repeats: int = 1
    role: str = ""  # "reference", "reference-check", ...
    root: str = "Chord"  # implicit/IMEX only: "Chord" (optimistix) or "VeryChord" (diffrax)
    count: bool = True  # implicit/IMEX only: also make an instrumented (counting) run

    @property
    def atol(self):
        return self.rtol * 1e-2

    @property
    def kind(self):
        if self.solver in EXPLICIT_STAGES:
            return "explicit"
        return "imex" if self.solver.startswith("KenCarp") else "implicit"

    @property
    def label(self):
        return self.solver if self.kind == "explicit" else f"{self.solver}+{self.root}"

    @property
    def run_name(self):
        return "full" if self.L_final == 250.0 else f"to_{self.L_final / 1e3:g}km"

    def make_solver(self, stiff=stiff_longitudinal):
        if self.kind == "explicit":
            return getattr(diffrax, self.solver)()
        # Newton tolerances = the step controller's, given explicitly (module docstring).
        # VeryChord (diffrax's default) flags spurious "divergence" here: its contraction
        # rate is a ratio of two rounding-level updates once the predictor is good
        # (always, for the linear IMEX part).  optx.Chord's Cauchy termination has no
        # divergence test of that kind (module docstring).
        kw = dict(rtol=self.rtol, atol=self.atol, norm=state_norm)
        root = diffrax.VeryChord(**kw) if self.root == "VeryChord" else optx.Chord(**kw)
        if self.kind == "implicit":
            return getattr(diffrax, self.solver)(root_finder=root)
        return IMEXSplit(diffrax.KenCarp5(root_finder=root), stiff=stiff)


def build(cfg: Config, count: bool = False):
    """(lower_s, compile_s, executable, dynamic args) for one configuration."""
    params = tj.paper_params(L_final=cfg.L_final)
    options = tj.ModelOptions(longitudinal="full-counted" if count else "full")
    scenario = tj.scenarios.fig2(options=options)
    stiff = counted(stiff_longitudinal, "g") if count else stiff_longitudinal
    scfg = tj.SolverConfig(
        solver=cfg.make_solver(stiff), rtol=cfg.rtol, atol=cfg.atol, max_steps=cfg.max_steps
    )
    dyn, static = eqx.partition((params, scenario, scfg), eqx.is_array)
    fn = jax.jit(lambda d: tj.solve.solve(*eqx.combine(d, static)))
    t0 = time.perf_counter()
    lowered = fn.lower(dyn)
    t1 = time.perf_counter()
    exe = lowered.compile()
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1, exe, dyn


def to_numpy(out):
    status, summary, _hist, _y_end, stats = out
    return (
        tj.Status(int(np.asarray(status))).key,
        {k: float(np.asarray(summary[k])) for k in SUMMARY_KEYS},
        {k: int(np.asarray(v)) for k, v in stats.items()},
    )


def measure(cfg: Config, log) -> tuple[dict, tuple]:
    load0 = os.getloadavg()[0]
    lower_s, compile_s, exe, dyn = build(cfg)
    runs = []
    out = None
    for _ in range(cfg.repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(exe(dyn))
        runs.append(time.perf_counter() - t0)
    status, summary, stats = to_numpy(out)
    rec = {
        "solver": cfg.label,
        "kind": cfg.kind,
        "root_finder": None if cfg.kind == "explicit" else cfg.root,
        "rtol": cfg.rtol,
        "atol": cfg.atol,
        "L_final_m": cfg.L_final,
        "run": cfg.run_name,
        "role": cfg.role,
        "max_steps": cfg.max_steps,
        "status": status,
        "stats": stats,
        "lower_s": lower_s,
        "xla_compile_s": compile_s,
        "compile_s": lower_s + compile_s,
        "run_s": min(runs),
        "run_s_all": runs,
        "loadavg_1min_before": load0,
        "loadavg_1min_after": os.getloadavg()[0],
        "summary": summary,
    }
    if cfg.kind == "explicit":
        s = EXPLICIT_STAGES[cfg.solver]
        rec["vf_evals"] = 1 + (s - 1) * stats["num_steps"]
        rec["vf_evals_method"] = f"formula 1 + {s - 1} x num_steps"
    log(
        f"  {cfg.run_name:9s} {cfg.label:20s} rtol {cfg.rtol:.0e}: {status}, "
        f"{stats['num_accepted_steps']}/{stats['num_rejected_steps']} acc/rej, "
        f"compile {lower_s + compile_s:.1f} s, run {min(runs):.2f} s"
        + (
            ""
            if status == "reached_final_length"
            else f" (stopped at L = {summary['final_length_m']:.0f} m)"
        )
    )
    return rec, (exe, dyn)


def count_evals(cfg: Config, log) -> dict:
    """Instrumented (untimed) run: counted vector-field calls."""
    COUNTS.clear()
    _, _, exe, dyn = build(cfg, count=True)
    t0 = time.perf_counter()
    out = jax.block_until_ready(exe(dyn))
    jax.effects_barrier()
    wall = time.perf_counter() - t0
    _, _, stats = to_numpy(out)
    c = dict(COUNTS)
    log(f"  counted   {cfg.label:20s} rtol {cfg.rtol:.0e} {cfg.run_name}: {c}, {stats}")
    return {"counts": c, "stats": stats, "instrumented_wall_s": wall}


# --------------------------------------------------------------------------------------
# Errors, table, machine
# --------------------------------------------------------------------------------------


def metric_value(summary, key, run):
    if key == "tension_floor":
        return summary["min_tension_below_3km_N" if run == "full" else "min_tension_N"]
    return summary[dict(METRICS)[key]]


def rel_errors(rec, ref):
    out = {}
    for key, _ in METRICS:
        a, b = (
            metric_value(rec["summary"], key, rec["run"]),
            metric_value(ref["summary"], key, ref["run"]),
        )
        out[key] = abs(a - b) / abs(b) if (math.isfinite(a) and b) else None
    return out


def passes(rec):
    """Within the thresholds, and the retrieval actually reached its final length."""
    err = rec.get("errors")
    if rec["status"] != "reached_final_length" or err is None:
        return False
    if any(v is None for v in err.values()):
        return False
    return (
        max(err["impulse_total"], err["impulse_alpha"], err["impulse_gamma"], err["impulse_c"])
        <= TOL_IMPULSE
        and err["retrieval_time"] <= TOL_TIME
        and err["tension_floor"] <= TOL_TENSION
    )


def machine_info():
    cpu = "unknown"
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    versions = {}
    for pkg in ("jax", "jaxlib", "diffrax", "equinox", "optimistix", "lineax", "numpy"):
        with contextlib.suppress(metadata.PackageNotFoundError):
            versions[pkg] = metadata.version(pkg)
    return {
        "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "cpu_model": cpu,
        "cpu_count": os.cpu_count(),
        "cpus_usable": len(os.sched_getaffinity(0)),
        "loadavg_at_start": os.getloadavg(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "x64": bool(jax.config.jax_enable_x64),
        "versions": versions,
    }


def fmt_err(v):
    return "   n/a" if v is None else f"{v:6.1e}"


def table(records) -> str:
    head = (
        f"{'run':9s} {'solver':20s} {'rtol':>6s} {'acc':>8s} {'rej':>7s} {'vf evals':>10s} "
        f"{'jac':>7s} {'comp s':>6s} {'run s':>7s} | {'I_tot':>6s} {'I_a':>6s} {'I_g':>6s} "
        f"{'I_c':>6s} {'t_ret':>6s} {'T_flr':>6s} {'|a-pi|':>6s} {'|g|':>6s} ok"
    )
    lines = [head, "-" * len(head)]
    for r in records:
        e = r.get("errors") or {}
        ok = (
            "ref"
            if r["role"].startswith("reference") and not e
            else ("yes" if r.get("passes") else "no")
        )
        if r["status"] != "reached_final_length":
            ok = f"{r['status']} at L = {r['summary']['final_length_m']:.0f} m"
        vf = r.get("vf_evals")
        lines.append(
            f"{r['run']:9s} {r['solver']:20s} {r['rtol']:6.0e} "
            f"{r['stats']['num_accepted_steps']:8d} {r['stats']['num_rejected_steps']:7d} "
            f"{(str(vf) if vf is not None else '-'):>10s} {str(r.get('jacobian_evals', '-')):>7s} "
            f"{r['compile_s']:6.1f} "
            f"{r['run_s']:7.2f} | " + " ".join(fmt_err(e.get(k)) for k, _ in METRICS) + f" {ok}"
        )
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# Main
# --------------------------------------------------------------------------------------


def plan(quick: bool, trunc_L: float):
    """(full-run configs, truncated-run configs); the first of each is the reference."""
    full = [
        Config("Dopri8", 1e-10, role="reference"),
        Config("Dopri8", 1e-9 if quick else 1e-11, role="reference-check"),
    ]
    if quick:
        full += [Config("Dopri8", r) for r in (1e-6, 1e-8)]
        full += [Config(s, 1e-6) for s in ("Tsit5", "Dopri5")]
    else:
        full += [Config("Dopri8", r) for r in (1e-5, 1e-6, 1e-7, 1e-8)]
        for s in ("Tsit5", "Dopri5"):
            full += [Config(s, r) for r in (1e-5, 1e-6, 1e-7)]
    T = dict(L_final=trunc_L)
    trunc = [Config("Dopri8", 1e-10, role="reference", **T)]
    if not quick:
        trunc += [Config("Dopri8", 1e-11, role="reference-check", **T)]
    trunc += [Config("Dopri8", 1e-6, repeats=3, **T), Config("Dopri8", 1e-8, repeats=2, **T)]
    trunc += [Config("KenCarp5-IMEX", 1e-6, count=not quick, **T)]
    if not quick:
        trunc += [
            Config("Kvaerno5", 1e-6, **T),
            # diffrax's default root finder, for comparison; not counted (budget)
            Config("Kvaerno5", 1e-6, root="VeryChord", count=False, **T),
        ]
    return full, trunc


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer configurations (~8 min)")
    ap.add_argument(
        "--truncated-L",
        type=float,
        default=3000.0,
        help="L_final [m] of the truncated run used for implicit solvers (default 3000)",
    )
    ap.add_argument("--out", type=Path, default=None, help="JSON output path")
    ap.add_argument("--no-count", action="store_true", help="skip the instrumented runs")
    args = ap.parse_args(argv)
    out_path = args.out or RESULTS_DIR / (
        "solvers_fig2_quick.json" if args.quick else "solvers_fig2.json"
    )
    t_start = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t_start:7.1f} s] {msg}", flush=True)

    info = machine_info()
    log(
        f"machine: {info['cpu_model']}, {info['cpu_count']} cores, "
        f"jax {info['versions'].get('jax')}, diffrax {info['versions'].get('diffrax')}"
    )
    full, trunc = plan(args.quick, args.truncated_L)

    records = []
    executables = {}
    for group_name, group in (
        ("full retrieval (250 m)", full),
        (f"truncated retrieval (to {args.truncated_L:g} m)", trunc),
    ):
        log(f"{group_name}:")
        group_recs = []
        for cfg in group:
            rec, exe = measure(cfg, log)
            executables[(cfg.run_name, cfg.label, cfg.rtol)] = exe
            rec["_cfg"] = cfg
            group_recs.append(rec)
        ref = next(r for r in group_recs if r["role"] == "reference")
        for r in group_recs:
            if r is not ref:
                r["errors"] = rel_errors(r, ref)
                r["passes"] = passes(r)
        records += group_recs

    counts = []
    if not args.no_count:
        log("instrumented runs (vector-field counts; not timed):")
        # explicit: check the stages formula on a short run (to 20 km) per solver
        for s in ("Tsit5", "Dopri5", "Dopri8"):
            cfg = Config(s, 1e-6, L_final=20e3)
            c = count_evals(cfg, log)
            c.update(solver=s, rtol=cfg.rtol, run=cfg.run_name)
            c["formula"] = 1 + (EXPLICIT_STAGES[s] - 1) * c["stats"]["num_steps"]
            c["formula_matches"] = c["formula"] == c["counts"].get("f", 0)
            counts.append(c)
        for rec in records:
            cfg = rec["_cfg"]
            if cfg.kind == "explicit" or not cfg.count:
                continue
            c = count_evals(cfg, log)
            c.update(solver=cfg.label, rtol=cfg.rtol, run=cfg.run_name)
            same = c["stats"] == rec["stats"]
            c["same_steps_as_timed_run"] = same
            counts.append(c)
            k = c["counts"]
            rec["vf_evals"] = k.get("f", 0)
            rec["jacobian_evals"] = k.get("f_jvp", 0) + k.get("g_jvp", 0)
            rec["vf_evals_method"] = "counted (instrumented run)" + (
                "" if same else ", step counts differ!"
            )
            if cfg.kind == "imex":
                rec["stiff_part_evals"] = k.get("g", 0)
                rec["vf_evals_method"] += (
                    "; f = full vector field (each explicit-part call = one f + one g), "
                    "jacobian_evals = Jacobians of g only"
                )

    noise = None
    if not args.quick:
        key = ("full", "Dopri8", 1e-6)
        exe, dyn = executables[key]
        t0 = time.perf_counter()
        jax.block_until_ready(exe(dyn))
        again = time.perf_counter() - t0
        first = next(r for r in records if (r["run"], r["solver"], r["rtol"]) == key)["run_s"]
        noise = {
            "config": "full Dopri8 rtol 1e-6",
            "first_run_s": first,
            "rerun_s": again,
            "ratio": again / first,
            "loadavg_1min": os.getloadavg()[0],
        }
        log(f"noise probe: {noise}")

    # Recommendation: cheapest full-run configuration passing the thresholds.
    cands = [r for r in records if r["run"] == "full" and r.get("passes")]
    by_evals = min(cands, key=lambda r: r["vf_evals"]) if cands else None
    by_time = min(cands, key=lambda r: r["run_s"]) if cands else None
    pick = lambda r: None if r is None else {k: r[k] for k in ("solver", "rtol", "atol")}  # noqa: E731

    result = {
        "benchmark": "fig2 retrieval solver comparison (benchmarks/solvers.py)",
        "mode": "quick" if args.quick else "full",
        "machine": info,
        "notes": {
            "timing": "wall clock, sequential in one process; compile_s = trace+lower+XLA "
            "compile; run_s = min over repeats of the compiled executable, "
            "block_until_ready on the outputs",
            "errors": "relative |x - x_ref| / |x_ref| vs Dopri8 rtol 1e-10 on the same run "
            "(full or truncated); tension_floor = min tension below 3 km (full) or "
            "overall min tension (truncated); extrema are sampled at accepted steps "
            "(MonitoredSolver)",
            "atol": "atol = rtol * 1e-2 for every configuration",
            "max_steps": "2,000,000 for every configuration (SolverConfig default 400,000)",
            "implicit_root_finder": "optimistix.Chord (or diffrax.VeryChord where named) "
            "with rtol, atol, norm=state_norm = the step controller's",
            "vf_evals": "explicit: 1 + (stages - 1) x num_steps (checked by eval_counts); "
            "implicit/IMEX: counted on an instrumented rerun; jacobian_evals: "
            "linearisations (each ~28 jvps of the function linearised)",
            "thresholds": {
                "impulse": TOL_IMPULSE,
                "retrieval_time": TOL_TIME,
                "tension_floor": TOL_TENSION,
            },
        },
        "records": records,
        "eval_counts": counts,
        "noise_probe": noise,
        "recommendation": {
            "cheapest_by_vf_evals": pick(by_evals),
            "cheapest_by_run_time": pick(by_time),
        },
        "total_wall_s": time.perf_counter() - t_start,
    }
    out_path.parent.mkdir(parents=True, exist_ok=True)
    for r in records:
        r.pop("_cfg", None)
    out_path.write_text(json.dumps(_clean(result), indent=1, allow_nan=False))

    print()
    print("Relative errors vs Dopri8 rtol 1e-10 on the same run; atol = 1e-2 rtol.")
    print(table(records))
    for c in counts:
        print(
            f"counts {c['run']} {c['solver']} rtol {c['rtol']:.0e}: {c['counts']}"
            + (f"  formula {c['formula']} match={c['formula_matches']}" if "formula" in c else "")
        )
    print(
        f"recommended (cheapest passing, by vf evals): {pick(by_evals)}; "
        f"by run time: {pick(by_time)}"
    )
    print(f"wrote {out_path}  (total {time.perf_counter() - t_start:.0f} s)")


def _clean(o):
    """JSON-ready copy: NaN/inf -> None, numpy scalars -> Python, tuples -> lists."""
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_clean(v) for v in o]
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


if __name__ == "__main__":
    main()
