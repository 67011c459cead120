"""Sweep throughput per chunk on 1 and N CPU devices (each count in its own subprocess).

    python benchmarks/sweep_devices.py [SPEC] [--chunk 16] [--devices 1 2] [--reps 2]

For each device count: compile and run one chunk, then time `reps` more chunks (new
samples each) and report seconds per chunk, samples/s, process CPU time / wall time
(about 1 for one busy core, about N when N cores work) and the largest step count.
Numbers depend on the other load of the machine: run it on an otherwise idle one.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

CHILD = """
import json, os, sys, time
import numpy as np
from tether_jax import sweep
spec = sweep.load_spec(sys.argv[1]); chunk = int(sys.argv[2]); reps = int(sys.argv[3])
t = time.perf_counter(); sweep.run_chunk(spec, range(chunk), chunk=chunk)
first = time.perf_counter() - t
runs = []
for r in range(1, reps + 1):
    c0 = os.times(); t = time.perf_counter()
    cols = sweep.run_chunk(spec, range(r * chunk, (r + 1) * chunk), chunk=chunk)
    w = time.perf_counter() - t; c1 = os.times()
    cpu = c1.user + c1.system - c0.user - c0.system
    runs.append({"seconds": w, "samples_per_s": chunk / w, "cpu_per_wall": cpu / w,
                 "max_steps": int(cols["num_steps"].max())})
print(json.dumps({"devices": len(sweep.devices_for(chunk)[0]), "first_chunk_s": first,
                  "runs": runs}))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec", nargs="?", default="examples/sweeps/fig4-dispersions.toml")
    ap.add_argument("--chunk", type=int, default=16)
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--reps", type=int, default=2)
    args = ap.parse_args(argv)
    for n in args.devices:
        env = {
            **os.environ,
            "XLA_FLAGS": f"--xla_force_host_platform_device_count={n}",
            "JAX_PLATFORMS": "cpu",
        }
        t = time.perf_counter()
        r = subprocess.run(
            [sys.executable, "-c", CHILD, args.spec, str(args.chunk), str(args.reps)],
            env=env,
            capture_output=True,
            text=True,
        )
        if r.returncode:
            print(r.stderr[-3000:], file=sys.stderr)
            return 1
        res = json.loads(r.stdout.strip().splitlines()[-1])
        for run in res["runs"]:
            print(
                f"{res['devices']} device(s), chunk {args.chunk}: {run['seconds']:.2f} s "
                f"= {run['samples_per_s']:.2f} samples/s, cpu/wall {run['cpu_per_wall']:.2f}, "
                f"max steps {run['max_steps']}"
            )
        print(
            f"  (first chunk incl. compile {res['first_chunk_s']:.1f} s; "
            f"process {time.perf_counter() - t:.0f} s)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
