"""Command-line verbs of the sweeps: `tether-jax sweep SPEC` and `tether-jax report RESULTS`.

`add_commands(subparsers)` registers both on the `add_subparsers()` object of the main
parser.  Bad input raises `ValueError` subclasses (spec, store, report errors), which the
main entry point prints as one line with exit code 2; Ctrl-C leaves every committed
chunk in the store and the same command resumes.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .cli import _positive_int  # cli imports this module lazily: no cycle at import time


def default_out(spec_path) -> Path:
    """out/sweeps/<spec file name without .toml>."""
    return Path("out") / "sweeps" / Path(spec_path).stem


def cmd_sweep(args) -> int:
    if args.cpu_devices is not None:
        import jax

        try:
            jax.config.update("jax_num_cpu_devices", args.cpu_devices)
        except RuntimeError:
            raise ValueError("--cpu-devices must be given before JAX starts; set "
                             "XLA_FLAGS=--xla_force_host_platform_device_count=N "
                             "instead") from None  # fmt: skip
    from .sweep import load_spec, run_sweep

    spec = load_spec(args.spec)
    out = Path(args.out) if args.out else default_out(args.spec)
    try:
        run = run_sweep(spec, out, samples=args.samples, chunk=args.chunk,
                        progress=args.progress)  # fmt: skip
    except KeyboardInterrupt:
        print(f"tether-jax: sweep interrupted; committed chunks are kept in {out}/ and "
              f"the same command resumes", file=sys.stderr)  # fmt: skip
        raise
    result = {
        "store": str(run.path),
        "samples": run.samples,
        "already_done": run.done_before,
        "computed": run.computed,
        "chunks": run.chunks,
        "chunk": run.chunk,
        "devices": run.devices,
        "seconds": round(run.seconds, 3),
        "samples_per_second": None if run.computed == 0 else round(run.rate, 4),
        "status_counts": run.status_counts,
    }
    if args.json:
        print(json.dumps(result))
    else:
        counts = ", ".join(f"{k} {v}" for k, v in run.status_counts.items() if v) or "none"
        print(
            f"sweep {spec.scenario}: {run.samples} samples in {run.path}/ "
            f"({run.done_before} already there, {run.computed} computed in {run.chunks} "
            f"chunk(s) of {run.chunk} on {run.devices} device(s), {run.seconds:.1f} s)"
        )
        print(f"  this run: {counts}")
        print(f"  report: tether-jax report {run.path}")
    return 0


def cmd_report(args) -> int:
    from .sweep_report import load, statistics, write_report

    path = write_report(args.results, args.out, x=args.x, y=args.y, color=args.color,
                        worst=args.worst)  # fmt: skip
    cols, meta = load(args.results)
    stats = statistics(cols, [k for k in meta.get("inputs", []) if k in cols], args.worst)
    q = stats["quantiles_reached"].get("impulse_total_Ns", {})
    if args.json:
        print(json.dumps({"report": str(path), "samples": stats["samples"],
                          "p_slack": stats["p_slack"],
                          "impulse_total_Ns_median": q.get("q50")}))  # fmt: skip
    else:
        lo, hi = stats["p_slack_ci95"]
        med = "n/a (none reached)" if "q50" not in q else f"{q['q50']:.5g} N s"
        print(f"{stats['samples']} samples; P(slack) = {stats['p_slack']:.4g} "
              f"[{lo:.3g}, {hi:.3g}]; median total impulse (reached) {med}")  # fmt: skip
        print(f"  wrote {path} (+ PNGs, summary.json)")
    return 0


def add_commands(subparsers) -> None:
    """Register `sweep` and `report` on an argparse subparsers object."""
    s = subparsers.add_parser("sweep", help="run or resume a Monte Carlo sweep (TOML spec)")
    s.add_argument("spec", help="sweep spec (TOML), e.g. examples/sweeps/fig4-dispersions.toml")
    s.add_argument(
        "--samples",
        type=_positive_int,
        default=None,
        help="number of samples (overrides the spec; more extends a store)",
    )
    s.add_argument(
        "--out", default=None, help="results store folder (default: out/sweeps/<spec name>/)"
    )
    s.add_argument(
        "--chunk",
        type=_positive_int,
        default=None,
        help="samples per vmapped batch (overrides the spec; bounds memory)",
    )
    s.add_argument(
        "--cpu-devices",
        type=_positive_int,
        default=None,
        dest="cpu_devices",
        help="split the CPU into N JAX devices and shard each chunk over them",
    )
    s.add_argument(
        "--no-progress", action="store_false", dest="progress", help="hide the progress bar"
    )
    s.add_argument("--json", action="store_true", help="print the outcome as one JSON object")
    s.set_defaults(func=cmd_sweep, progress=True)

    r = subparsers.add_parser("report", help="statistics and plots of a sweep's results")
    r.add_argument("results", help="sweep store folder (or one Parquet file)")
    r.add_argument("--out", default=None, help="report folder (default: RESULTS/_report/)")
    r.add_argument("--x", default=None, help="input on the map's x axis (default: 1st)")
    r.add_argument("--y", default=None, help="input on the map's y axis (default: 2nd)")
    r.add_argument("--color", default="impulse_total_Ns", help="outcome colouring the map")
    r.add_argument("--worst", type=_positive_int, default=5, help="rows per worst-case table")
    r.add_argument("--json", action="store_true", help="print the headline as JSON")
    r.set_defaults(func=cmd_report)
