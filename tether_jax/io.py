"""Results on disk in standard formats: JSON summaries and CSV time histories, and the one
atomic writer every file of the package goes through (a reader never sees a half-written
file; the data and the rename are fsynced, so a crash leaves the old file or the new)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

TMP_PREFIX = ".tmp-"  # temporary files of `write_bytes_atomic` (and of the sweep store)


def fsync_dir(path: Path) -> None:
    """Make a rename in the folder `path` durable (where the platform allows it)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_bytes_atomic(path, data: bytes) -> Path:
    """Write `data` to `path` atomically: a temporary file `.tmp-<name>.<pid>` beside it,
    fsynced, renamed over `path`, and the folder fsynced."""
    path = Path(path)
    tmp = path.with_name(f"{TMP_PREFIX}{path.name}.{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)
    return path


def write_json(obj, path) -> Path:
    """`obj` as indented JSON at `path` (folders created), atomically.  NaN and infinity
    are written as JSON's NaN/Infinity tokens (Python's reading of them)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_bytes_atomic(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def write_history_csv(history: dict, path, units: dict[str, str]) -> Path:
    """The rows of the saved grid that the retrieval reached, one column per entry of
    `units` (name -> unit, e.g. `tether_jax.solve.HISTORY_UNITS`), header `name [unit]`.

    Raises:
        KeyError: a column of `units` that the history lacks (nothing is dropped silently).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    h = {k: np.asarray(v) for k, v in history.items()}
    keep = np.isfinite(h["t"])
    missing = [n for n in units if n not in h]
    if missing:
        raise KeyError(f"history has no column(s) {', '.join(missing)}")
    data = np.column_stack([h[n][keep] for n in units])
    header = ",".join(f"{n} [{u}]" for n, u in units.items())
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.10g")
    return path


def read_history_csv(path) -> dict:
    with open(path) as f:
        header = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {h.split(" [")[0]: data[:, i] for i, h in enumerate(header)}
