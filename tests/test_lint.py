"""Lint is part of the suite: `ruff check` over the package, tests, benchmarks, notebooks."""

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_clean():
    # ruff comes with the test extra; a missing ruff is a failure, not a skip
    r = subprocess.run(["ruff", "check", "."], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
