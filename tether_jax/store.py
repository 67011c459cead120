"""Results on disk in standard formats: JSON summaries and CSV time histories."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

HISTORY_UNITS = {
    "theta": "rad",
    "t": "s",
    "L": "m",
    "alpha_minus_pi": "rad",
    "gamma": "rad",
    "A1": "-",
    "A2": "-",
    "B1": "-",
    "B2": "-",
    "C1": "-",
    "C2": "-",
    "T_alpha": "N",
    "T_gamma": "N",
    "T_c": "N",
    "tension_shuttle": "N",
    "tension_subsatellite": "N",
}


def write_json(obj, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=False) + "\n")
    tmp.replace(path)  # atomic: a reader never sees a half-written file
    return path


def write_history_csv(history: dict, path) -> Path:
    """Rows of the saved grid that the retrieval reached; header `name [unit]`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    h = {k: np.asarray(v) for k, v in history.items()}
    keep = np.isfinite(h["t"])
    names = [n for n in HISTORY_UNITS if n in h]
    data = np.column_stack([h[n][keep] for n in names])
    header = ",".join(f"{n} [{HISTORY_UNITS[n]}]" for n in names)
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.10g")
    return path


def read_history_csv(path) -> dict:
    with open(path) as f:
        header = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {h.split(" [")[0]: data[:, i] for i, h in enumerate(header)}
