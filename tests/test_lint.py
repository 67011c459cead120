"""Style the tools keep: `ruff check` and `ruff format --check` over the package, tests,
benchmarks and notebooks, with the formatter's exceptions listed here (a transcription of
the paper's equations and a data table keep their layout)."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the only places the formatter is turned off, and why (docs/architecture.md, "Style")
FORMAT_EXCEPTIONS = {
    "tether_jax/model/_equations.py": "A1-A8 transcription, row layout of the paper",
    "tether_jax/model/_environment.py": "Vallado's Table 8-4, three columns",
    "benchmarks/numpy_port.py": "the NumPy port of the A1-A8 transcription",
}


def _ruff(*args):
    # ruff comes with the test extra; a missing ruff is a failure, not a skip
    return subprocess.run(
        [sys.executable, "-m", "ruff", *args], cwd=ROOT, capture_output=True, text=True
    )


def test_ruff_clean():
    r = _ruff("check", ".")
    assert r.returncode == 0, r.stdout + r.stderr


def test_ruff_format_clean():
    r = _ruff("format", "--check", ".")
    assert r.returncode == 0, "run `ruff format .`:\n" + r.stdout + r.stderr


def test_formatter_exceptions_are_the_listed_ones():
    found = {}
    paths = [*ROOT.glob("tether_jax/**/*.py"), *ROOT.glob("tests/*.py")]
    for path in paths + list(ROOT.glob("benchmarks/*.py")):
        text = path.read_text()
        n = len(re.findall(r"#\s*fmt:\s*skip\b|^\s*#\s*fmt:\s*off\b", text, flags=re.M))
        if n:
            found[path.relative_to(ROOT).as_posix()] = n
    assert set(found) == set(FORMAT_EXCEPTIONS), found
    assert all(n == 1 for n in found.values()), found
