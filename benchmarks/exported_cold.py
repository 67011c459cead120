"""What the exported programs cost a cold process: `simulate` Fig. 4 from an empty cache,
exported programs on and off, alternated and repeated.

    python benchmarks/exported_cold.py [--repeat 3]

`tether_jax/solve/_exported.py` keeps each program as exported StableHLO so that a warm
process skips tracing and lowering (benchmarks/startup.py measures that gain).  A cold
process pays for it: on a miss it exports the program (one trace and lowering, as the
traced path does), pickles and writes it, and compiles the exported module.  This runs
`tether_jax.simulate(fig4)` in a new process with an empty compilation cache each time,
exports on and off in turn (so drift in the machine's speed falls on both alike), and
records the wall time of the call and, with exports on, the time spent in `_export`
(trace, lower, serialize), in `_store` (pickle, write) and in each program's first run
(lowering the exported module and the XLA compile).  Prints a table and writes
benchmarks/results/exported_cold.json with the machine and versions.  Run it on an
otherwise idle machine: the numbers are wall times.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_result  # noqa: E402

ONE = """
import json, time
t_start = time.perf_counter()
import tether_jax as tj
from tether_jax.solve import _exported as ex

spent = {"export_s": 0.0, "store_s": 0.0, "first_run_s": 0.0}

def timed(key, f):
    def g(*a, **k):
        t = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            spent[key] += time.perf_counter() - t
    return g

ex._export = timed("export_s", ex._export)
ex._store = timed("store_s", ex._store)
runner = ex._runner

def first_timed_runner(*a, **k):
    run, first = runner(*a, **k), [True]
    def go(arrays):
        if not first[0]:
            return run(arrays)
        first[0] = False
        return timed("first_run_s", run)(arrays)
    return go

ex._runner = first_timed_runner
t_import = time.perf_counter() - t_start
t = time.perf_counter()
r = tj.simulate(tj.paper_params(), tj.get_scenario("fig4"), progress=False)
float(r.summary["impulse_total_Ns"])
print(json.dumps({"import_s": t_import, "simulate_s": time.perf_counter() - t, **spent}))
"""


def one(exports: bool) -> dict:
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "TETHER_JAX_CACHE_DIR": cache}
        env.pop("JAX_COMPILATION_CACHE_DIR", None)
        if not exports:
            env["TETHER_JAX_EXPORTS"] = "off"
        out = subprocess.run(
            [sys.executable, "-c", ONE], capture_output=True, text=True, check=True, env=env
        )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="cold runs per setting")
    args = ap.parse_args(argv)
    info = machine_info(jax_info=False)
    runs = {"on": [], "off": []}
    for i in range(args.repeat):
        for key in ("on", "off") if i % 2 == 0 else ("off", "on"):
            r = one(key == "on")
            runs[key].append(r)
            print(f"run {i} exports {key:3s}: " + ", ".join(f"{k} {v:.2f}" for k, v in r.items()))
    med = {
        key: {k: round(statistics.median(r[k] for r in rs), 2) for k in rs[0]}
        for key, rs in runs.items()
    }
    ratio = med["on"]["simulate_s"] / med["off"]["simulate_s"]
    print(
        f"median cold simulate fig4: exports on {med['on']['simulate_s']:.2f} s, off "
        f"{med['off']['simulate_s']:.2f} s (on/off {ratio:.2f}); with exports on: export "
        f"{med['on']['export_s']:.2f} s, store {med['on']['store_s']:.2f} s, first runs "
        f"{med['on']['first_run_s']:.2f} s"
    )
    result = {
        "benchmark": "exported_cold",
        "description": __doc__.strip().splitlines()[0],
        "machine": info,
        "runs": runs,
        "median": med,
        "on_over_off": round(ratio, 3),
    }
    print(f"wrote {write_result('exported_cold', result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
