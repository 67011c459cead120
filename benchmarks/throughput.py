"""Throughput benchmark (issue #4): retrievals per second versus batch size, against scipy.

Run (each scenario writes benchmarks/results/throughput_<scenario>[_<options>][_quick].json):

    python benchmarks/throughput.py --scenario fig4                 # full run
    python benchmarks/throughput.py --scenario fig2,fig4 --quick    # smoke test (~2 min)
    python benchmarks/throughput.py --scenario fig4 --options longitudinal=quasi_static

What is measured, and how (every JAX configuration in its own subprocess, so that its
peak memory is its own max RSS and its device count its own XLA_FLAGS):

1. Batch-size curve (B = 1 .. 4096; `--devices`, default 2 = both cores).  The samples
   are those of the scenario's sweep spec (examples/sweeps/<scenario>-dispersions.toml,
   with `--options` as its [options]), run exactly as a sweep runs a chunk
   (`tether_jax.sweep.batch_runner`: `simulate_batch` per device, one thread per device;
   B = 1 is the unbatched `simulate`).  Full retrievals are too long to repeat for every
   B (Fig. 2 ~174k Dopri8 steps), so each run is a *window* of the retrieval: the same
   compiled program as the sweep, integrated to theta = f x (nominal retrieval angle)
   instead of 1.3 x (the SolverConfig's t1_factor passed as a traced array: one compile
   for every window).  Windows of growing f give (lockstep steps S, wall time) points;
   a straight-line fit wall = fixed + slope x S gives the cost per lockstep step and the
   per-call overhead (saving, histories, transfers).  A full retrieval of a chunk is then
   predicted as fixed + slope x E[max steps over the B members] (members run in lockstep;
   the distribution of steps per retrieval is that of the full retrievals of step 2),
   and retrievals/s = B / that.  Compile time = first call - the faster of the next two
   calls of the same (shortest) window.
2. Ground truth: full retrievals at `--truth-batches` (same subprocess and program as
   the curve), with measured retrievals/s, their steps (the distribution used above) and
   the prediction of step 1 for the same chunk, as a check of the window method.  The
   window method assumes a cost per step that does not change along the retrieval (true
   of the default model, whose vector field evaluates every branch); for a model where it
   does (ModelOptions(longitudinal="quasi_static") runs the full model, then a reduced
   one) use --curve full, which times full retrievals at every batch size.
3. scipy baseline: `benchmarks/numpy_port.py` (the vector field in NumPy) under
   `scipy.integrate.solve_ivp`, DOP853 and Radau, on a theta window [0, f_w x nominal
   angle] of the nominal retrieval (and, with --scipy-full, Fig. 4's full retrieval).
   Tolerances are matched to equal accuracy: the JAX default (Dopri8 rtol 1e-6) and
   scipy at a ladder of rtol (atol = rtol x 1e-2 as in the JAX default) are compared
   with a tight JAX reference (Dopri8 rtol 1e-10, atol 1e-12) on impulses and end
   tensions at the window end; the loosest scipy rtol at least as accurate as the JAX
   default on both is the matched one.  Ratio = JAX per-trajectory throughput (best B,
   and B = 1) / scipy's, on the window and converted to full retrievals (Fig. 2: scipy's
   full-retrieval time estimated as window time x JAX full steps / JAX window steps).
4. FP64 use: flops and transcendentals per vector-field evaluation from XLA's
   cost_analysis of the vmapped vector field (per member), evaluations/s in the solver
   (13 per Dopri8 step, FSAL) and in a vector-field-only loop, against the peak
   cores x GHz x FLOPs/cycle (/proc/cpuinfo: AVX-512 -> 16, AVX2+FMA -> 8 per core
   and cycle, i.e. one FMA port; x2 for two ports).

Timings are wall clock on a shared machine: the load average is recorded per child.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import resource
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS_DIR = HERE / "results"
sys.path.insert(0, str(HERE))

EVALS_PER_STEP = 13  # Dopri8 in diffrax: 14 stages, FSAL (benchmarks/solvers.py)
REF_RTOL, REF_ATOL = 1e-10, 1e-12
F_START = 0.005  # first window: theta = 0.005 x nominal angle
# Steps per full nominal retrieval from docs/performance.md, used only when a run has
# no ground truth (quick mode): Dopri8 rtol 1e-6, accepted + rejected.
DOC_STEPS = {"fig2": 126_495 + 47_591, "fig4": 11_426}
TARGETS = {"fig2": 1_000, "fig4": 10_000}  # retrievals in under TARGET_S
TARGET_S = 600.0
TARGET_RATIO = 200.0

DEFAULTS = {
    "full": dict(
        batches="1,2,4,8,16,32,64,128,256,512,1024,2048,4096",
        member_steps=2.5e5,
        dop_rtols="1e-5,1e-6,1e-7,1e-8,1e-9,1e-10",
        radau_rtols="1e-5,1e-6,1e-7,1e-8",
        scipy_budget=240.0,
        vf_batches="1,16,256,1024,4096",
    ),
    "quick": dict(
        batches="1,8",
        member_steps=4e3,
        dop_rtols="1e-6,1e-8",
        radau_rtols="1e-6",
        scipy_budget=15.0,
        vf_batches="256",
    ),
}
SCENARIO_DEFAULTS = {
    # truth batches (full retrievals), scipy window (fraction of the nominal angle)
    "fig2": {"full": dict(truth="1,8", window=0.5), "quick": dict(truth="", window=0.02)},
    "fig4": {"full": dict(truth="1,64", window=0.6), "quick": dict(truth="", window=0.05)},
}


# ======================================================================================
# Children (one JAX configuration per process)
# ======================================================================================


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def _timed(fn):
    """(result, wall s, process CPU s / wall s) of fn()."""
    c0, t0 = _cpu_s(), time.perf_counter()
    out = fn()
    wall = time.perf_counter() - t0
    return out, wall, (_cpu_s() - c0) / wall


@dataclass(frozen=True)
class WindowedSolverSpec:
    """Stands in for `sweep.SolverSpec` in `sweep.batch_runner`: the same solver settings, with
    t1_factor a traced array, so that every window reuses the sweep's compiled program."""

    spec: object  # sweep.SolverSpec
    t1_factor: float

    def config(self):
        import equinox as eqx
        import jax.numpy as jnp

        cfg = self.spec.config()
        return eqx.tree_at(lambda c: c.t1_factor, cfg, jnp.asarray(self.t1_factor))


def _load_spec(payload):
    from tether_jax import sweep

    return sweep.SweepSpec.from_dict(payload["spec"])


def _batch_runner(spec, batch_size):
    """run(f) -> (num_steps per member (B,), status (B,)) on theta window f; and info."""
    import jax

    import tether_jax as tj
    from tether_jax import sweep

    if batch_size == 1:  # the single-trajectory program (unbatched simulate)
        inputs = sweep.sample_inputs(spec, 0)

        def run(f):
            cfg = WindowedSolverSpec(spec.solver, f).config()
            r = tj.simulate(*inputs, config=cfg)
            return np.atleast_1d(np.asarray(r.stats["num_steps"])), np.atleast_1d(
                np.asarray(r.status)
            )

        return run, {"devices": 1, "rows_computed": 1, "make_batch_s": 0.0}

    devices, size = sweep.devices_for(batch_size)
    t0 = time.perf_counter()
    batch = sweep.make_batch(spec, range(batch_size), size)
    make_s = time.perf_counter() - t0

    def run(f):
        status, _summary, stats = sweep.batch_runner(WindowedSolverSpec(spec.solver, f), devices)(
            *batch.inputs
        )
        return np.asarray(stats["num_steps"])[:batch_size], np.asarray(status)[:batch_size]

    info = {
        "devices": len(devices),
        "rows_computed": size,
        "make_batch_s": make_s,
        "jax_devices": [str(d) for d in jax.local_devices()],
    }
    return run, info


def child_batch(payload) -> dict:
    """Compile, window points, linear fit and (optionally) one full-retrieval chunk."""
    spec = _load_spec(payload)
    B = payload["batch"]
    rss_import = _rss_mb()
    run, info = _batch_runner(spec, B)
    rss_inputs = _rss_mb()
    load = os.getloadavg()[0]

    (_, first_s, _) = _timed(lambda: run(F_START))
    points = []

    def point(f):
        (steps, status), wall, cpu = _timed(lambda: run(f))
        points.append(
            {"f": f, "lockstep_steps": int(steps.max()), "wall_s": wall, "cpu_per_wall": cpu}
        )
        return steps, status, points[-1]

    point(F_START)  # compile time = first call - later calls of the same window; two of
    point(F_START)  # them, since a 2-device first call has been seen to leave one compile
    compile_s = first_s - min(p["wall_s"] for p in points)
    f, f_max = F_START, float(spec.solver.t1_factor)
    full_curve = payload.get("curve") == "full"
    truth = None
    if full_curve:  # the full retrieval is the one long window
        truth = point(f_max)
    else:
        target = max(20, min(2000, int(payload["member_steps"] / B)))
        while points[-1]["lockstep_steps"] < target and f < f_max:
            f = min(2.0 * f, f_max)
            point(f)
        for p in list(points[-2:]):  # repeat the two longest windows (noise: keep the min)
            point(p["f"])
    fit = fit_points(points)
    if payload.get("truth") and not full_curve:
        truth = point(f_max)
        points.pop()  # not part of the fit
    out = {
        "batch": B,
        **info,
        "first_call_s": first_s,
        "compile_s": compile_s,
        "curve": "full" if full_curve else "window",
        "window_points": points,
        **fit,
        "rss_after_import_mb": rss_import,
        "rss_after_inputs_mb": rss_inputs,
        "loadavg_1min_before": load,
    }
    if truth is not None:
        steps, status, last = truth
        out["truth"] = {
            "wall_s": last["wall_s"],
            "cpu_per_wall": last["cpu_per_wall"],
            "retrievals_per_s": B / last["wall_s"],
            "num_steps": steps.tolist(),
            "status": status.tolist(),
            "predicted_wall_s": fit["fixed_s"] + fit["s_per_lockstep_step"] * int(steps.max()),
        }
    out["peak_rss_mb"] = _rss_mb()
    out["loadavg_1min_after"] = os.getloadavg()[0]
    return out


def fit_points(points) -> dict:
    """Least-squares wall = fixed + slope x S over the distinct windows (min wall each)."""
    best: dict[int, dict] = {}
    for p in points:
        s = p["lockstep_steps"]
        if s not in best or p["wall_s"] < best[s]["wall_s"]:
            best[s] = p
    S = np.array(sorted(best), float)
    W = np.array([best[int(s)]["wall_s"] for s in S])
    if len(S) < 2:
        return {
            "fixed_s": 0.0,
            "s_per_lockstep_step": float(W[0] / S[0]),
            "fit_points": 1,
            "cpu_per_wall": points[-1]["cpu_per_wall"],
        }
    slope, fixed = np.polyfit(S, W, 1)
    how = "least squares"
    if not (slope > 0 and fixed > -0.5 * W[-1]):  # a disturbed point: no overhead term
        slope, fixed, how = W[-1] / S[-1], 0.0, "fallback: longest window / its steps"
    longest = max(points, key=lambda p: p["lockstep_steps"])
    return {
        "fixed_s": float(fixed),
        "s_per_lockstep_step": float(slope),
        "fit": how,
        "fit_points": len(S),
        "cpu_per_wall": longest["cpu_per_wall"],
    }


def child_accuracy(payload) -> dict:
    """Nominal retrieval, one device: JAX default vs tight reference on the theta window
    (and the full retrieval if asked); one compile (tolerances and t1 are traced)."""
    import diffrax
    import jax.numpy as jnp

    import tether_jax as tj
    from tether_jax import sweep
    from tether_jax.model import System, outputs

    spec = _load_spec(payload)
    p, sc = sweep.base_inputs(spec)
    s = spec.solver
    sys_ = System(p, sc.control, sc.schedule, sc.options)

    def observables(r):  # model-independent: through the library's own outputs
        theta = r.summary["retrieval_angle_rad"]
        o = outputs(sys_, theta, r.final_state)
        return {
            "impulse": [float(r.summary[f"impulse_{k}_Ns"]) for k in ("alpha", "gamma", "c")],
            "tension": [float(o["tension_shuttle"]), float(o["tension_subsatellite"])],
            "time": float(r.summary["retrieval_time_s"]),
        }

    def cfg(rtol, atol, f):
        return tj.SolverConfig(
            solver=diffrax.Dopri8(),
            rtol=jnp.asarray(rtol),
            atol=jnp.asarray(atol),
            max_steps=2_000_000,
            n_save=s.n_save,
            t1_factor=jnp.asarray(f),
        )

    def one(rtol, atol, f, repeat=False):
        r, wall, _ = _timed(lambda: tj.simulate(p, sc, config=cfg(rtol, atol, f)))
        if repeat:  # time the compiled program
            r, wall, _ = _timed(lambda: tj.simulate(p, sc, config=cfg(rtol, atol, f)))
        js = tj.summary_to_json(r)
        return {
            "rtol": rtol,
            "atol": atol,
            "t1_factor": f,
            "wall_s": wall,
            "status": js["status"],
            "theta_end": float(r.summary["retrieval_angle_rad"]),
            "final_state": np.asarray(r.final_state).tolist(),
            "observables": observables(r),
            "num_steps": int(np.asarray(r.stats["num_steps"])),
            "num_accepted_steps": int(np.asarray(r.stats["num_accepted_steps"])),
            "summary": js,
        }

    fw = payload["window"]
    out = {
        "window": {
            "reference": one(REF_RTOL, REF_ATOL, fw),
            "default": one(s.rtol, s.atol, fw, repeat=True),
        }
    }
    if payload.get("full"):
        f = float(s.t1_factor)
        out["full"] = {
            "reference": one(REF_RTOL, REF_ATOL, f),
            "default": one(s.rtol, s.atol, f, repeat=True),
        }
    out["nominal_theta"] = float(sc.schedule.nominal_theta(p))
    out["peak_rss_mb"] = _rss_mb()
    return out


def child_vf(payload) -> dict:
    """Flops per vector-field evaluation (XLA cost analysis) and the evaluation rate of
    the vector field alone (a jitted loop of `inner` dependent evaluations, vmapped)."""
    import jax
    import jax.numpy as jnp

    from tether_jax import sweep
    from tether_jax.model import System, initial_state, vector_field

    spec = _load_spec(payload)
    p, sc = sweep.base_inputs(spec)
    sys_ = System(p, sc.control, sc.schedule, sc.options)
    y0 = initial_state(sc.q0, sc.qd0)
    inner = 50
    out = {"inner_evals_per_call": inner, "batches": []}
    for B in payload["vf_batches"]:
        # states spread over the retrieval (eta from 0 to ln(250/1e5)) and the orbit
        ys = jnp.tile(y0, (B, 1)).at[:, 16].set(jnp.linspace(0.0, -5.99, B))
        ths = jnp.linspace(0.0, 20.0, B)
        vf = jax.vmap(vector_field, in_axes=(0, 0, None))

        def loop(ths, ys, sys_):
            body = lambda i, y: y + 1e-9 * vf(ths, y, sys_)  # noqa: E731
            return jax.lax.fori_loop(0, inner, body, ys)

        ca = jax.jit(vf).lower(ths, ys, sys_).compile().cost_analysis()
        ca = ca[0] if isinstance(ca, list) else ca
        f = jax.jit(loop)
        jax.block_until_ready(f(ths, ys, sys_))
        n = max(3, int(2e5 / (B * inner)))
        _, wall, cpu = _timed(lambda: [jax.block_until_ready(f(ths, ys, sys_)) for _ in range(n)])
        evals = n * inner * B
        out["batches"].append(
            {
                "batch": B,
                "flops_per_eval": ca.get("flops", float("nan")) / B,
                "transcendentals_per_eval": ca.get("transcendentals", float("nan")) / B,
                "bytes_accessed_per_eval": ca.get("bytes accessed", float("nan")) / B,
                "evals_per_s": evals / wall,
                "ns_per_eval": wall / evals * 1e9,
                "cpu_per_wall": cpu,
            }
        )
    out["peak_rss_mb"] = _rss_mb()
    return out


CHILDREN = {"batch": child_batch, "accuracy": child_accuracy, "vf": child_vf}


def run_child(mode, payload, devices=1, log=print) -> dict:
    """Run one child in a fresh interpreter with `devices` CPU devices; its JSON result."""
    env = {
        **os.environ,
        "JAX_PLATFORMS": "cpu",
        "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}",
    }
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", mode, json.dumps(payload)]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    if r.returncode:
        log(f"child {mode} failed:\n{r.stderr[-3000:]}")
        raise RuntimeError(f"child {mode} failed (rc {r.returncode})")
    res = json.loads(r.stdout.strip().splitlines()[-1])
    res["process_wall_s"] = time.perf_counter() - t0
    return res


# ======================================================================================
# scipy baseline (in the parent, after the children: nothing else runs meanwhile)
# ======================================================================================


class BudgetExceeded(Exception):
    """Raised from the vector field when a solve runs past its wall-clock budget."""


def scipy_solve(port, y0, theta_end, method, rtol, budget_s) -> dict:
    """solve_ivp on [0, theta_end]; a solve past budget_s stops with its time so far and
    the angle reached (timing then a lower bound)."""
    from scipy.integrate import solve_ivp

    deadline = time.perf_counter() + budget_s
    reached = [0.0]

    def fun(t, y):
        if time.perf_counter() > deadline:
            raise BudgetExceeded
        reached[0] = max(reached[0], t)
        return port(t, y)

    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    try:
        sol = solve_ivp(fun, (0.0, theta_end), y0, method=method, rtol=rtol, atol=rtol * 1e-2)
    except BudgetExceeded:
        return {
            "method": method,
            "rtol": rtol,
            "atol": rtol * 1e-2,
            "completed": False,
            "wall_s": time.perf_counter() - t0,
            "theta_reached": reached[0],
            "loadavg_1min_before": load,
        }
    return {
        "method": method,
        "rtol": rtol,
        "atol": rtol * 1e-2,
        "completed": sol.status == 0,
        "message": sol.message,
        "wall_s": time.perf_counter() - t0,
        "theta_reached": float(sol.t[-1]),
        "steps": len(sol.t) - 1,
        "nfev": int(sol.nfev),
        "njev": int(sol.njev),
        "nlu": int(sol.nlu),
        "final_state": sol.y[:, -1].tolist(),
        "loadavg_1min_before": load,
    }


def port_observables(port, y) -> dict:
    """Impulses per thruster, end tensions and elapsed time of a (full-model) state."""
    from numpy_port import end_tensions

    return {
        "impulse": [float(v) for v in y[18:21]],
        "tension": [float(v) for v in end_tensions(port.params, y)],
        "time": float(y[17]),
    }


def accuracy_errors(obs, ref) -> dict:
    """Relative errors at the window end: the worst impulse (each thruster with a non-zero
    reference, and the total), the worse of the two end tensions, the elapsed time."""
    imp = np.append(obs["impulse"], np.sum(obs["impulse"]))
    imp_ref = np.append(ref["impulse"], np.sum(ref["impulse"]))
    used = np.abs(imp_ref) > 1e-9
    rel = lambda a, b: np.abs(np.asarray(a) - b) / np.abs(np.asarray(b))  # noqa: E731
    return {
        "impulse": float(rel(imp[used], imp_ref[used]).max()) if used.any() else None,
        "tension": float(rel(obs["tension"], ref["tension"]).max()),
        "time": float(rel(obs["time"], ref["time"])),
    }


def as_accurate(err, target, floor=1e-12) -> bool:
    """err at least as accurate as target on impulse and tension."""
    for k in ("impulse", "tension"):
        if err[k] is not None and err[k] > max(target[k] or 0.0, floor):
            return False
    return True


def scipy_ladder(port, y0, theta_end, method, rtols, ref_obs, target, budget, log):
    """solve_ivp at decreasing rtol until as accurate as the JAX default; all records."""
    records = []
    for rtol in rtols:
        rec = scipy_solve(port, y0, theta_end, method, rtol, budget)
        if rec["completed"]:
            rec["observables"] = port_observables(port, np.asarray(rec["final_state"]))
            rec["errors"] = accuracy_errors(rec["observables"], ref_obs)
            rec["as_accurate_as_jax_default"] = as_accurate(rec["errors"], target)
        records.append(rec)
        log(f"  scipy {method:6s} rtol {rtol:.0e}: " + _scipy_line(rec))
        if not rec["completed"] or rec["as_accurate_as_jax_default"]:
            break
    return records


def _scipy_line(rec) -> str:
    if not rec["completed"]:
        return f"stopped after {rec['wall_s']:.0f} s at theta {rec['theta_reached']:.3f} (budget)"
    e = rec["errors"]
    imp = "n/a" if e["impulse"] is None else f"{e['impulse']:.1e}"
    return (
        f"{rec['wall_s']:7.2f} s, {rec['steps']} steps, {rec['nfev']} f-evals, "
        f"err impulse {imp} tension {e['tension']:.1e}"
        + (" <- matched" if rec["as_accurate_as_jax_default"] else "")
    )


def matched(records):
    """The matched record of a ladder (None if no rung reached the JAX accuracy)."""
    ok = [r for r in records if r.get("as_accurate_as_jax_default")]
    return ok[0] if ok else None


def run_scipy(spec_dict, acc, args, log) -> dict:
    """The scipy baseline on the window (and Fig. 4's full retrieval with --scipy-full)."""
    from numpy_port import NumpyVectorField

    import tether_jax.model as tsys
    from tether_jax import sweep

    spec = sweep.SweepSpec.from_dict({**spec_dict, "options": {}})  # port: default model
    p, sc = sweep.base_inputs(spec)
    port = NumpyVectorField.from_tether(p, sc)
    y0 = np.asarray(tsys.initial_state(sc.q0, sc.qd0))
    out = {"model": "default ModelOptions (numpy_port implements only the default model)"}
    parts = [("window", acc["window"])] + ([("full", acc["full"])] if "full" in acc else [])
    for name, jax_runs in parts:
        ref, dflt = jax_runs["reference"], jax_runs["default"]
        theta_end = dflt["theta_end"]
        if name == "full" and abs(ref["theta_end"] - theta_end) > 1e-9 * theta_end:
            log(
                f"  note: reference ends at theta {ref['theta_end']:.6f}, default at "
                f"{theta_end:.6f}; errors compare states at the two ends"
            )
        target = accuracy_errors(dflt["observables"], ref["observables"])
        log(
            f"scipy on the {name} (theta 0 -> {theta_end:.4f}): JAX default error impulse "
            f"{target['impulse']}, tension {target['tension']:.1e}; JAX B=1 "
            f"{dflt['wall_s']:.3f} s, {dflt['num_steps']} steps"
        )
        methods = [("DOP853", args.dop_rtols)]
        if name == "window":
            methods.append(("Radau", args.radau_rtols))
        res = {"theta_end": theta_end, "jax_default_errors": target, "methods": {}}
        for method, rtols in methods:
            if name == "full":  # only the matched tolerance of the window
                m = matched(out["window"]["methods"]["DOP853"]["ladder"])
                rtols = [m["rtol"]] if m else rtols[-1:]
            ladder = scipy_ladder(
                port,
                y0,
                theta_end,
                method,
                rtols,
                ref["observables"],
                target,
                args.scipy_budget,
                log,
            )
            res["methods"][method] = {"ladder": ladder, "matched": matched(ladder)}
        out[name] = res
    return out


# ======================================================================================
# Machine, derived quantities, report
# ======================================================================================


def fp64_peak() -> dict:
    """cores x GHz x DP FLOPs/cycle from /proc/cpuinfo (one FMA port assumed)."""
    flags, mhz = set(), None
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags") and not flags:
                flags = set(line.split(":", 1)[1].split())
            if line.startswith("cpu MHz") and mhz is None:
                mhz = float(line.split(":", 1)[1])
    if "avx512f" in flags:
        per_cycle, isa = 16, "avx512f (8 doubles x FMA)"
    elif "avx2" in flags and "fma" in flags:
        per_cycle, isa = 8, "avx2+fma (4 doubles x FMA)"
    else:
        per_cycle, isa = 4, "sse2 (2 doubles x (mul+add))"
    cores = len(os.sched_getaffinity(0))
    ghz = (mhz or float("nan")) / 1e3
    return {
        "cores": cores,
        "ghz": ghz,
        "flops_per_cycle_per_core": per_cycle,
        "isa": isa,
        "peak_gflops": cores * ghz * per_cycle,
        "peak_gflops_two_fma_ports": 2 * cores * ghz * per_cycle,
        "note": "cpu MHz of /proc/cpuinfo (nominal under a hypervisor); one FMA port "
        "per core assumed, the two-port figure is an upper bound",
    }


def expected_max(steps, n) -> float:
    """E[max of n draws] from the empirical distribution `steps` (with replacement); for
    n beyond the sample this is at most the sample maximum, i.e. a lower bound."""
    s = np.sort(np.asarray(steps, float))
    cdf = np.arange(len(s) + 1) / len(s)  # P(draw <= s_k) = k / len
    return float(np.sum(s * (cdf[1:] ** n - cdf[:-1] ** n)))


def step_distribution(records, scenario):
    """Steps per full retrieval from the ground truth (largest truth batch), else docs."""
    truths = [r for r in records if "truth" in r]
    if not truths:
        return [DOC_STEPS[scenario]], "docs/performance.md nominal (no ground truth in run)"
    best = max(truths, key=lambda r: r["batch"])
    return best["truth"]["num_steps"], f"ground truth, {best['batch']} dispersed samples"


def derive(records, steps, scenario) -> None:
    """Per record: member-steps/s, predicted full-retrieval chunk time, retrievals/s."""
    for r in records:
        slope, B = r["s_per_lockstep_step"], r["batch"]
        emax = expected_max(steps, B)
        chunk_s = max(r["fixed_s"], 0.0) + slope * emax
        r["member_steps_per_s"] = B / slope
        r["vf_evals_per_s"] = EVALS_PER_STEP * B / slope
        r["predicted"] = {
            "expected_lockstep_steps": emax,
            "chunk_s": chunk_s,
            "retrievals_per_s": B / chunk_s,
        }
        n = TARGETS[scenario]
        r["predicted"][f"time_for_{n}_s"] = r["compile_s"] + math.ceil(n / B) * chunk_s


def fp64_use(records, vf, peak) -> dict:
    flops = max(vf["batches"], key=lambda b: b["batch"])["flops_per_eval"]
    best = max(records, key=lambda r: r["vf_evals_per_s"])
    solver_gflops = best["vf_evals_per_s"] * flops / 1e9
    vf_best = max(vf["batches"], key=lambda b: b["evals_per_s"])
    vf_gflops = vf_best["evals_per_s"] * flops / 1e9
    per_core_vf_ns = vf_best["ns_per_eval"]
    step_ns_per_member = 1e9 / best["member_steps_per_s"] * best["devices"]
    return {
        "flops_per_eval": flops,
        "transcendentals_per_eval": vf_best["transcendentals_per_eval"],
        "in_solver": {
            "batch": best["batch"],
            "devices": best["devices"],
            "vf_evals_per_s": best["vf_evals_per_s"],
            "gflops": solver_gflops,
            "fraction_of_peak": solver_gflops / peak["peak_gflops"],
            "gflops_per_cpu_second": solver_gflops / best["cpu_per_wall"],
        },
        "vf_only_one_device": {
            "batch": vf_best["batch"],
            "evals_per_s": vf_best["evals_per_s"],
            "gflops": vf_gflops,
            "gflops_per_cpu_second": vf_gflops / vf_best["cpu_per_wall"],
            "fraction_of_one_core_peak": vf_gflops / (peak["peak_gflops"] / peak["cores"]),
        },
        "vf_share_of_step_time": EVALS_PER_STEP * per_core_vf_ns / step_ns_per_member,
        "per_cpu_second": "GFLOP per second of process CPU time: on a shared machine a "
        "child may get less than its cores; peak per core = peak / cores",
        "note": "flops = XLA cost_analysis of the vmapped vector field per member (the "
        "jacfwd mass matrix and the unrolled solve included; transcendentals "
        "counted apart, not as flops); in-solver rate = 13 evaluations per "
        "lockstep step x member-steps/s; vf_share = 13 x vf-only time per eval "
        "(one core) / step time per member per core",
    }


def options_accuracy(spec, acc, args, log) -> dict:
    """The --options model on the same window: its own integration error (vs its tight
    reference) and its deviation from the default model's reference (model + integration
    error; a model's own `outputs` give its tensions, e.g. the mean ones of the
    quasi-static model)."""
    mine = run_child("accuracy", {"spec": spec, "window": args.window_v, "full": False}, 1, log)
    w, full_ref = mine["window"], acc["window"]["reference"]["observables"]
    mine["integration_errors"] = accuracy_errors(
        w["default"]["observables"], w["reference"]["observables"]
    )
    mine["errors_vs_default_model_reference"] = accuracy_errors(
        w["default"]["observables"], full_ref
    )
    log(
        f"options {spec['options']}: window {w['default']['num_steps']} steps (default model "
        f"{acc['window']['default']['num_steps']}); errors vs the default model's reference "
        f"{mine.get('errors_vs_default_model_reference')}"
    )
    return mine


def ratios(records, acc, sc_res, scenario, steps) -> dict:
    """JAX / scipy per-trajectory throughput, on the window and for full retrievals."""
    out = {}
    win = acc["window"]["default"]
    best = max(records, key=lambda r: r["member_steps_per_s"])
    single = next((r for r in records if r["batch"] == 1), None)

    def jax_window_s(r):  # per trajectory, nominal window steps, this record's cost
        return (max(r["fixed_s"], 0.0) + r["s_per_lockstep_step"] * win["num_steps"]) / r["batch"]

    full_steps = acc["full"]["default"]["num_steps"] if "full" in acc else float(np.mean(steps))
    for method, m in sc_res["window"]["methods"].items():
        rec = m["matched"] or (m["ladder"][-1] if m["ladder"] else None)
        if rec is None:
            continue
        sp = rec["wall_s"]
        lower = not rec.get("completed") or m["matched"] is None
        d = {
            "scipy_rtol": rec["rtol"],
            "scipy_window_s": sp,
            "scipy_matched": m["matched"] is not None,
            "scipy_time_is_lower_bound": not rec.get("completed", False),
            "vs_best_batch": {
                "batch": best["batch"],
                "devices": best["devices"],
                "ratio": sp / jax_window_s(best),
            },
        }
        if single:
            d["vs_batch_1"] = sp / jax_window_s(single)
        # full retrievals: scipy measured (full part) or scaled by JAX's step ratio
        full = sc_res.get("full", {}).get("methods", {}).get(method)
        if full and full["ladder"] and full["ladder"][-1].get("completed"):
            scipy_full_s, how = full["ladder"][-1]["wall_s"], "measured (nominal full retrieval)"
        else:
            scipy_full_s = sp * full_steps / win["num_steps"]
            how = "estimated: window time x JAX full steps / JAX window steps"
        d["scipy_full_retrieval_s"] = scipy_full_s
        d["scipy_full_how"] = how
        d["scipy_retrievals_per_s"] = 1.0 / scipy_full_s
        rps = max(r["predicted"]["retrievals_per_s"] for r in records)
        d["full_ratio_best_batch"] = rps * scipy_full_s
        d["full_ratio_vs_two_scipy_processes"] = rps * scipy_full_s / 2.0
        d["lower_bound"] = lower
        out[method] = d
    return out


def targets(records, ratio, scenario) -> dict:
    n = TARGETS[scenario]
    best = min(records, key=lambda r: r["predicted"][f"time_for_{n}_s"])
    t = best["predicted"][f"time_for_{n}_s"]
    dop = ratio.get("DOP853", {})
    r = dop.get("full_ratio_best_batch")
    return {
        f"{n}_retrievals_s": t,
        "best_batch": best["batch"],
        "devices": best["devices"],
        "met_time": t <= TARGET_S,
        "speedup_needed_for_time": t / TARGET_S,
        "ratio_vs_dop853": r,
        "met_ratio": None if r is None else r >= TARGET_RATIO,
        "speedup_needed_for_ratio": None if r is None else TARGET_RATIO / r,
    }


def print_table(records, log) -> None:
    log(
        f"{'dev':>3s} {'B':>5s} {'rows':>5s} {'compile':>7s} {'fixed':>6s} {'ms/step':>8s} "
        f"{'us/mem-step':>11s} {'ret/s':>7s} {'cpu/wall':>8s} {'RSS MB':>7s} {'truth ret/s':>11s}"
        f" {'pred/meas':>9s}"
    )
    for r in sorted(records, key=lambda r: (r["devices"], r["batch"])):
        t = r.get("truth")
        tr = ""
        if t:
            tr = f"{t['retrievals_per_s']:11.3f} {t['predicted_wall_s'] / t['wall_s']:9.2f}"
        log(
            f"{r['devices']:3d} {r['batch']:5d} {r['rows_computed']:5d} {r['compile_s']:7.1f} "
            f"{r['fixed_s']:6.3f} {r['s_per_lockstep_step'] * 1e3:8.3f} "
            f"{1e6 / r['member_steps_per_s']:11.2f} {r['predicted']['retrievals_per_s']:7.3f} "
            f"{r['cpu_per_wall']:8.2f} {r['peak_rss_mb']:7.0f} {tr}"
        )


# ======================================================================================
# Main
# ======================================================================================


def parse_options(items) -> dict:
    """KEY=VALUE strings -> ModelOptions kwargs (true/false, int, float, else str)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise SystemExit(f"--options expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        low = v.lower()
        if low in ("true", "false"):
            out[k] = low == "true"
        elif re.fullmatch(r"[-+]?\d+", v):
            out[k] = int(v)
        else:
            try:
                out[k] = float(v)
            except ValueError:
                out[k] = v
    return out


def _ints(s) -> list[int]:
    return [int(x) for x in str(s).split(",") if x.strip()]


def _floats(s) -> list[float]:
    return [float(x) for x in str(s).split(",") if x.strip()]


def build_parser():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="fig4", help="fig2, fig4 or fig2,fig4")
    ap.add_argument("--quick", action="store_true", help="small sizes: a smoke test")
    ap.add_argument("--batches", default=None, help="batch sizes, e.g. 1,4,16,...,4096")
    ap.add_argument("--devices", default="2", help="CPU device counts to run, e.g. 1,2")
    ap.add_argument("--truth-batches", default=None, help="batch sizes run in full too")
    ap.add_argument(
        "--curve",
        choices=("window", "full"),
        default="window",
        help="window: theta windows + fit (default); full: time full retrievals at every "
        "batch size (for models whose cost per step changes along the retrieval, e.g. the "
        "two-phase quasi-static one)",
    )
    ap.add_argument(
        "--options",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="tether_jax.ModelOptions fields, e.g. longitudinal=quasi_static",
    )
    ap.add_argument(
        "--spec",
        default=None,
        help="sweep spec (default: examples/sweeps/<scenario>-dispersions.toml)",
    )
    ap.add_argument(
        "--member-steps",
        type=float,
        default=None,
        help="member-steps per window point (sets window lengths)",
    )
    ap.add_argument(
        "--scipy-window",
        type=float,
        default=None,
        help="scipy/accuracy window as a fraction of the nominal angle",
    )
    ap.add_argument(
        "--scipy-full",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also a full scipy DOP853 retrieval (default: fig4 in full mode)",
    )
    ap.add_argument("--dop-rtols", default=None, help="DOP853 rtol ladder")
    ap.add_argument("--radau-rtols", default=None, help="Radau rtol ladder")
    ap.add_argument("--scipy-budget", type=float, default=None, help="s per scipy solve")
    ap.add_argument("--no-scipy", action="store_true", help="skip the scipy baseline")
    ap.add_argument("--out", default=None, help="JSON path (one scenario only)")
    ap.add_argument("--child", nargs=2, metavar=("MODE", "PAYLOAD"), help=argparse.SUPPRESS)
    return ap


def resolve_args(args, scenario):
    mode = "quick" if args.quick else "full"
    d, sd = DEFAULTS[mode], SCENARIO_DEFAULTS[scenario][mode]
    pick = lambda v, dflt: dflt if v is None else v  # noqa: E731
    args.batches_l = _ints(pick(args.batches, d["batches"]))
    args.devices_l = _ints(args.devices)
    args.truth_l = _ints(pick(args.truth_batches, sd["truth"]))
    args.member_steps_v = pick(args.member_steps, d["member_steps"])
    args.window_v = pick(args.scipy_window, sd["window"])
    args.scipy_full_v = pick(args.scipy_full, scenario == "fig4" and not args.quick)
    args.dop_rtols = _floats(pick(args.dop_rtols_in, d["dop_rtols"]))
    args.radau_rtols = _floats(pick(args.radau_rtols_in, d["radau_rtols"]))
    args.scipy_budget = pick(args.scipy_budget_in, d["scipy_budget"])
    args.vf_batches = _ints(d["vf_batches"])
    return args


def spec_dict(args, scenario, options) -> dict:
    import tomllib

    default = ROOT / "examples/sweeps" / f"{scenario}-dispersions.toml"
    path = Path(args.spec).resolve() if args.spec else default
    d = tomllib.loads(path.read_text())
    if d.get("scenario") != scenario:
        raise SystemExit(f"{path}: scenario {d.get('scenario')!r} != {scenario!r}")
    d["options"] = {**d.get("options", {}), **options}
    from tether_jax import sweep

    return sweep.SweepSpec.from_dict(d, str(path)).to_dict(), str(path.relative_to(ROOT))


def out_path(args, scenario, options) -> Path:
    if args.out:
        return Path(args.out)
    tag = "".join(f"_{k}-{v}" for k, v in sorted(options.items()))
    return RESULTS_DIR / f"throughput_{scenario}{tag}{'_quick' if args.quick else ''}.json"


def run_scenario(args, scenario, options) -> dict:
    from solvers import _clean, machine_info

    t_start = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t_start:7.1f} s] {msg}", flush=True)

    args = resolve_args(args, scenario)
    spec, spec_path = spec_dict(args, scenario, options)
    info, peak = machine_info(), fp64_peak()
    log(
        f"{scenario} ({spec_path}, options {options or 'default'}): {info['cpu_model']}, "
        f"{peak['cores']} cores, {peak['ghz']:.2f} GHz, {peak['isa']}, "
        f"jax {info['versions'].get('jax')}, load {os.getloadavg()[0]:.2f}"
    )

    vf = run_child("vf", {"spec": spec, "vf_batches": args.vf_batches}, 1, log)
    for b in vf["batches"]:
        log(
            f"vf only, 1 device, B={b['batch']:5d}: {b['ns_per_eval']:8.0f} ns/eval, "
            f"{b['flops_per_eval']:.0f} flops + {b['transcendentals_per_eval']:.0f} "
            f"transcendentals per eval, cpu/wall {b['cpu_per_wall']:.2f}"
        )

    records = []
    for D in args.devices_l:
        for B in args.batches_l:
            if B == 1 and D != args.devices_l[0]:
                continue  # B = 1 is the unbatched single-device program
            payload = {
                "spec": spec,
                "batch": B,
                "member_steps": args.member_steps_v,
                "curve": args.curve,
                "truth": B in args.truth_l and D == max(args.devices_l),
            }
            r = run_child("batch", payload, 1 if B == 1 else D, log)
            records.append(r)
            t = r.get("truth")
            log(
                f"{r['devices']} dev B={B:5d} ({r['rows_computed']} rows): compile "
                f"{r['compile_s']:5.1f} s, {r['s_per_lockstep_step'] * 1e3:8.3f} ms/step "
                f"(+{r['fixed_s']:.3f} s), {B / r['s_per_lockstep_step']:9.0f} member-steps/s, "
                f"cpu/wall {r['cpu_per_wall']:.2f}, peak RSS {r['peak_rss_mb']:.0f} MB"
                + (
                    f"; full: {t['wall_s']:.2f} s = {t['retrievals_per_s']:.3f} ret/s, "
                    f"steps {min(t['num_steps'])}-{max(t['num_steps'])}"
                    if t
                    else ""
                )
            )

    steps, steps_source = step_distribution(records, scenario)
    derive(records, steps, scenario)
    fp64 = fp64_use(records, vf, peak)

    acc = sc_res = ratio = None
    if not args.no_scipy:
        base_spec = {**spec, "options": {}}
        acc = run_child(
            "accuracy",
            {"spec": base_spec, "window": args.window_v, "full": args.scipy_full_v},
            1,
            log,
        )
        if options:
            acc["with_options"] = options_accuracy(spec, acc, args, log)
        sc_res = run_scipy(spec, acc, args, log)
        ratio = ratios(records, acc, sc_res, scenario, steps)

    print_table(records, log)
    tg = targets(records, ratio or {}, scenario)
    log(f"steps per full retrieval ({steps_source}): mean {np.mean(steps):.0f}, max {max(steps)}")
    log(
        f"FP64: {fp64['flops_per_eval']:.0f} flops/eval; in solver "
        f"{fp64['in_solver']['gflops']:.2f} GFLOP/s = "
        f"{100 * fp64['in_solver']['fraction_of_peak']:.1f} % of {peak['peak_gflops']:.0f} "
        f"GFLOP/s; vf alone {fp64['vf_only_one_device']['gflops']:.2f} GFLOP/s/core = "
        f"{100 * fp64['vf_only_one_device']['fraction_of_one_core_peak']:.1f} % of a core; "
        f"vf share of step time {100 * fp64['vf_share_of_step_time']:.0f} %"
    )
    for method, d in (ratio or {}).items():
        log(
            f"ratio vs scipy {method} (rtol {d['scipy_rtol']:.0e}"
            f"{'' if d['scipy_matched'] else ', NOT matched'}): window "
            f"{d['vs_best_batch']['ratio']:.0f}x at B={d['vs_best_batch']['batch']}"
            + (f", {d['vs_batch_1']:.1f}x at B=1" if "vs_batch_1" in d else "")
            + f"; full retrievals {d['full_ratio_best_batch']:.0f}x ({d['scipy_full_how']})"
        )
    n = TARGETS[scenario]
    log(
        f"targets: {n} retrievals in {tg[f'{n}_retrievals_s']:.0f} s (B={tg['best_batch']}, "
        f"{tg['devices']} dev; target {TARGET_S:.0f} s -> x{tg['speedup_needed_for_time']:.2f}"
        f" needed); ratio {tg['ratio_vs_dop853']} (target {TARGET_RATIO:.0f})"
    )

    return _clean(
        {
            "benchmark": "retrieval throughput vs batch size, and scipy baseline "
            "(benchmarks/throughput.py, issue #4)",
            "scenario": scenario,
            "mode": "quick" if args.quick else "full",
            "options": options,
            "spec": spec_path,
            "machine": {**info, "fp64_peak": peak},
            "command": " ".join([Path(sys.executable).name] + sys.argv),
            "method": {
                "curve": args.curve
                + (
                    ": theta windows of the sweep's program (t1_factor "
                    "traced), fit wall = fixed + slope x lockstep steps; full chunk predicted "
                    "as fixed + slope x E[max steps of B members]; retrievals/s = B / that"
                    if args.curve == "window"
                    else ": full retrievals timed at every B "
                    "(fit through them; prediction = E[max steps] x their cost per step)"
                ),
                "steps_per_retrieval": {"source": steps_source, "values": steps},
                "compile": "first call - min of the next two calls of the same window (several "
                "devices: one compile per device, in parallel threads)",
                "memory": "peak RSS (ru_maxrss) of each configuration's own process",
                "cpu_per_wall": "process CPU time / wall time of the longest window "
                "(2 = both cores)",
                "scipy": "numpy_port under solve_ivp on the nominal window; matched = loosest rtol "
                "with impulse and tension errors <= the JAX default's (vs Dopri8 rtol 1e-10)",
            },
            "records": records,
            "vf": vf,
            "fp64": fp64,
            "accuracy": acc,
            "scipy": sc_res,
            "ratios": ratio,
            "targets": tg,
            "total_wall_s": time.perf_counter() - t_start,
        }
    )


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.child:
        mode, payload = args.child
        print(json.dumps(CHILDREN[mode](json.loads(payload))))
        return 0
    args.dop_rtols_in, args.radau_rtols_in = args.dop_rtols, args.radau_rtols
    args.scipy_budget_in = args.scipy_budget
    options = parse_options(args.options)
    scenarios = [s.strip() for s in args.scenario.split(",") if s.strip()]
    if args.out and len(scenarios) > 1:
        raise SystemExit("--out needs a single --scenario")
    for sc in scenarios:
        if sc not in TARGETS:
            raise SystemExit(f"unknown scenario {sc!r}: fig2 or fig4")
        result = run_scenario(argparse.Namespace(**vars(args)), sc, options)
        path = out_path(args, sc, options)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=1, allow_nan=False))
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
