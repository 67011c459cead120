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
    """Make a rename in a folder durable (where the platform allows it).

    Errors of opening or syncing the folder are ignored.

    Args:
        path: the folder.
    """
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
    """Write bytes to a file atomically.

    A temporary file `.tmp-<name>.<pid>` beside it, fsynced, renamed over `path`, and the
    folder fsynced.

    Args:
        path: the file to write (its folder must exist).
        data: the bytes.

    Returns:
        `path` as a `Path`.

    Raises:
        OSError: writing or renaming fails.
    """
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
    """Write an object as indented JSON, atomically (folders created).

    NaN and infinity are written as JSON's NaN/Infinity tokens (Python's reading of them).

    Args:
        obj: a JSON-serializable object.
        path: the file to write.

    Returns:
        `path` as a `Path`.

    Raises:
        TypeError: `obj` is not JSON-serializable.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_bytes_atomic(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def read_checkpoint_json(path, fmt: str, what: str) -> dict:
    """Read a JSON checkpoint and check its "format" tag.

    Args:
        path: the checkpoint file.
        fmt: the expected "format" value (e.g. "tether-jax-tune/1").
        what: the kind of checkpoint, for the messages (e.g. "tuning").

    Returns:
        The checkpoint's dict.

    Raises:
        ValueError: the file is missing, unreadable or not a checkpoint of that format.
    """
    path = Path(path)
    try:
        state = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such checkpoint") from None
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: unreadable checkpoint: {e}") from None
    if not isinstance(state, dict) or state.get("format") != fmt:
        raise ValueError(f"{path}: not a tether-jax {what} checkpoint")
    return state


def write_history_csv(history: dict, path, units: dict[str, str]) -> Path:
    """Write the rows of the saved grid that the retrieval reached as CSV.

    One column per entry of `units`, header `name [unit]`; rows where t is not finite are
    dropped.

    Args:
        history: name -> array over the saved grid (with "t").
        path: the file to write (folders created).
        units: name -> unit, e.g. `tether_jax.solve.HISTORY_UNITS`.

    Returns:
        `path` as a `Path`.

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
    """Read a CSV written by `write_history_csv`.

    Args:
        path: the CSV file.

    Returns:
        name -> column (numpy array); the `[unit]` part of each header is dropped.
    """
    with open(path) as f:
        header = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {h.split(" [")[0]: data[:, i] for i, h in enumerate(header)}
