"""10,000 dispersed Fig. 4 retrievals as real sweeps: which model and tolerance, how fast.

    python benchmarks/sweep_fast.py                 # ~12 min on the 2-core machine
    python benchmarks/sweep_fast.py --samples 2048  # a shorter last run

Each run is one `tether-jax sweep SPEC --samples N` with its default flags (devices
chosen from the machine) in a new process, into a temporary store, in this order:

* the full model, `examples/sweeps/fig4-dispersions.toml` (rtol 1e-6, chunk 16), on
  --compare samples: the reference;
* the quasi-static model, `fig4-dispersions-qs.toml` (rtol 1e-6, chunk 128), on
  --qs-samples (1,024);
* `fig4-dispersions-fast.toml` (the quasi-static model at rtol 1e-5, chunk 128) on
  --samples (default 10,000: issue 14's target is under 10 min).

The three specs draw the same samples (tests/test_sweep.py), so the first --compare
rows of the last two are compared with the reference sample by sample against the sweep
accuracy table: the total impulse within 1 %, the minimum and maximum tension below
3 km within 5 % of the reference's mean tension there.  The compilation cache is the
user's (warm after the first run of each spec: run it twice for warm figures; the
"computed in" time of each sweep excludes its start, not its compile).  Results:
benchmarks/results/sweep_fast.json.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import solvers  # noqa: E402
from _common import machine_info, write_result  # noqa: E402

from tether_jax.sweep import report as sweep_report  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "examples" / "sweeps"
COMPUTED = re.compile(
    r"(\d+) computed in (\d+) chunk\(s\) of (\d+) on (\d+) device\(s\), ([\d.]+) s"
)
# the accuracy table's tolerances (benchmarks/solvers.py, also used by stiff.py)
IMPULSE_TOL, ENVELOPE_TOL = solvers.TOL_IMPULSE, solvers.TOL_TENSION


def run_sweep(spec: Path, samples: int, out: Path) -> dict:
    cmd = [sys.executable, "-m", "tether_jax.cli", "sweep", str(spec), "--samples", str(samples)]
    cmd += ["--out", str(out), "--no-progress"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if r.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{r.stderr[-3000:]}")
    m = COMPUTED.search(r.stdout)
    n, chunks, chunk, devices, seconds = m.groups()
    rows = load(out)
    return {
        "spec": str(spec.relative_to(ROOT)),
        "samples": int(n),
        "chunks": int(chunks),
        "chunk": int(chunk),
        "devices": int(devices),
        "computed_s": float(seconds),
        "wall_s": round(wall, 1),
        "retrievals_per_s": round(int(n) / float(seconds), 2),
        "statuses": {s: int(np.sum(rows["status_name"] == s)) for s in set(rows["status_name"])},
        "steps_mean": round(float(np.mean(rows["num_steps"])), 1),
        "steps_max": int(np.max(rows["num_steps"])),
    }


def load(folder: Path) -> dict[str, np.ndarray]:
    """The store's columns (`sweep.report.load`), ordered by sample."""
    cols, _ = sweep_report.load(folder)
    order = np.argsort(cols["sample"])
    return {k: np.asarray(v)[order] for k, v in cols.items()}


def compare(ref: dict, other: dict) -> dict:
    """Sample by sample on the reference's samples: the accuracy table's errors."""
    idx = np.searchsorted(other["sample"], ref["sample"])
    x = {k: v[idx] for k, v in other.items()}
    assert np.all(x["sample"] == ref["sample"])
    mean = ref["mean_tension_below_3km_N"]
    imp = np.abs(x["impulse_total_Ns"] / ref["impulse_total_Ns"] - 1)
    t_min = np.abs(x["min_tension_below_3km_N"] - ref["min_tension_below_3km_N"]) / mean
    t_max = np.abs(x["max_tension_below_3km_N"] - ref["max_tension_below_3km_N"]) / mean
    out = {
        "samples": int(len(ref["sample"])),
        "same_status": int(np.sum(x["status"] == ref["status"])),
        "impulse_rel_max": float(imp.max()),
        "tension_min_below_3km_of_mean_max": float(t_min.max()),
        "tension_max_below_3km_of_mean_max": float(t_max.max()),
        "min_tension_rel_max": float(np.max(np.abs(x["min_tension_N"] / ref["min_tension_N"] - 1))),
    }
    out["meets_table"] = bool(
        out["same_status"] == out["samples"]
        and out["impulse_rel_max"] <= IMPULSE_TOL
        and max(out["tension_min_below_3km_of_mean_max"], out["tension_max_below_3km_of_mean_max"])
        <= ENVELOPE_TOL
    )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=10_000, help="samples of the fast run")
    ap.add_argument("--compare", type=int, default=256, help="samples of the full-model run")
    ap.add_argument("--qs-samples", type=int, default=1024, help="samples of the qs run")
    args = ap.parse_args(argv)
    info = machine_info(jax_info=False)
    runs, stores = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        plan = (
            ("full", "fig4-dispersions.toml", args.compare),
            ("quasi_static", "fig4-dispersions-qs.toml", args.qs_samples),
            ("fast", "fig4-dispersions-fast.toml", args.samples),
        )
        for name, spec, n in plan:
            out = Path(tmp) / name
            runs[name] = run_sweep(SPECS / spec, n, out)
            stores[name] = load(out)
            r = runs[name]
            print(
                f"{name:13s} {r['samples']:6d} samples in {r['computed_s']:7.1f} s "
                f"({r['retrievals_per_s']:.2f}/s, chunk {r['chunk']}, {r['devices']} devices; "
                f"steps mean {r['steps_mean']:.0f}, max {r['steps_max']})",
                flush=True,
            )
    accuracy = {k: compare(stores["full"], stores[k]) for k in ("quasi_static", "fast")}
    for k, a in accuracy.items():
        print(
            f"{k:13s} vs full on {a['samples']}: same status {a['same_status']}, impulse "
            f"{a['impulse_rel_max']:.2e}, envelope {a['tension_min_below_3km_of_mean_max']:.2%} / "
            f"{a['tension_max_below_3km_of_mean_max']:.2%} of the mean: "
            f"{'meets' if a['meets_table'] else 'misses'} the table"
        )
    fast = runs["fast"]
    per_10k = 10_000 / fast["retrievals_per_s"]
    result = {
        "benchmark": "sweep_fast",
        "description": __doc__.strip().splitlines()[0],
        "machine": info,
        "runs": runs,
        "accuracy_vs_full": accuracy,
        "targets": {
            "10,000 Fig. 4 in < 10 min (seconds for 10,000 at the fast run's rate)": round(
                per_10k, 1
            ),
            "met": bool(per_10k < 600 and accuracy["fast"]["meets_table"]),
        },
    }
    path = write_result("sweep_fast", result)
    print(f"10,000 at the fast run's rate: {per_10k:.0f} s; wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
