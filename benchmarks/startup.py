"""Time to first result, cold and warm: what JAX's persistent compilation cache saves.

    python benchmarks/startup.py [--repeat 2] [--no-notebook] [--quick] [--only CASE ...]
                                 [--interleave]

Each case runs as a new process (a user's command line), first with an empty cache
folder (cold: every program compiled), then again with the folder the first run filled
(warm: programs loaded); with --interleave every case runs cold first and then the warm
runs go in turns (A B A B ...), so that a drift of the machine's speed falls on all of
them alike (how two cases should be compared).  Cases:

* `tether-jax simulate fig4` (target: warm <= 5 s from command start to the summary);
* `tether-jax simulate fig2 --longitudinal quasi_static`;
* the same fig4 command with TETHER_JAX_EXPORTS=off: the baseline of the exported
  programs (`tether_jax/solve/_exported.py`), which a warm process loads instead of
  tracing and lowering the solve again;
* the same fig4 command with EQX_ON_ERROR=raise: equinox's runtime checks stay host
  callbacks, which JAX does not write to its cache, so warm is no faster than cold (the
  reason tether_jax defaults EQX_ON_ERROR to "nan", `tether_jax/_runtime.py`);
* `python -c "import tether_jax"` (the floor: imports only);
* the first notebook, executed by nbclient (skipped with --no-notebook).

Prints a table and writes benchmarks/results/startup.json with the machine and versions.
Run it on an otherwise idle machine: the numbers are wall times.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "notebooks" / "01_reproduce_paper.ipynb"
RUN_NOTEBOOK = """
import sys, nbformat
from nbclient import NotebookClient
nb = nbformat.read(sys.argv[1], as_version=4)
NotebookClient(nb, timeout=1800, kernel_name="python3",
               resources={"metadata": {"path": sys.argv[2]}}).execute()
"""


def cases(args) -> dict[str, tuple[list[str], dict]]:
    exe = [sys.executable, "-m", "tether_jax.cli"]
    out = {
        "import tether_jax": ([sys.executable, "-c", "import tether_jax"], {}),
        "simulate fig4": (exe + ["simulate", "fig4", "--no-progress"], {}),
        "simulate fig2 quasi-static": (
            exe + ["simulate", "fig2", "--longitudinal", "quasi_static", "--no-progress"],
            {},
        ),
        "simulate fig4, exported programs off": (
            exe + ["simulate", "fig4", "--no-progress"],
            {"TETHER_JAX_EXPORTS": "off"},
        ),
        "simulate fig4, EQX_ON_ERROR=raise": (
            exe + ["simulate", "fig4", "--no-progress"],
            {"EQX_ON_ERROR": "raise"},
        ),
    }
    if not args.no_notebook:
        out["notebook 01"] = (
            [sys.executable, "-c", RUN_NOTEBOOK, str(NOTEBOOK), str(NOTEBOOK.parent)],
            {"MPLBACKEND": "agg"},
        )
    if args.quick:
        keep = ("import tether_jax", "simulate fig4", "simulate fig4, exported programs off")
        out = {k: v for k, v in out.items() if k in keep}
    if args.only:
        unknown = set(args.only) - set(out)
        if unknown:
            raise SystemExit(f"unknown case(s) {sorted(unknown)}; cases: {sorted(out)}")
        out = {k: v for k, v in out.items() if k in args.only}
    return out


SUMMARY_END = "solver steps"  # the last line of `simulate`'s printed summary


def timed(cmd: list[str], env: dict, cwd: Path) -> tuple[float, float | None]:
    """(the command's wall time, the time at which its summary was printed, or None)."""
    t0 = time.perf_counter()
    summary = None
    with tempfile.TemporaryFile("w+") as err:
        p = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=err, text=True)
        for line in p.stdout:
            if summary is None and SUMMARY_END in line:
                summary = time.perf_counter() - t0
        rc = p.wait()
        seconds = time.perf_counter() - t0
        if rc:
            err.seek(0)
            raise RuntimeError(f"{' '.join(cmd)} failed ({rc}):\n{err.read()[-3000:]}")
    return seconds, summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2, help="warm runs per case (median)")
    ap.add_argument("--no-notebook", action="store_true")
    ap.add_argument(
        "--interleave",
        action="store_true",
        help="all cases cold first, then their warm runs in turns (a fair comparison)",
    )
    ap.add_argument("--quick", action="store_true", help="imports and simulate fig4 only")
    ap.add_argument(
        "--only",
        action="append",
        metavar="CASE",
        help="run this case (repeatable; e.g. 'notebook 01'); the results file is not written",
    )
    args = ap.parse_args(argv)
    info = machine_info(jax_info=False)
    selected = cases(args)
    rows = []
    with contextlib.ExitStack() as stack:
        folders = {
            name: (
                stack.enter_context(tempfile.TemporaryDirectory()),
                stack.enter_context(tempfile.TemporaryDirectory()),
            )
            for name in selected
        }

        def run(name):
            cmd, extra = selected[name]
            cache, work = folders[name]
            env = {**os.environ, "TETHER_JAX_CACHE_DIR": cache, "TETHER_JAX_NOTEBOOK_OUT": work}
            env.update(extra)
            env.pop("JAX_COMPILATION_CACHE_DIR", None)
            return timed(cmd, env, Path(work))

        # --interleave: every case cold, then the warm runs in turns (A B A B ...), so a
        # drift of the machine's speed during the run falls on all cases alike
        order = list(selected)
        cold = {}
        warm = {name: [] for name in order}
        if args.interleave:
            for name in order:
                cold[name] = run(name)
            for _ in range(args.repeat):
                for name in order:
                    warm[name].append(run(name))
        else:
            for name in order:
                cold[name] = run(name)
                warm[name] = [run(name) for _ in range(args.repeat)]
        for name in order:
            cmd, extra = selected[name]
            cache = folders[name][0]
            entries = len([p for p in Path(cache).iterdir() if p.is_file()])
            exported = Path(cache) / "exported"
            programs = len(os.listdir(exported)) if exported.is_dir() else 0
            (cold_s, cold_summary), runs = cold[name], warm[name]
            row = {
                "case": name,
                "cold_s": round(cold_s, 2),
                "warm_s": round(statistics.median(w for w, _ in runs), 2),
                "warm_runs_s": [round(w, 2) for w, _ in runs],
                "cache_entries": entries,
                "exported_programs": programs,
                "env": extra,
            }
            if cold_summary is not None:  # a `simulate`: also the time to its summary
                row["cold_to_summary_s"] = round(cold_summary, 2)
                row["warm_to_summary_s"] = round(statistics.median(s for _, s in runs), 2)
                row["warm_runs_to_summary_s"] = [round(s, 2) for _, s in runs]
            rows.append(row)
            to_summary = (
                f", summary at {row['warm_to_summary_s']:.1f} s"
                if "warm_to_summary_s" in row
                else ""
            )
            print(
                f"{name:36s} cold {cold_s:7.1f} s   warm {row['warm_s']:6.1f} s{to_summary}   "
                f"({entries} cache entries, {programs} exported programs)",
                flush=True,
            )
    target = next((r for r in rows if r["case"] == "simulate fig4"), None)
    result = {
        "benchmark": "startup",
        "description": __doc__.strip().splitlines()[0],
        "machine": info,
        "rows": rows,
        "interleaved": bool(args.interleave),
        "targets": {
            "simulate fig4 warm <= 5 s (command start to the summary)": (
                None if target is None else target["warm_to_summary_s"] <= 5.0
            )
        },
    }
    if not (args.quick or args.only):
        print(f"wrote {write_result('startup', result)}")
    else:  # a part of the table: kept beside the full one, not over it
        print(f"wrote {write_result('startup-partial', result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
