"""Cost of one gradient of the tuning loss vs one forward solve, per adjoint and batch size.

    python benchmarks/gradients.py                  # ~15 min on the 2-core machine
    python benchmarks/gradients.py --quick          # batch sizes 1 and 8, two adjoints

Case: Fig. 4 with the paper's gains and the spec's dispersions
(examples/sweeps/fig4-dispersions.toml, sample indices 0..B-1), the 23 gain fields of
`tuning.GAIN_FIELDS`, the default objective and `GradConfig` (Dopri8, rtol 1e-6, atol
1e-8, smooth clip 20, gate 100 m).  Two retrieval lengths: 100 km -> 15 km (~1.3k steps;
all batch sizes) and the full 100 km -> 250 m (~11k steps; batch 1, and the checkpoint
counts).  Times are the best of `--repeat` runs after compilation; "forward" is the same
solve and loss without derivatives (`tuning.batch_loss` under jit), "simulate" the
package's `simulate_batch` of the same cases (hard clip, monitors).  Memory: XLA's
buffer allocation of each compiled program (`memory_analysis()`: temporaries +
arguments + outputs), which for a while loop is fixed at compile time and does not
depend on the number of steps taken; and the process's peak RSS after the row.
Results: benchmarks/results/gradients.json (rendered into docs/tuning.md by
`tether-jax tune-report`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import tether_jax as tj
from tether_jax import sweep
from tether_jax import tuning as tu

SPEC = "examples/sweeps/fig4-dispersions.toml"
OUT = Path(__file__).resolve().parent / "results" / "gradients.json"


def _spec(L_final: float):
    spec = sweep.load_spec(SPEC)
    return dataclasses.replace(spec, set={**spec.set, "params.L_final": L_final})


def _best(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best


def _status_mib(key: str) -> float | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def _reset_peak() -> bool:
    """Reset the peak RSS (VmHWM) of this process (Linux), so that the next reading is
    the peak of what runs after compilation."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def measure(
    adjoint: str, batch_size: int, lengths, repeat: int, checkpoints: int | None = None
) -> list[dict]:
    """One compiled program (adjoint, batch size, checkpoints), timed at each retrieval
    length (L_final is traced: no recompilation)."""
    return [
        _measure_one(adjoint, batch_size, L, repeat, checkpoints, i == 0)
        for i, L in enumerate(lengths)
    ]


def _measure_one(adjoint, batch_size, L_final, repeat, checkpoints, simulate):
    spec = _spec(L_final)
    tset = tu.tunables(sweep.base_inputs(spec))
    batch = tu.case_batch(spec, np.arange(batch_size), tset)
    # tolerances as arrays: one compiled program per (adjoint, batch size), any length
    cfg = tu.GradConfig(
        rtol=jnp.asarray(1e-6),
        atol=jnp.asarray(1e-8),
        adjoint=adjoint,
        checkpoints=checkpoints,
        slack_event=adjoint != "backsolve",
    )
    obj = tu.Objective()
    x = jnp.zeros(tset.size)
    fwd = eqx.filter_jit(tu.batch_loss)
    grad = tu.value_and_grad  # jitted; .lower() compiles it ahead of time
    t0 = time.perf_counter()
    jax.block_until_ready(fwd(x, tset, batch, obj, cfg)[0])
    (J, aux), g = grad(x, tset, batch, obj, cfg, None)
    compile_s = time.perf_counter() - t0  # compilation + one run of each
    rss0 = _status_mib("VmRSS")
    reset = _reset_peak()
    t_fwd = _best(lambda: fwd(x, tset, batch, obj, cfg)[0], repeat)
    peak_fwd = _status_mib("VmHWM") if reset else None
    _reset_peak()
    t_grad = _best(lambda: grad(x, tset, batch, obj, cfg, None)[1], repeat)
    peak_grad = _status_mib("VmHWM") if reset else None
    row = {
        "adjoint": adjoint if checkpoints is None else f"{adjoint} ({checkpoints} ckpts)",
        "batch": batch_size,
        "L_final_m": L_final,
        "steps": int(np.max(np.asarray(aux[2]["num_steps"]))),
        "forward_s": t_fwd,
        "gradient_s": t_grad,
        "ratio": t_grad / t_fwd,
        "grad_finite": bool(np.all(np.isfinite(np.asarray(g)))),
        "grad_norm": float(np.linalg.norm(np.asarray(g))),
        "rss_before_mib": rss0,
        "peak_rss_forward_mib": peak_fwd,
        "peak_rss_gradient_mib": peak_grad,
        "compile_s": compile_s,
    }
    if simulate:
        params, scenario = batch.inputs
        run = lambda: tj.simulate_batch(params, scenario, batch_scenario=True).status  # noqa: E731
        jax.block_until_ready(run())
        row["simulate_s"] = _best(run, repeat)
    row["measured"] = time.strftime("%Y-%m-%d %H:%M")
    print(json.dumps(row), flush=True)
    return row


def _child(args) -> int:
    adjoint, batch, ckpts = args.program.split(",")
    lengths = [float(v) for v in args.lengths.split(",")]
    rows = measure(
        adjoint, int(batch), lengths, args.repeat, None if ckpts == "none" else int(ckpts)
    )
    print("ROWS " + json.dumps(rows), flush=True)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument(
        "--update",
        nargs="+",
        default=None,
        metavar="ADJOINT,BATCH,CKPTS",
        help="re-measure only these programs (e.g. checkpoint,1,none) and "
        "replace their rows in the existing results file",
    )
    ap.add_argument("--program", default=None, help=argparse.SUPPRESS)  # child process
    ap.add_argument("--lengths", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.program:
        return _child(args)
    short, full = "15000", "15000,250"
    if args.quick:
        plan = [
            ("checkpoint", 1, "none", full),
            ("checkpoint", 8, "none", short),
            ("forward", 1, "none", short),
        ]
    else:
        plan = [
            ("checkpoint", 1, "none", full),
            ("checkpoint", 64, "none", short),
            ("checkpoint", 256, "none", short),
            ("checkpoint", 1, "100", full),
            ("forward", 1, "none", full),
            ("direct", 1, "none", short),
            ("backsolve", 1, "none", short),
        ]
    rows = []
    if args.update:
        old = json.loads(Path(args.out).read_text())["rows"]
        wanted = {tuple(u.split(",")) for u in args.update}
        plan = [p for p in plan if (p[0], str(p[1]), p[2]) in wanted]
        key = lambda r: (
            r["adjoint"].split(" ")[0],
            str(r["batch"]),  # noqa: E731
            r["adjoint"].split("(")[1].split(" ")[0] if "(" in r["adjoint"] else "none",
        )
        rows = [r for r in old if key(r) not in wanted]
    for adjoint, b, ck, lengths in plan:  # one process per program: clean memory peaks
        repeat = 1 if adjoint == "backsolve" else args.repeat  # minutes per run
        cmd = [
            sys.executable,
            __file__,
            "--program",
            f"{adjoint},{b},{ck}",
            "--lengths",
            lengths,
            "--repeat",
            str(repeat),
        ]
        r = subprocess.run(cmd, capture_output=True, text=True)
        line = [ln for ln in r.stdout.splitlines() if ln.startswith("ROWS ")]
        if r.returncode != 0 or not line:
            print(f"{adjoint} batch {b}: failed\n{r.stderr[-2000:]}", flush=True)
            rows.append({"adjoint": adjoint, "batch": b, "error": r.stderr[-300:]})
            continue
        new = json.loads(line[0][5:])
        for row in new:
            print(json.dumps(row), flush=True)
        rows += new
        _write(args, rows)  # partial results survive an interrupted run
    _write(args, rows)
    print(f"wrote {args.out}")
    return 0


def _write(args, rows) -> None:
    notes = [
        "Memory: the XLA allocation of a compiled solve is fixed by max_steps (100,000) "
        "and the checkpoint count, not by the steps taken (the 15 km and 250 m rows of "
        "one program are the same allocation); `checkpoint` with diffrax's default "
        "keeps ~sqrt(2 max_steps) = 447 checkpoints, fewer checkpoints trade memory "
        "for recomputation once the steps outnumber them.",
        "Machine: shared 2-core CPU (other jobs were running): wall times are noisy to "
        "~2x; the ratio of the gradient to the forward time of the same row, measured "
        "back to back, is the number to read.",
    ]
    out = {
        "description": "Fig. 4, 23 gain fields, default objective, Dopri8 rtol 1e-6 "
        "(times in s, best of "
        f"{args.repeat}; ratio = gradient / forward of the same loss; "
        "rows at L_final = 15 km unless the steps say ~11k, i.e. 250 m).",
        "rows": rows,
        "notes": notes,
        "versions": {
            "jax": jax.__version__,
            "python": platform.python_version(),
            "machine": platform.machine(),
        },
        "date": time.strftime("%Y-%m-%d"),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
