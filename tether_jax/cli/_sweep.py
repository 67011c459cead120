"""Command-line verbs of the sweeps: `tether-jax sweep SPEC` and `tether-jax report RESULTS`.

`add_commands(subparsers)` registers both on the `add_subparsers()` object of the main
parser.  Bad input raises `ValueError` subclasses (spec, store, report errors), which the
main entry point prints as one line with exit code 2; a chunk failing on a Dask cluster
(`--cluster`) is one line with exit code 1.  Ctrl-C leaves every committed chunk in the
store and the same command resumes.  Warnings (a damaged part moved aside and recomputed,
more than `sweep.INVALID_WARN_FRACTION` invalid rows) are one line each on stderr.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tomllib
from pathlib import Path

from .. import sweep
from ..sweep import report as sweep_report
from ._args import add_cpu_devices, default_cpu_devices, positive_int, set_cpu_devices


def default_out(spec_path) -> Path:
    """The default results store of a spec.

    Args:
        spec_path: the spec file.

    Returns:
        out/sweeps/<spec file name without its suffix>.
    """
    return Path("out") / "sweeps" / Path(spec_path).stem


def _run(spec, out, args):
    """The embedded run, or the Dask one with --cluster (imported only then); None when a
    chunk failed on the cluster (printed as one line)."""

    if args.cluster is None:
        return sweep.run_sweep(
            spec, out, samples=args.samples, chunk=args.chunk, progress=args.progress
        )

    from ..sweep import cluster as sweep_cluster  # imports Dask: only with --cluster

    if args.cluster == sweep_cluster.LOCAL:  # the workers share this machine's memory
        s = sweep.with_overrides(spec, samples=args.samples, chunk=args.chunk)
        sweep.check_chunk_memory(s.chunk, s.solver, rows=max(s.chunk, 2))
    try:
        with sweep_cluster.connect(args.cluster) as client:
            return sweep_cluster.run_sweep_cluster(
                spec, out, client, samples=args.samples, chunk=args.chunk, progress=args.progress
            )
    except sweep_cluster.ChunkFailedError as e:  # a runtime failure, not bad input
        print(f"tether-jax: error: {e}", file=sys.stderr)
        return None


def spec_chunk(path) -> int | None:
    """The chunk a spec file asks for, read without JAX.

    Args:
        path: the spec's TOML file.

    Returns:
        Its `chunk` (the `SweepSpec` default when absent), or None when the file cannot
        be read or the value is not a positive integer (`load_spec` then reports it).
    """
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError):
        return None
    default = next(f.default for f in dataclasses.fields(sweep.SweepSpec) if f.name == "chunk")
    chunk = data.get("chunk", default)
    return chunk if isinstance(chunk, int) and chunk > 0 else None


def choose_devices(args) -> None:
    """Split the CPU into JAX devices for `sweep`, before JAX starts: `--cpu-devices`, or
    by default one per usable core, at most one per `MIN_ROWS_PER_DEVICE` samples of the
    chunk (`--chunk`, else the spec's); nothing with `--cluster`.

    Args:
        args: the parsed arguments of `sweep`.

    Raises:
        ValueError: `--cpu-devices` after JAX started (not from the command line).
    """
    if args.cpu_devices is not None:
        set_cpu_devices(args.cpu_devices)
    elif args.cluster is None:  # every usable core by default (docs/sweeps.md)
        chunk = args.chunk if args.chunk is not None else spec_chunk(args.spec)
        set_cpu_devices(default_cpu_devices(chunk), default=True)


def cmd_sweep(args) -> int:
    """`tether-jax sweep`: run or resume a sweep (in process, or on Dask with --cluster).

    Args:
        args: the parsed arguments.

    Returns:
        0, or 1 when a chunk failed on the cluster (printed as one line).

    Raises:
        ValueError: --cpu-devices with --cluster, or the errors of `run_sweep` and
            `run_sweep_cluster` (spec, store, memory, cluster: all `ValueError`s).
        KeyboardInterrupt: after Ctrl-C (committed chunks are kept; one line on stderr).
    """
    if args.cluster is not None and args.cpu_devices is not None:
        raise ValueError(
            "--cpu-devices applies to the embedded run; with --cluster each "
            "worker uses its own devices"
        )
    choose_devices(args)  # before anything starts JAX (loading the spec does)
    spec = sweep.load_spec(args.spec)
    out = Path(args.out) if args.out else default_out(args.spec)
    try:
        run = _run(spec, out, args)
    except KeyboardInterrupt:
        print(
            f"tether-jax: sweep interrupted; committed chunks are kept in {out}/ and "
            f"the same command resumes",
            file=sys.stderr,
        )
        raise
    if run is None:  # a chunk failed on the cluster (reported)
        return 1
    result = {
        "store": str(run.path),
        "samples": run.samples,
        "already_done": run.done_before,
        "computed": run.computed,
        "chunks": run.chunks,
        "chunk": run.chunk,
        "devices": run.devices,
        "workers": run.workers,
        "cluster": run.cluster,
        "seconds": round(run.seconds, 3),
        "samples_per_second": None if run.computed == 0 else round(run.rate, 4),
        "status_counts": run.status_counts,
        "invalid": run.invalid,
        "invalid_fraction": round(run.invalid_fraction, 6),
        "repaired_parts": run.repaired,
        "warning": run.warning,
    }
    if run.warning is not None:
        print(f"tether-jax: warning: {run.warning}", file=sys.stderr)
    if args.json:
        print(json.dumps(result))
    else:
        counts = ", ".join(f"{k} {v}" for k, v in run.status_counts.items() if v) or "none"
        where = f"{run.devices} device(s)"
        if run.cluster is not None:
            where += f" of {run.workers} Dask worker(s) at {run.cluster}"
        print(
            f"sweep {spec.scenario}: {run.samples} samples in {run.path}/ "
            f"({run.done_before} already there, {run.computed} computed in {run.chunks} "
            f"chunk(s) of {run.chunk} on {where}, {run.seconds:.1f} s)"
        )
        print(f"  this run: {counts}")
        print(f"  report: tether-jax report {run.path}")
    return 0


def cmd_report(args) -> int:
    """`tether-jax report`: write a sweep's report (`write_report_and_statistics`).

    Args:
        args: the parsed arguments.

    Returns:
        0.

    Raises:
        ReportError: a bad --x, --y or --color, or a report folder that cannot be written.
        StoreError: a damaged or unreadable store.
    """
    path, stats = sweep_report.write_report_and_statistics(
        args.results, args.out, x=args.x, y=args.y, color=args.color, worst=args.worst
    )
    q = stats["quantiles_reached"].get("impulse_total_Ns", {})
    warning = sweep_report.invalid_note(stats)
    if warning is not None:
        print(f"tether-jax: warning: {args.results}: {warning}", file=sys.stderr)
    if args.json:
        print(
            json.dumps(
                {
                    "report": str(path),
                    "samples": stats["samples"],
                    "p_slack": stats["p_slack"],
                    "impulse_total_Ns_median": q.get("q50"),
                    "invalid_fraction": stats["invalid_fraction"],
                }
            )
        )
    else:
        lo, hi = stats["p_slack_ci95"]
        med = "n/a (none reached)" if "q50" not in q else f"{q['q50']:.5g} N s"
        print(
            f"{stats['samples']} samples; P(slack) = {stats['p_slack']:.4g} "
            f"[{lo:.3g}, {hi:.3g}]; median total impulse (reached) {med}"
        )
        print(f"  wrote {path} (+ PNGs, summary.json)")
    return 0


def add_commands(subparsers) -> None:
    """Register `sweep` and `report`.

    Args:
        subparsers: the `add_subparsers()` object of the main parser.
    """
    s = subparsers.add_parser("sweep", help="run or resume a Monte Carlo sweep (TOML spec)")
    s.add_argument("spec", help="sweep spec (TOML), e.g. examples/sweeps/fig4-dispersions.toml")
    s.add_argument(
        "--samples",
        type=positive_int,
        default=None,
        help="number of samples (overrides the spec; more extends a store)",
    )
    s.add_argument(
        "--out", default=None, help="results store folder (default: out/sweeps/<spec name>/)"
    )
    s.add_argument(
        "--chunk",
        type=positive_int,
        default=None,
        help="samples per vmapped batch (overrides the spec; bounds memory)",
    )
    add_cpu_devices(
        s,
        "each chunk sharded over them; default: one per usable core, at most one per 4 "
        "samples of the chunk",
    )
    s.add_argument(
        "--cluster",
        default=None,
        metavar="ADDRESS|local",
        help="run the chunks as Dask tasks: 'local' starts 2 worker processes here, an "
        "address (tcp://host:8786) joins a running scheduler (needs the 'cluster' extra)",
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
    r.add_argument("--worst", type=positive_int, default=5, help="rows per worst-case table")
    r.add_argument("--json", action="store_true", help="print the headline as JSON")
    r.set_defaults(func=cmd_report)
