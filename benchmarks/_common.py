"""What every benchmark records beside its figures: the machine, the versions, the load,
and a JSON writer for benchmarks/results/.  Imported by the benchmark scripts only."""

from __future__ import annotations

import contextlib
import datetime
import json
import os
import platform
import sys
from importlib import metadata
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
# prepended to a benchmark's child-process code: with AB_TREE set (benchmarks/ab_revision.py),
# that revision's tether_jax is imported instead of this checkout's editable install
AB_IMPORT = """
import os as _os, sys as _sys
if _os.environ.get("AB_TREE"):
    _sys.meta_path = [f for f in _sys.meta_path if "editable" not in (type(f).__module__ or "")]
    _sys.path.insert(0, _os.environ["AB_TREE"])
"""
PACKAGES = ("jax", "jaxlib", "diffrax", "equinox", "optimistix", "lineax", "optax", "numpy")


def versions() -> dict[str, str]:
    out = {}
    for pkg in PACKAGES:
        with contextlib.suppress(metadata.PackageNotFoundError):
            out[pkg] = metadata.version(pkg)
    return out


def cpu_model() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def machine_info(jax_info: bool = True) -> dict:
    """The machine and software of this run (JAX's backend and devices if imported)."""
    info = {
        "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpus_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "loadavg_at_start": os.getloadavg(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "versions": versions(),
    }
    if jax_info:
        import jax

        info.update(
            jax_backend=jax.default_backend(),
            jax_devices=[str(d) for d in jax.devices()],
            x64=bool(jax.config.jax_enable_x64),
        )
    return info


def write_result(name: str, data: dict) -> Path:
    """benchmarks/results/<name>.json (indented, sorted keys kept as given)."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(data, indent=2) + "\n")
    return path
