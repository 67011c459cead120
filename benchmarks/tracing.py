"""Tracing and lowering one solve, with and without the model traced once per program.

    python benchmarks/tracing.py

`tether_jax/model/_traced.py` (`traced_once`) keeps one Python trace of the model per
program; this measures what it saves: the wall time of `eqx.filter_jit(solve).lower(...)`
(tracing plus lowering to StableHLO, no XLA compile) of the Fig. 4 solve (full model) and
the quasi-static Fig. 2 solve (two phases), each in a new process, with the decorator and
with it undone (`__wrapped__`), and the size of the lowered program.  Prints a table and
writes benchmarks/results/tracing.json with the machine and versions.  Run it on an
otherwise idle machine: the numbers are wall times.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_result  # noqa: E402

CASES = [("fig4", "full"), ("fig2", "quasi_static")]

ONE = """
import json, sys, time
import equinox as eqx
import tether_jax as tj
from tether_jax.model import _full, _quasi_static
from tether_jax.solve import SolverConfig, solve
from tether_jax.solve import float_leaves_as_arrays

name, longitudinal, untraced = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
if untraced:  # the model functions as they were before traced_once
    _full.vector_field_and_thrusts = _full.vector_field_and_thrusts.__wrapped__
    _quasi_static._evaluate = _quasi_static._evaluate.__wrapped__
options = tj.ModelOptions(longitudinal=longitudinal)
args = float_leaves_as_arrays(
    tj.paper_params(), tj.get_scenario(name, options=options), SolverConfig()
)
t = time.perf_counter()
text = eqx.filter_jit(solve).lower(*args).as_text()
print(json.dumps({"lower_s": time.perf_counter() - t, "stablehlo_chars": len(text)}))
"""


def main() -> int:
    info = machine_info()
    rows = []
    for name, longitudinal in CASES:
        for untraced in (False, True):
            out = subprocess.run(
                [sys.executable, "-c", ONE, name, longitudinal, "1" if untraced else "0"],
                capture_output=True,
                text=True,
                check=True,
                env={**os.environ, "TETHER_JAX_CACHE_DIR": "off"},
            )
            r = json.loads(out.stdout.strip().splitlines()[-1])
            row = {
                "case": f"{name} {longitudinal}",
                "traced_once": not untraced,
                "lower_s": round(r["lower_s"], 2),
                "stablehlo_chars": r["stablehlo_chars"],
            }
            rows.append(row)
            print(
                f"{row['case']:20s} traced_once={str(row['traced_once']):5s} "
                f"lower {row['lower_s']:6.2f} s  {row['stablehlo_chars']:,} chars",
                flush=True,
            )
    ratios = {}
    for name, longitudinal in CASES:
        case = f"{name} {longitudinal}"
        with_, without = (
            next(r["lower_s"] for r in rows if r["case"] == case and r["traced_once"] is t)
            for t in (True, False)
        )
        ratios[case] = round(without / with_, 2)
        print(f"{case:20s} without / with: {ratios[case]:.2f}x")
    result = {
        "benchmark": "tracing",
        "description": __doc__.strip().splitlines()[0],
        "machine": info,
        "rows": rows,
        "lowering_ratio_without_over_with": ratios,
    }
    print(f"wrote {write_result('tracing', result)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
