"""Where a retrieval step spends its time: each stage, per member, at several batch sizes.

    python benchmarks/profile_step.py [--batches 16 256 4096] [--scenario fig4]
    python benchmarks/profile_step.py --table      # the table of docs/performance.md

Every stage is timed *inside* a compiled loop, as the solver runs it: a `fori_loop` of
n iterations whose body applies the vmapped stage to a batch of states near a Fig. 4
retrieval at 5 km (thrusters firing) and feeds the result back into the states (a data
dependence, so XLA can neither hoist nor drop the stage).  Per member = (loop time -
empty-loop time) / n / batch; the minimum over `--reps` runs (this machine is noisy).
Timing each stage as its own jitted call instead would add the ~10-50 us of a dispatch
per call, more than the stage itself at small batches.  Stages (per evaluation):

* `thrusts`       context (orbit, groups, eta' of the schedule) and the thrust laws with
                  saturation (Eqs. 13, 15, 16);
* `drag`          the aerodynamic generalized forces (atmosphere, relative wind);
* `residual`      one evaluation of the A1-A8 residual;
* `accel_solve`   the acceleration solve as the model runs it: the residual at q'' = 0,
                  the mass matrix's entries in closed form (`model.acceleration_system`),
                  the Schur-complement solve on them (`model.solve_arrow_entries`);
* `accel_tangents` the same by the former path, for the ratio in one run: the arrow mass
                  matrix from 4 forward-mode tangents (`model.solve_affine_arrow`);
* `accel_dense`   the path before that: 8 tangents and the unrolled dense elimination
                  (`model.mass_and_bias`, `solve_unrolled`);
* `vector_field`  the whole vector field (all of the above, as the solver calls it);
* `rk_stages`     the solver's own stage arithmetic: one step of the package's Dopri8
                  (`solve.LoopedDopri8`) with a trivial vector field (f = -y) on the
                  solver's state (model state and monitors);
* `rk_diffrax`    the same with diffrax's own `Dopri8` step (the former default);
* `controller`    the error norm and the PID step-size controller;
* `monitors`      the monitored quantities at one state (the solver takes 4 per step);
* `events`        the terminal event conditions (final length, slack) at one state;
* `step`          one whole step of the real solve (`tether_jax.solve.solve`, vmapped,
                  default `SolverConfig`): `--steps` steps from the start of the
                  retrieval, time / accepted-and-rejected steps;
* `step_diffrax`  the same with `solver=diffrax.Dopri8()`.

For each stage the compiled loop body is counted: XLA fusions and other operations
executed per iteration (nested loops times their trip count, the larger branch of a
conditional), and XLA's cost analysis (flops, transcendentals) per member where the
backend reports it.  Results: benchmarks/results/profile_step_jax-<version>.json.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, machine_info, write_result  # noqa: E402

STAGES = (
    "thrusts",
    "drag",
    "residual",
    "accel_solve",
    "accel_tangents",
    "accel_dense",
    "vector_field",
    "rk_stages",
    "rk_diffrax",
    "controller",
    "monitors",
    "events",
    "step",
    "step_diffrax",
)
LOOP_TARGET_S = 0.25  # aim of one timed loop
_SKIP = ("parameter", "get-tuple-element", "tuple", "constant", "bitcast", "after-all")


# ---- what XLA runs per iteration ------------------------------------------------------


def _computations(text: str):
    comps, entry, cur = {}, None, None
    for line in text.splitlines():
        m = re.match(r"^(ENTRY )?%?([\w.\-]+) \(.*\{\s*$", line)
        if m:
            cur = m.group(2)
            comps[cur] = []
            if m.group(1):
                entry = cur
        elif line.startswith("}"):
            cur = None
        elif cur is not None and " = " in line:
            comps[cur].append(line.strip())
    return comps, entry


def _op(line: str) -> str:
    m = re.search(r"\s([a-z][a-z0-9\-]*)\(", line.split(" = ", 1)[1])
    return m.group(1) if m else ""


def _count(name: str, comps: dict) -> tuple[int, int, bool]:
    """(fusions, other ops, exact) executed by one run of computation `name`."""
    fus = other = 0
    exact = True
    for ln in comps.get(name, []):
        op = _op(ln)
        if op == "fusion":
            fus += 1
        elif op == "while":
            body = re.search(r"body=%?([\w.\-]+)", ln).group(1)
            cond = re.search(r"condition=%?([\w.\-]+)", ln).group(1)
            trip = re.search(r'"known_trip_count":\{"n":"(\d+)"', ln)
            n = int(trip.group(1)) if trip else 1
            exact &= trip is not None
            for sub in (body, cond):
                f, o, e = _count(sub, comps)
                fus, other, exact = fus + n * f, other + n * o, exact and e
            other += 1
        elif op == "conditional":
            names = re.findall(
                r"%?([\w.\-]+)",
                (
                    re.search(r"branch_computations=\{([^}]*)\}", ln)
                    or re.search(r"true_computation=(\S+)", ln)
                ).group(1),
            )
            best = max((_count(b, comps) for b in names), key=lambda c: c[0] + c[1])
            fus, other, exact = fus + best[0], other + best[1] + 1, exact and best[2]
        elif op == "call":
            f, o, e = _count(re.search(r"to_apply=%?([\w.\-]+)", ln).group(1), comps)
            fus, other, exact = fus + f, other + o, exact and e
        elif op and op not in _SKIP:
            other += 1
    return fus, other, exact


def loop_body_counts(compiled, whole_program: bool = False) -> dict:
    """Fusions and other ops of one iteration of the timing loop (the entry's while body),
    or, with `whole_program`, of one run of the entry (loops of unknown trip count once:
    one solver step, plus the set-up)."""
    comps, entry = _computations(compiled.as_text())
    target = entry
    if not whole_program:
        for ln in comps[entry]:
            if _op(ln) == "while":
                target = re.search(r"body=%?([\w.\-]+)", ln).group(1)
    fus, other, exact = _count(target, comps)
    return {"fusions": fus, "other_ops": other, "counts_exact": exact}


def cost(compiled, members: int) -> dict:
    try:
        ca = compiled.cost_analysis()
        ca = ca[0] if isinstance(ca, list) else ca
        return {
            "flops_per_member": float(ca.get("flops", 0.0)) / members,
            "transcendentals_per_member": float(ca.get("transcendentals", 0.0)) / members,
        }
    except Exception:  # noqa: BLE001 - not every backend reports it
        return {}


# ---- the stages -----------------------------------------------------------------------


def _states(scenario_name: str, batch: int):
    import jax.numpy as jnp
    import numpy as np

    import tether_jax as tj
    from tether_jax import model

    p = tj.paper_params()
    sc = tj.get_scenario(scenario_name)
    sys_ = model.System(p, sc.control, sc.schedule, sc.options)
    rng = np.random.default_rng(0)
    y = np.tile(np.asarray(model.initial_state(sc.q0, sc.qd0)), (batch, 1))
    y[:, 0] = np.pi + rng.normal(0, 0.05, batch)
    y[:, 1] = rng.normal(0, 0.02, batch)
    y[:, 2:6] = rng.normal(0, 1e-4, (batch, 4))
    y[:, 8:16] = rng.normal(0, 1e-2, (batch, 8))
    y[:, model.ETA] = np.log(5e3 / p.L_initial)
    return p, sc, sys_, jnp.asarray(y), jnp.full((batch,), 7.0)


def member_stages(scenario_name: str, batch: int):
    """{stage: (member function (theta, y) -> y', theta batch, y batch)} for the timed
    loop; y' depends on the stage's output."""
    import diffrax
    import jax
    import jax.numpy as jnp

    from tether_jax import model
    from tether_jax.model import _linalg
    from tether_jax.solve import (
        LoopedDopri8,
        monitor_values,
        retrieval_events,
        state_norm,
    )

    p, sc, sys_, y, theta = _states(scenario_name, batch)

    def feed(yy, out):  # y + 1e-300 * sum(out): a dependence that changes nothing
        s = sum(jnp.sum(jnp.asarray(leaf, yy.dtype)) for leaf in jax.tree.leaves(out))
        return yy + 1e-300 * s

    def ctx_of(th, yy):
        q, qd, eta = model.unpack(yy)
        return q, qd, eta, model.context(sys_, th, q, qd, eta)

    def thrusts(th, yy):
        q, qd, _, ctx = ctx_of(th, yy)
        return feed(yy, model.apply_limit(sys_, ctx, model.raw_thrusts(sys_, th, q, qd, ctx)))

    def drag(th, yy):
        q, qd, _, ctx = ctx_of(th, yy)
        out = model.aerodynamic_forces(p, ctx.orbit, th, q, qd, ctx.eta_p, ctx.L, sc.options)
        return feed(yy, out)

    def residual(th, yy):
        q, qd, _, ctx = ctx_of(th, yy)
        return feed(yy, model.residual(qd, 0.0, q, qd, ctx.eta_p, ctx.nd, jnp.zeros(8), sc.options))

    def accel_solve(th, yy):
        if not hasattr(model, "acceleration_system"):  # a revision before the closed form
            return accel_tangents(th, yy)  # (benchmarks/ab_revision.py): its model's path
        q, qd, eta, ctx = ctx_of(th, yy)
        M, r0 = model.acceleration_system(sys_, th, q, qd, eta, ctx, jnp.zeros(8, yy.dtype))
        M, r0 = _linalg.barrier((M, r0))  # as `_full._solve_qdd`
        return feed(yy, model.solve_arrow_entries(M, -r0))

    def accel_tangents(th, yy):
        q, qd, eta, ctx = ctx_of(th, yy)
        r = model.acceleration_residual(sys_, th, q, qd, eta, ctx, jnp.zeros(8, yy.dtype))
        return feed(yy, model.solve_affine_arrow(r, dtype=yy.dtype)[0])

    def accel_dense(th, yy):
        q, qd, eta, ctx = ctx_of(th, yy)
        r = model.acceleration_residual(sys_, th, q, qd, eta, ctx, jnp.zeros(8, yy.dtype))
        M, r0 = model.mass_and_bias(r, dtype=yy.dtype)
        return feed(yy, model.solve_unrolled(M, -r0))

    def vector_field(th, yy):
        return feed(yy, model.vector_field(th, yy, sys_))

    n_mon = int(monitor_values(sys_, 0.0, y[0]).shape[0])
    y_aug = jnp.concatenate([y, jnp.zeros((batch, n_mon))], axis=1)
    term = diffrax.ODETerm(lambda t, z, a: -z)

    def rk_with(solver):
        def rk(th, z):
            state = solver.init(term, 0.0, 1e-3, z, None)
            return solver.step(term, 0.0, 1e-3, z, None, state, False)[0]

        return rk

    pid = diffrax.PIDController(rtol=1e-6, atol=1e-8, norm=state_norm).wrap(1)

    def controller(th, z):
        err = 1e-9 * z
        # the controller's own state (its layout differs between diffrax versions)
        _, state = pid.init(term, 0.0, 1e-3, z, 1e-3, None, None, 8)
        out = pid.adapt_step_size(0.0, 1e-3, z, z + err, None, err, 8, state)
        return feed(z, out[2])

    def monitors(th, yy):
        return feed(yy, monitor_values(sys_, th, yy))

    ev = retrieval_events(p.eta_final, (1e-10, 1e-12))

    def events(th, yy):
        return feed(yy, [c(th, yy, sys_) for c in ev.cond_fn])

    stages = {
        "thrusts": thrusts,
        "drag": drag,
        "residual": residual,
        "accel_solve": accel_solve,
        "accel_tangents": accel_tangents,
        "accel_dense": accel_dense,
        "vector_field": vector_field,
        "rk_stages": rk_with(LoopedDopri8()),
        "rk_diffrax": rk_with(diffrax.Dopri8()),
        "controller": controller,
        "monitors": monitors,
        "events": events,
        "empty": lambda th, yy: yy,
        "empty_aug": lambda th, z: z,
    }
    aug = {"rk_stages", "rk_diffrax", "controller", "empty_aug"}
    return {k: (f, theta, y_aug if k in aug else y) for k, f in stages.items()}


def timed_loop(member_fn, theta, y):
    import jax

    vf = jax.vmap(member_fn)

    def run(n, th, yy):
        return jax.lax.fori_loop(0, n, lambda i, z: vf(th, z), yy)

    return jax.jit(run).lower(1, theta, y).compile()


def loop_seconds(compiled, theta, y, reps: int) -> tuple[float, int]:
    """(min seconds per iteration over reps, iterations) with n sized to ~LOOP_TARGET_S."""
    import jax

    jax.block_until_ready(compiled(4, theta, y))
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(16, theta, y))
    per = max((time.perf_counter() - t0) / 16, 1e-7)
    n = int(min(max(LOOP_TARGET_S / per, 16), 200_000))
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(n, theta, y))
        best = min(best, (time.perf_counter() - t0) / n)
    return best, n


def _step_program(scenario_name: str, batch: int, steps: int, solver):
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import tether_jax as tj
    from tether_jax.solve import SolverConfig, solve

    p = tj.paper_params()
    sc = tj.get_scenario(scenario_name)
    cfg = (
        SolverConfig(max_steps=steps)
        if solver is None
        else SolverConfig(solver=solver, max_steps=steps)
    )
    # every float leaf an array (a Python float is static under filter_jit), batched params
    as_arrays = lambda t: jax.tree.map(lambda x: jnp.asarray(x) if isinstance(x, float) else x, t)  # noqa: E731
    params_b = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (batch,)), p)
    args = (params_b, as_arrays(sc), as_arrays(cfg))
    dyn, static = eqx.partition(args, eqx.is_array)
    fn = eqx.filter_vmap(solve, in_axes=(0, None, None))
    jitted = jax.jit(lambda d: fn(*eqx.combine(d, static)))
    return jitted.lower(dyn).compile(), dyn


def measure(args) -> dict:
    import diffrax
    import jax

    rows = []
    for batch in args.batches:
        stages = member_stages(args.scenario, batch)
        empties = {}
        for key in ("empty", "empty_aug"):
            f, th, y = stages[key]
            empties[key] = loop_seconds(timed_loop(f, th, y), th, y, args.reps)[0]
        for name in args.stages:
            if name.startswith("step"):
                steps = args.steps if batch <= 1024 else max(args.steps // 4, 50)
                solver = diffrax.Dopri8() if name == "step_diffrax" else None
                t0 = time.perf_counter()
                compiled, dyn = _step_program(args.scenario, batch, steps, solver)
                compile_s = time.perf_counter() - t0
                out = jax.block_until_ready(compiled(dyn))
                best = float("inf")
                for _ in range(max(2, args.reps // 3)):
                    t0 = time.perf_counter()
                    jax.block_until_ready(compiled(dyn))
                    best = min(best, time.perf_counter() - t0)
                stats = out[4]
                n_steps = int(jax.device_get(stats["num_steps"]).max())
                row = {"seconds_per_iteration": best / n_steps, "iterations": n_steps}
                row["ns_per_member"] = 1e9 * best / n_steps / batch
                row.update(loop_body_counts(compiled, whole_program=True))
                row.update(cost(compiled, batch * n_steps))
            else:
                f, th, y = stages[name]
                t0 = time.perf_counter()
                compiled = timed_loop(f, th, y)
                compile_s = time.perf_counter() - t0
                sec, n = loop_seconds(compiled, th, y, args.reps)
                base = empties["empty_aug" if y.shape[1] > 17 else "empty"]
                row = {"seconds_per_iteration": sec, "iterations": n}
                row["ns_per_member"] = 1e9 * max(sec - base, 0.0) / batch
                row.update(loop_body_counts(compiled))
                row.update(cost(compiled, batch))  # one iteration is what XLA counts
            row.update(stage=name, batch=batch, compile_s=round(compile_s, 2))
            rows.append(row)
            print(
                f"batch {batch:5d}  {name:13s} {row['ns_per_member']:10.1f} ns/member"
                f"  fusions {row['fusions']:5d}  other {row['other_ops']:5d}"
                f"  flops {row.get('flops_per_member', float('nan')):8.0f}",
                flush=True,
            )
        rows.append(
            {"stage": "empty_loop", "batch": batch, "seconds_per_iteration": empties["empty"]}
        )
    return {
        "benchmark": "profile_step",
        "scenario": args.scenario,
        "description": __doc__.strip().splitlines()[0],
        "method": "in-loop timing, min over reps, empty loop subtracted",
        "machine": machine_info(),
        "rows": rows,
    }


def table() -> str:
    """The Markdown table of every results/profile_step_jax-*.json (ns per member)."""
    files = sorted(RESULTS.glob("profile_step_jax-*.json"))
    lines = []
    for f in files:
        d = json.loads(f.read_text())
        if d.get("method", "").startswith("in-loop") is False:
            continue
        jax_v = d["machine"]["versions"].get("jax", "?")
        batches = sorted({r["batch"] for r in d["rows"]})
        lines += [
            f"jax {jax_v} ({d['machine']['cpu_model']}, {d['machine']['cpu_count']} cores, "
            f"{d['machine']['date_utc'][:10]}):",
            "",
            "| stage | "
            + " | ".join(f"batch {b} [ns/member]" for b in batches)
            + " | fusions / other ops |",
            "|---|" + "---:|" * len(batches) + "---|",
        ]
        for s in STAGES:
            rs = {r["batch"]: r for r in d["rows"] if r["stage"] == s}
            if not rs:
                continue
            last = rs[max(rs)]
            approx = "" if last.get("counts_exact", True) else " (≈)"
            lines.append(
                f"| {s} | "
                + " | ".join(f"{rs[b]['ns_per_member']:,.0f}" if b in rs else "-" for b in batches)
                + f" | {last['fusions']} / {last['other_ops']}{approx} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[16, 256, 4096])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--steps", type=int, default=400, help="steps of the `step` stages")
    ap.add_argument("--scenario", default="fig4")
    ap.add_argument("--stages", nargs="+", default=list(STAGES), choices=STAGES)
    ap.add_argument("--table", action="store_true", help="print the table of all results")
    ap.add_argument("--tag", default="", help="suffix of the results file")
    args = ap.parse_args(argv)
    if args.table:
        print(table())
        return 0
    import jax

    import tether_jax  # noqa: F401  (float64, the cache)

    result = measure(args)
    name = f"profile_step_jax-{jax.__version__}{args.tag}"
    print(f"wrote {write_result(name, result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
