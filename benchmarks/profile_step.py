"""Where a retrieval step spends its time: each stage, per member, at several batch sizes.

    python benchmarks/profile_step.py [--batches 16 256 4096] [--reps 20] [--scenario fig4]

Each stage is jitted and vmapped on its own over a batch of states near a Fig. 4
retrieval at 5 km (thrusters firing), and timed (median of `--reps` calls, outputs
blocked on); per member = time / batch.  Stages:

* `thrusts`       context (orbit, groups, eta' of the schedule) and the thrust laws with
                  saturation (Eqs. 13, 15, 16);
* `drag`          the aerodynamic generalized forces (atmosphere, relative wind);
* `accel_solve`   the acceleration solve: A1-A8 residual, mass matrix, elimination;
* `residual`      the A1-A8 residual alone (one evaluation);
* `vector_field`  the whole vector field (all of the above, as the solver calls it);
* `rk_stages`     one Dopri8 step of the solver with a trivial vector field (f = -y):
                  the solver's own stage arithmetic;
* `controller`    the error norm and the PID step-size controller;
* `monitors`      one running-monitor update (the solver does 4 per step);
* `events`        the terminal event conditions (final length, slack) at one state;
* `step`          one whole step of the real solve (`tether_jax.solve`, vmapped, Dopri8:
                  the time of `--steps` steps / steps).

For each stage the compiled program's size is recorded: XLA fusions and other
instructions of its entry computation (for `step`: of the while loop's body), and XLA's
cost analysis (flops, transcendentals) per member.  Results:
benchmarks/results/profile_step_jax-<version>.json; `--table` prints the Markdown table
of docs/performance.md from every such file.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, machine_info, write_result  # noqa: E402

STAGES = (
    "thrusts",
    "drag",
    "accel_solve",
    "residual",
    "vector_field",
    "rk_stages",
    "controller",
    "monitors",
    "events",
    "step",
)


def _hlo_counts(compiled) -> dict:
    """Fusions and other instructions of the entry computation (or the largest while body)."""
    text = compiled.as_text()
    comps = re.split(r"\n(?=\S.*\{\s*$)", text, flags=re.M)
    bodies = [c for c in comps if re.match(r"\S*body\S*\s", c) or "while_body" in c[:120]]
    entry = next((c for c in comps if c.startswith("ENTRY")), text)
    target = max(bodies, key=len) if bodies else entry
    lines = [
        ln.strip()
        for ln in target.splitlines()[1:]
        if "=" in ln and not ln.strip().startswith("ROOT tuple")
    ]
    fusions = sum(1 for ln in lines if " fusion(" in ln or "kind=k" in ln)
    skip = ("parameter(", "get-tuple-element(", "tuple(", "constant(", "bitcast(")
    other = sum(1 for ln in lines if not any(s in ln for s in skip)) - fusions
    return {
        "fusions": fusions,
        "other_ops": max(other, 0),
        "computation": "while body" if bodies else "entry",
    }


def _cost(compiled, batch: int) -> dict:
    try:
        ca = compiled.cost_analysis()
        ca = ca[0] if isinstance(ca, list) else ca
        return {
            "flops_per_member": float(ca.get("flops", 0.0)) / batch,
            "transcendentals_per_member": float(ca.get("transcendentals", 0.0)) / batch,
        }
    except Exception:  # noqa: BLE001 - not every backend reports it
        return {}


def _time(fn, args, reps: int) -> float:
    import jax

    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def build(scenario_name: str, batch: int):
    """{stage: (function, args)} on a batch of states near 5 km."""
    import diffrax
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np

    import tether_jax as tj
    from tether_jax import model
    from tether_jax.solve import SolverConfig, retrieval_events, solve, state_norm
    from tether_jax.solve._monitor import monitor_update, monitor_values
    from tether_jax.solve._simulate import _float_leaves_as_arrays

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
    y = jnp.asarray(y)
    theta = jnp.full((batch,), 7.0)

    def thrusts_fn(th, yy):
        q, qd, eta = model.unpack(yy)
        ctx = model.context(sys_, th, q, qd, eta)
        return model.apply_limit(sys_, ctx, model.raw_thrusts(sys_, th, q, qd, ctx))

    def drag_fn(th, yy):
        q, qd, eta = model.unpack(yy)
        ctx = model.context(sys_, th, q, qd, eta)
        return model.aerodynamic_forces(p, ctx.orbit, th, q, qd, ctx.eta_p, ctx.L, sc.options)

    def accel_fn(th, yy):
        q, qd, eta = model.unpack(yy)
        ctx = model.context(sys_, th, q, qd, eta)
        forces = jnp.zeros(8, yy.dtype)
        r = model.acceleration_residual(sys_, th, q, qd, eta, ctx, forces)
        M, r0 = model.mass_and_bias(r, dtype=yy.dtype)
        return model.solve_unrolled(M, -r0)

    def residual_fn(th, yy):
        q, qd, eta = model.unpack(yy)
        ctx = model.context(sys_, th, q, qd, eta)
        return model.residual(qd, 0.0, q, qd, ctx.eta_p, ctx.nd, jnp.zeros(8), sc.options)

    def vf_fn(th, yy):
        return model.vector_field(th, yy, sys_)

    n_mon = len(monitor_values(sys_, 0.0, y[0]))
    y_aug = jnp.concatenate([y, jnp.zeros((batch, n_mon))], axis=1)
    term = diffrax.ODETerm(lambda t, yy, a: -yy)
    dopri = diffrax.Dopri8()

    def rk_fn(yy):
        out = dopri.step(term, 0.0, 1e-3, yy, None, None, False)
        return out[0], out[1]

    pid = diffrax.PIDController(rtol=1e-6, atol=1e-8, norm=state_norm).wrap(1)

    def ctrl_fn(yy, err):
        return pid.adapt_step_size(0.0, 1e-3, yy, yy + err, None, err, 8, (1.0, 1.0, False))[2]

    def monitors_fn(th, yy, m):
        return monitor_update(sys_, m, th, yy)

    ev = retrieval_events(p.eta_final, (1e-10, 1e-12))

    def events_fn(th, yy):
        return tuple(c(th, yy, sys_) for c in ev.cond_fn)

    mons = jax.vmap(lambda yy: monitor_values(sys_, 0.0, yy))(y)
    stages = {
        "thrusts": (jax.vmap(thrusts_fn), (theta, y)),
        "drag": (jax.vmap(drag_fn), (theta, y)),
        "accel_solve": (jax.vmap(accel_fn), (theta, y)),
        "residual": (jax.vmap(residual_fn), (theta, y)),
        "vector_field": (jax.vmap(vf_fn), (theta, y)),
        "rk_stages": (jax.vmap(rk_fn), (y_aug,)),
        "controller": (jax.vmap(ctrl_fn), (y_aug, 1e-9 * y_aug)),
        "monitors": (jax.vmap(monitors_fn), (theta, y, mons)),
        "events": (jax.vmap(events_fn), (theta, y)),
    }
    cfg = SolverConfig(max_steps=STEPS)
    params_b = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (batch,)), p)
    args = _float_leaves_as_arrays(params_b, sc, cfg)
    step_fn = eqx.filter_vmap(solve, in_axes=(0, None, None))
    stages["step"] = (step_fn, args)
    return stages


STEPS = 400  # steps of the `step` stage (from the start of the retrieval)


def measure(args) -> dict:
    import equinox as eqx
    import jax

    rows = []
    for batch in args.batches:
        stages = build(args.scenario, batch)
        for name in args.stages:
            fn, fargs = stages[name]
            dyn, static = eqx.partition(fargs, eqx.is_array)
            jitted = jax.jit(lambda d, _f=fn, _s=static: _f(*eqx.combine(d, _s)))
            t0 = time.perf_counter()
            compiled = jitted.lower(dyn).compile()
            compile_s = time.perf_counter() - t0
            seconds = _time(
                compiled, (dyn,), args.reps if name != "step" else max(2, args.reps // 10)
            )
            steps = 1
            if name == "step":
                out = compiled(dyn)
                steps = int(jax.device_get(out[4]["num_steps"]).max())
            row = {
                "stage": name,
                "batch": batch,
                "seconds": seconds,
                "ns_per_member": 1e9 * seconds / batch / steps,
                "steps": steps,
                "compile_s": round(compile_s, 2),
                **_hlo_counts(compiled),
                **_cost(compiled, batch * (steps if name == "step" else 1)),
            }
            rows.append(row)
            print(
                f"batch {batch:5d}  {name:13s} {row['ns_per_member']:10.1f} ns/member"
                f"  fusions {row['fusions']:4d}  other {row['other_ops']:4d}"
                f"  flops {row.get('flops_per_member', float('nan')):8.0f}",
                flush=True,
            )
    return {
        "benchmark": "profile_step",
        "scenario": args.scenario,
        "description": __doc__.strip().splitlines()[0],
        "machine": machine_info(),
        "rows": rows,
    }


def table() -> str:
    """The Markdown table of every results/profile_step_jax-*.json (ns per member)."""
    files = sorted(RESULTS.glob("profile_step_jax-*.json"))
    data = [json.loads(f.read_text()) for f in files]
    lines = []
    for d in data:
        jax_v = d["machine"]["versions"].get("jax", "?")
        batches = sorted({r["batch"] for r in d["rows"]})
        lines += [
            f"jax {jax_v} ({d['machine']['cpu_model']}, {d['machine']['cpu_count']} cores):",
            "",
            "| stage | "
            + " | ".join(f"batch {b} [ns/member]" for b in batches)
            + " | fusions / other ops |",
            "|---|" + "---|" * (len(batches) + 1),
        ]
        for s in STAGES:
            rs = {r["batch"]: r for r in d["rows"] if r["stage"] == s}
            if not rs:
                continue
            last = rs[max(rs)]
            lines.append(
                f"| {s} | "
                + " | ".join(f"{rs[b]['ns_per_member']:,.0f}" if b in rs else "-" for b in batches)
                + f" | {last['fusions']} / {last['other_ops']} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[16, 256, 4096])
    ap.add_argument("--reps", type=int, default=20)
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
