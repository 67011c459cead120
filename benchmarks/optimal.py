"""Cost of the optimal-thrust problem: one forward solve against one gradient of the
augmented Lagrangian, per scenario window and knot count, and what a study took.

    python benchmarks/optimal.py            # ~6 min on the 2-core machine
    python benchmarks/optimal.py --quick    # Fig. 2 window only, 12 and 24 knots

Case: the scenario's retrieval from 100 km to the window's end with zero gains and a
`ThrustHistory` at the paper's feedback thrust (cell means on the knots), the problem's
solve (`tuning.solve_case`: Dopri8, rtol 1e-6, atol 1e-8, checkpointed adjoint with 100
checkpoints).  "forward" is `optimal.evaluate` under jit, "gradient" the
`value_and_grad` of `optimal.augmented_lagrangian` (`optimal.lagrangian_value_and_grad`,
what one iteration costs); the best of --repeat runs after compilation; the compile times
of both programs (loads, where the compilation cache already holds them).  Results:
benchmarks/results/optimal.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_result  # noqa: E402

import tether_jax as tj  # noqa: E402
from tether_jax import optimal as op  # noqa: E402


def _best(fn, repeat):
    out, best = None, np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best, out


def row(scenario: str, L_final: float, n_knots: int, repeat: int) -> dict:
    p = dataclasses.replace(tj.paper_params(), L_final=L_final)
    sc = tj.get_scenario(scenario)
    summary, end, r = op.reference_run(p, sc)
    prob = op.problem(
        p,
        sc,
        n_knots=n_knots,
        reference_end=end,
        reference_q_end=np.asarray(r.final_state)[:8],
        reference_impulse_Ns=summary["impulse_total_Ns"],
    )
    v = jnp.asarray(op.history_on_knots(r, p, prob.scenario.control.feedforward.s_knots))
    lam, rho, delta = jnp.zeros(len(op.CONSTRAINTS)), jnp.asarray(100.0), jnp.asarray(0.01)
    fwd = eqx.filter_jit(op.evaluate)
    vg = op.lagrangian_value_and_grad
    t0 = time.perf_counter()
    jax.block_until_ready(fwd(v, prob, delta))
    c_fwd = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(vg(v, lam, rho, prob, delta))
    c_grad = time.perf_counter() - t0
    t_fwd, (_, _, m) = _best(lambda: fwd(v, prob, delta), repeat)
    t_grad, _ = _best(lambda: vg(v, lam, rho, prob, delta), repeat)
    out = {
        "scenario": scenario,
        "L_final_m": L_final,
        "n_knots": n_knots,
        "parameters": 3 * n_knots,
        "steps": int(m["num_steps"]),
        "forward_s": t_fwd,
        "gradient_s": t_grad,
        "ratio": t_grad / t_fwd,
        "compile_forward_s": round(c_fwd, 1),
        "compile_gradient_s": round(c_grad, 1),
    }
    print(
        f"{scenario} to {L_final / 1e3:g} km, {n_knots} knots: {out['steps']} steps, forward "
        f"{t_fwd:.3f} s, gradient {t_grad:.3f} s (x{out['ratio']:.1f}); compile "
        f"{c_fwd:.0f} / {c_grad:.0f} s",
        flush=True,
    )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    cases = [("fig2", 50e3, 12), ("fig2", 50e3, 24)]
    if not args.quick:
        cases += [("fig2", 50e3, 48), ("fig4", 15e3, 24)]
    rows = [row(s, L, n, args.repeat) for s, L, n in cases]
    data = {
        "benchmark": "optimal",
        "description": __doc__.splitlines()[0],
        "machine": machine_info(),
        "rows": rows,
    }
    print(f"wrote {write_result('optimal', data)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
