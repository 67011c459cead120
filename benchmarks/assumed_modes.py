"""The cost of the assumed-modes tether against A1-A8 (issue 17).

    python benchmarks/assumed_modes.py

Per evaluation of the retrieval vector field (Fig. 4's system at 15 km, thrusters on,
a state with elastic amplitudes), jitted, at batch 1 (one call) and batch 64 (vmapped,
per member), for A1-A8 (`model.vector_field`) and the assumed-modes tether at (2, 2),
(3, 3), (4, 4), (6, 4) (`model.assumed_modes_system.vector_field_and_thrusts`), with the
compile time of each and the ratio to A1-A8 measured in the same run.  A retrieval's
cost is this times the stages per step times the steps (which grow with the stiffer
higher longitudinal modes: docs/modes.md lists the steps of each study).  Prints a table
and writes benchmarks/results/assumed_modes.json with the machine and versions.  The
numbers are wall times: run it on an otherwise idle machine.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_result  # noqa: E402

COUNTS = ((2, 2), (3, 3), (4, 4), (6, 4))
BATCH = 64


def _time(f, *args, repeats: int = 20):
    import jax

    t = time.perf_counter()
    jax.block_until_ready(f(*args))
    compile_s = time.perf_counter() - t
    best = math.inf
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(repeats):
            out = f(*args)
        jax.block_until_ready(out)
        best = min(best, (time.perf_counter() - t) / repeats)
    return compile_s, best


def main() -> int:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import tether_jax as tj
    from tether_jax import model
    from tether_jax.model import assumed_modes as am
    from tether_jax.model import assumed_modes_system as ams

    info = machine_info()
    params = tj.paper_params()
    sc = tj.get_scenario("fig4")
    sys_ = model.System(params, sc.control, sc.schedule, sc.options)
    eta = math.log(15e3 / params.L_initial)
    q8 = jnp.array([math.pi + 0.2, 0.05, 1e-4, -5e-5, 2e-4, 5e-5, 4.7e-3, -1e-4])
    qd8 = jnp.array([0.01, -0.02, 1e-4, 1e-4, -1e-4, 1e-4, 1e-4, -1e-4])
    rng = np.random.default_rng(0)
    rows = []

    def measure(label, size, field, y):
        ys = jnp.asarray(y[None] * (1 + 1e-3 * rng.standard_normal((BATCH, y.size))))
        one = jax.jit(lambda y: field(0.3, y))
        many = jax.jit(jax.vmap(lambda y: field(0.3, y)))
        c1, t1 = _time(one, y)
        c64, t64 = _time(many, ys)
        rows.append(
            {
                "model": label,
                "coordinates": size,
                "compile_s": round(c1, 2),
                "batch1_us": round(1e6 * t1, 1),
                f"batch{BATCH}_us_per_member": round(1e6 * t64 / BATCH, 2),
            }
        )
        print(
            f"{label:>8}: {size:2d} coordinates, compile {c1:6.2f} s, batch 1 {1e6 * t1:8.1f} us, "
            f"batch {BATCH} {1e6 * t64 / BATCH:8.2f} us/member",
            flush=True,
        )

    y_paper = model.initial_state(q8, qd8).at[model.ETA].set(eta)
    measure("A1-A8", 8, lambda t, y: model.vector_field(t, y, sys_), y_paper)
    for n, p in COUNTS:
        m = am.ModeCounts(n, p)
        y = ams.initial_state(q8, qd8, m).at[2 * m.size].set(eta)
        measure(
            f"({n}, {p})",
            m.size,
            lambda t, y, m=m: ams.vector_field_and_thrusts(t, y, sys_, m)[0],
            y,
        )
    base = rows[0]
    for r in rows:
        r["ratio_batch1"] = round(r["batch1_us"] / base["batch1_us"], 2)
        key = f"batch{BATCH}_us_per_member"
        r[f"ratio_batch{BATCH}"] = round(r[key] / base[key], 2)
    print("ratios to A1-A8 (batch 1 / batch 64):")
    for r in rows:
        print(f"  {r['model']:>8}: {r['ratio_batch1']:6.2f} / {r[f'ratio_batch{BATCH}']:6.2f}")
    path = write_result("assumed_modes", {"machine": info, "batch": BATCH, "rows": rows})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
