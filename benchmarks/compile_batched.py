"""What a sweep's batched program costs to compile, from an empty compilation cache.

    python benchmarks/compile_batched.py [--repeat 2] [--cases fig4-full,fig4-qs]

Issue 14's compile target is for "the batched Fig. 4 program": the one a sweep builds
(`simulate_batch` on each device's share of a chunk, `sweep/_devices.py`).  Each case runs
one chunk of a real sweep spec (`run_sweep` with the spec's own chunk and solver, the
device count the CLI picks for it) in a new process with an empty cache folder, and
records from JAX's monitoring events the seconds spent tracing, lowering and in XLA's
compile, the number of XLA compiles longer than 1 s (one per device when the chunk is
split over devices, in parallel threads), and the wall time of the chunk.  It also lowers
the same batched `solve` in this process and counts its HLO instructions before XLA's
optimizations (`as_text(dialect="hlo")`), and how many copies of the model's evaluation
the program holds (the Python calls of the model's vector field and physical state while
it is traced, diffrax's shape-only traces excluded): XLA's compile time grows with the
instructions, and most of them are those copies.

Cases alternate within each repeat (drift in the machine's speed falls on all alike).
Prints a table; writes benchmarks/results/compile_batched.json with the machine and the
versions.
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
from _common import AB_IMPORT, machine_info, write_result  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
# case -> (spec, what it is)
CASES = {
    "fig4-full": ("examples/sweeps/fig4-dispersions.toml", "full A1-A8 model, rtol 1e-6"),
    "fig4-qs": ("examples/sweeps/fig4-dispersions-fast.toml", "quasi-static C2, rtol 1e-5"),
}

ONE = (
    AB_IMPORT
    + """
import json, sys, time
t_start = time.perf_counter()
from tether_jax.cli._args import default_cpu_devices, set_cpu_devices
from tether_jax.cli._sweep import spec_chunk
spec_path, out = sys.argv[1], sys.argv[2]
chunk = spec_chunk(spec_path)
set_cpu_devices(default_cpu_devices(chunk), default=True)
import jax
from tether_jax import sweep

spent, big = {}, []

def listen(event, duration, **_):
    key = event.rsplit("/", 1)[-1]
    spent[key] = spent.get(key, 0.0) + duration
    if key == "backend_compile_duration" and duration > 1.0:
        big.append(duration)

jax.monitoring.register_event_duration_secs_listener(listen)
spec = sweep.load_spec(spec_path)
t0 = time.perf_counter()
run = sweep.run_sweep(spec, out, samples=chunk, progress=False)
t1 = time.perf_counter()
print(json.dumps({
    "chunk": chunk, "devices": len(jax.local_devices()), "wall_s": t1 - t0,
    "import_s": t0 - t_start, "trace_s": spent.get("jaxpr_trace_duration", 0.0),
    "lower_s": spent.get("jaxpr_to_mlir_module_duration", 0.0),
    "compile_s": spent.get("backend_compile_duration", 0.0),
    "big_compiles_s": sorted(big, reverse=True),
}))
"""
)


def cold_chunk(spec: str) -> dict:
    """One chunk of `spec` in a new process with an empty compilation cache."""
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, TETHER_JAX_CACHE_DIR=str(Path(tmp) / "cache"))
        env.pop("XLA_FLAGS", None)
        proc = subprocess.run(
            [sys.executable, "-c", ONE, str(ROOT / spec), str(Path(tmp) / "store")],
            env=env,
            capture_output=True,
            text=True,
            check=False,
        )
    if proc.returncode != 0:
        raise RuntimeError(f"{spec}: the chunk failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def program_size(spec_path: str) -> dict:
    """HLO instructions of the batched `solve` of `spec_path` (before XLA's optimizations)
    and the copies of the model's evaluation in it, at batch 2 (the count does not depend
    on the batch size)."""
    import dataclasses
    import traceback

    import equinox as eqx

    import tether_jax as tj
    from tether_jax import sweep
    from tether_jax.model import _full, _quasi_static
    from tether_jax.solve import _simulate

    spec = sweep.load_spec(ROOT / spec_path)
    params, scenario = sweep.base_inputs(spec)
    cfg = dataclasses.replace(spec.solver.config(), progress=False)
    ps = tj.stack([params] * 2)
    ps, scenario, cfg = _simulate.float_leaves_as_arrays(ps, scenario, cfg)
    models = (_full.FullModel, _quasi_static.QuasiStaticModel)
    names = ("vector_field", "state_and_thrusts", "physical_state")
    calls = {name: 0 for name in names}
    originals = {(m, name): m.__dict__[name] for m in models for name in names}

    def counted(name, f):
        def g(*args, **kwargs):
            # diffrax traces its step once more for shapes only (filter_eval_shape) and
            # checks the term's output: those traces are not in the program
            stack = traceback.extract_stack()
            if not any(fr.name == "_check" or "eval_shape" in fr.name for fr in stack):
                calls[name] += 1
            return f(*args, **kwargs)

        return g

    for (m, name), f in originals.items():
        setattr(m, name, counted(name, f))
    try:
        fn = eqx.filter_jit(eqx.filter_vmap(_simulate.solve, in_axes=(0, None, None)))
        text = fn.lower(ps, scenario, cfg).lowered.as_text(dialect="hlo")
    finally:
        for (m, name), f in originals.items():
            setattr(m, name, f)
    return {
        "hlo_instructions": sum(1 for line in text.splitlines() if " = " in line),
        "model_evaluations_traced": calls,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--cases", default=",".join(CASES))
    args = ap.parse_args(argv)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        ap.error(f"unknown cases {unknown}; choose from {sorted(CASES)}")
    runs = {c: [] for c in cases}
    for r in range(args.repeat):
        for c in cases:
            row = cold_chunk(CASES[c][0])
            runs[c].append(row)
            print(f"[{r + 1}/{args.repeat}] {c}: {json.dumps(row)}", flush=True)
    rows = []
    for c in cases:
        spec, what = CASES[c]
        med = {
            k: statistics.median(r[k] for r in runs[c])
            for k in ("trace_s", "lower_s", "compile_s", "wall_s")
        }
        rows.append(
            {
                "case": c,
                "spec": spec,
                "model": what,
                "runs": runs[c],
                "median": med,
                **program_size(spec),
            }
        )
    print()
    print(
        "| case | chunk / devices | trace [s] | lower [s] | XLA compile [s] | compiles > 1 s [s]"
        " | chunk wall [s] | HLO instructions | model evaluations |"
    )
    print("|---|---|---:|---:|---:|---|---:|---:|---|")
    for row in rows:
        last = row["runs"][-1]
        big = ", ".join(f"{x:.1f}" for x in last["big_compiles_s"])
        ev = row["model_evaluations_traced"]
        print(
            f"| {row['case']} ({row['model']}) | {last['chunk']} / {last['devices']} "
            f"| {row['median']['trace_s']:.1f} | {row['median']['lower_s']:.1f} "
            f"| {row['median']['compile_s']:.1f} | {big} | {row['median']['wall_s']:.1f} "
            f"| {row['hlo_instructions']:,} | {ev['vector_field']} fields, "
            f"{ev['physical_state'] + ev['state_and_thrusts']} states |"
        )
    path = write_result(
        "compile_batched",
        {
            "benchmark": "compile time of a sweep's batched program from an empty cache "
            "(benchmarks/compile_batched.py, issue 14)",
            "machine": machine_info(jax_info=False),
            "command": "python benchmarks/compile_batched.py "
            + " ".join(argv if argv is not None else sys.argv[1:]),
            "method": "one chunk of the spec (its chunk, solver and the CLI's device count) per "
            "new process with an empty cache folder; seconds from JAX's monitoring events; "
            "medians over the repeats; cases alternated",
            "cases": rows,
        },
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
