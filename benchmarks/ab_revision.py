"""A benchmark run against an earlier revision of the package, alternated in one session.

    python benchmarks/ab_revision.py --base HEAD~1 --rounds 2 -- profile_step.py \\
        --batches 256 --stages vector_field step
    python benchmarks/ab_revision.py --base HEAD~1 -- compile_batched.py --repeat 1

This machine's speed moves by ~1.5-2x within an hour, so a speed-up is only a ratio
measured in one run, the two versions in turns.  The base revision is checked out as a
`git worktree` in a temporary folder; each round runs the given benchmark script (this
checkout's copy, from benchmarks/) once with the base revision's `tether_jax` imported
instead of this one (the editable install's import hook is removed and the worktree put
first on the path) and once with this checkout's, in that order, alternating which goes
first from round to round.  The script's stdout of every run is kept; lines that look
like a result row ("batch ... ns/member", "[k/n] case: {json}") are printed as they
come.  Writes benchmarks/results/ab_<script>.json: the revisions, the machine, and each
run's stdout.  The script's own result files, which each run rewrites, are put back as
they were (the A/B's record is its own file).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import AB_IMPORT, machine_info, write_result  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

PROLOGUE = (
    AB_IMPORT
    + """
import os, runpy, sys
tree = os.environ["AB_TREE"]
import tether_jax
assert tether_jax.__file__.startswith(tree), tether_jax.__file__
script = sys.argv[1]
sys.argv = sys.argv[1:]
sys.path.insert(1, os.path.dirname(script))
runpy.run_path(script, run_name="__main__")
"""
)


def _git(*args) -> str:
    return subprocess.run(
        ["git", *args], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout.strip()


def run_once(tree: Path, script: Path, args: list[str]) -> str:
    """The script's stdout, run with the `tether_jax` of `tree`."""
    env = dict(os.environ, AB_TREE=str(tree))
    proc = subprocess.run(
        [sys.executable, "-c", PROLOGUE, str(script), *args],
        env=env,
        capture_output=True,
        text=True,
        check=False,
        cwd=ROOT,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"{script.name} with {tree} failed:\n{proc.stderr[-3000:]}")
    return proc.stdout


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", required=True, help="the earlier revision (git rev)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("script", help="a script of benchmarks/ (e.g. profile_step.py)")
    ap.add_argument("args", nargs=argparse.REMAINDER, help="its arguments (after --)")
    args = ap.parse_args(argv)
    script = ROOT / "benchmarks" / args.script
    if not script.is_file():
        ap.error(f"no benchmark {script}")
    bench_args = args.args[1:] if args.args[:1] == ["--"] else args.args
    base_rev = _git("rev-parse", args.base)
    head_rev = _git("rev-parse", "HEAD")
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no", "tether_jax"))
    runs = []
    results = ROOT / "benchmarks" / "results"
    kept = {p: p.read_bytes() for p in results.glob("*") if p.is_file()}
    with tempfile.TemporaryDirectory() as tmp:
        base_tree = Path(tmp) / "base"
        _git("worktree", "add", "--detach", str(base_tree), base_rev)
        try:
            for r in range(args.rounds):
                order = [("base", base_tree), ("this", ROOT)]
                if r % 2:
                    order.reverse()
                for label, tree in order:
                    out = run_once(tree, script, bench_args)
                    runs.append({"round": r + 1, "version": label, "stdout": out})
                    for line in out.splitlines():
                        if "ns/member" in line or line.startswith("["):
                            print(f"round {r + 1} {label}: {line}", flush=True)
        finally:
            _git("worktree", "remove", "--force", str(base_tree))
            for p in results.glob("*"):  # the runs' own result files: as they were
                if p in kept:
                    p.write_bytes(kept[p])
                elif p.is_file():
                    p.unlink()
    path = write_result(
        f"ab_{script.stem}",
        {
            "benchmark": f"{args.script} against an earlier revision, alternated "
            "(benchmarks/ab_revision.py)",
            "machine": machine_info(jax_info=False),
            "command": "python benchmarks/ab_revision.py "
            + " ".join(argv if argv is not None else sys.argv[1:]),
            "base": base_rev,
            "this": head_rev + (" with uncommitted changes to tether_jax" if dirty else ""),
            "runs": runs,
        },
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
