"""Running samples: one chunk as a padded, sharded batch (`run_chunk`), or many in memory
(`run_samples`), as result columns (one row per sample)."""

from __future__ import annotations

import numpy as np

from ..progress import CountProgress
from ..solve import STEP_COLUMNS, SUMMARY_UNITS, Status
from ._devices import batch_runner, devices_for
from ._memory import check_chunk_memory
from ._sampling import Batch, _indices, make_batch
from ._spec import SweepSpec, base_inputs


def run_chunk(spec: SweepSpec, indices, *, chunk: int | None = None, base=None) -> dict:
    """Simulate samples as one padded batch.

    Args:
        spec: the `SweepSpec`.
        indices: the sample indices.
        chunk: rows of the batch (default: the spec's chunk), at least len(indices),
            rounded up by `devices_for`.
        base: the spec's `base_inputs` (computed if None).

    Returns:
        Columns (numpy arrays, one row per sample): sample, the dispersed fields, status,
        status_name, slack, error, the summary (SI; `SUMMARY_UNITS`) and step counts.
    """
    indices = _indices(indices)
    devices, size = devices_for(max(len(indices), spec.chunk if chunk is None else chunk))
    batch = make_batch(spec, indices, size, base)
    status, summary, stats = batch_runner(spec.solver, devices, spec.mode_counts)(*batch.inputs)
    return _columns(batch, status, summary, stats)


def _columns(batch: Batch, status, summary, stats) -> dict:
    n = batch.n
    bad = np.zeros(n, dtype=bool)
    bad[list(batch.invalid)] = True
    status = np.where(bad, int(Status.INVALID_INPUT), status[:n]).astype(np.int32)
    cols: dict[str, np.ndarray] = {"sample": batch.indices.astype(np.int64)}
    cols.update({k: np.asarray(v, dtype=np.float64) for k, v in batch.values.items()})
    cols["status"] = status
    cols["status_name"] = np.array([Status(s).key for s in status], dtype=object)
    cols["slack"] = status == Status.SLACK
    cols["error"] = np.array([batch.invalid.get(r) for r in range(n)], dtype=object)
    keys = [k for k in SUMMARY_UNITS if k in summary] + [
        k for k in summary if k not in SUMMARY_UNITS
    ]
    for k in keys:
        v = np.asarray(summary[k], dtype=np.float64)[:n].copy()
        v[bad] = np.nan
        cols[k] = v
    for k in STEP_COLUMNS:
        v = np.asarray(stats[k]).astype(np.int64)[:n].copy()
        v[bad] = 0
        cols[k] = v
    return cols


def run_samples(
    spec: SweepSpec, indices=None, *, chunk: int | None = None, progress: bool = False
) -> dict:
    """Simulate samples in chunks, in memory (no store).

    Args:
        spec: the `SweepSpec`.
        indices: the sample indices (default: all `spec.samples`).
        chunk: samples per batch (default: the spec's chunk).
        progress: report progress.

    Returns:
        The concatenated columns of `run_chunk`.

    Raises:
        ChunkMemoryError: the chunk needs more memory than is available
            (`check_chunk_memory`).
    """
    indices = np.arange(spec.samples) if indices is None else _indices(indices)
    chunk = spec.chunk if chunk is None else chunk
    check_chunk_memory(chunk, spec.solver)
    base = base_inputs(spec)
    parts = []
    bar = _progress(len(indices), 0, progress, spec.scenario)
    try:
        for s in range(0, len(indices), chunk):
            parts.append(run_chunk(spec, indices[s : s + chunk], chunk=chunk, base=base))
            bar.update(len(parts[-1]["sample"]))
    finally:
        bar.close()
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _progress(total, initial, enabled, name):
    """One progress report per sweep: a bar on a terminal, a line per 10 % otherwise."""
    return CountProgress(f"sweep {name}", total, initial, unit="sample", enabled=enabled)
