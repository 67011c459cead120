"""Memory: a chunk larger than the machine allows is refused before any compute."""

from __future__ import annotations

import os
from pathlib import Path

from ..model import N_STATE
from ..solve import HISTORY_NAMES, N_MONITOR
from ._checks import SweepSpecError
from ._devices import devices_for
from ._spec import SolverSpec

HISTORY_COLUMNS = len(HISTORY_NAMES)  # the rows of Result.history


HOST_WORDS_PER_SAMPLE = 256  # the row's numpy inputs (~70 leaves) and output columns (~45)


MEMORY_SAFETY_FACTOR = 2  # headroom for XLA temporaries and buffers the count misses


MEMORY_FRACTION = 0.5  # share of the available memory one chunk may claim


class ChunkMemoryError(SweepSpecError):
    """The chunk size needs more memory than is available; the message says how much."""


def solver_stages(solver: SolverSpec) -> int:
    """Number of stages of the Runge-Kutta method (Dopri8: 14, Dopri5 and Tsit5: 7).

    Args:
        solver: the `SolverSpec`.

    Returns:
        The number of stages (from the solver's Butcher tableau).
    """
    return len(solver.config().solver.tableau.c) + 1


def estimate_sample_bytes(solver: SolverSpec) -> int:
    """A conservative estimate of the memory one member of a vmapped chunk needs [bytes].

    Counted in float64 words, for an augmented state of n_y = `N_STATE` + `N_MONITOR`
    entries (the model's state plus the running monitors) and s Runge-Kutta stages:

    * per saved point (n_save of them): the SaveAt buffer, n_y + 1 values, twice (the
      while loop's carry and its updated copy), and the `HISTORY_COLUMNS` history rows
      with as many temporaries again, twice: 2 (n_y + 1) + 4 HISTORY_COLUMNS words;
    * per sample: 3 copies (carry, candidate step, selected) of the s + 3 stage-sized
      vectors (the s stage derivatives, y0, y1 and the error estimate), n_y words each;
      plus `HOST_WORDS_PER_SAMPLE` words of host-side inputs and output columns.

    The sum is multiplied by `MEMORY_SAFETY_FACTOR`.  Against XLA:CPU's own buffer
    assignment (`compiled.memory_analysis()`: temporaries + arguments + outputs, per
    extra member of a dopri8 batch) it errs on the large side; the measured ratio is
    checked by tests/test_sweep_cluster.py::test_memory_estimate_and_ordinary_chunks.

    Args:
        solver: the sweep's solver settings (its stages and n_save).

    Returns:
        Bytes per member.
    """
    n_y = N_STATE + N_MONITOR
    per_point = 2 * (n_y + 1) + 4 * HISTORY_COLUMNS
    per_sample = 3 * (solver_stages(solver) + 3) * n_y + HOST_WORDS_PER_SAMPLE
    return 8 * MEMORY_SAFETY_FACTOR * (solver.n_save * per_point + per_sample)


def _meminfo(key: str) -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                name, _, rest = line.partition(":")
                if name == key:
                    return int(rest.split()[0]) * 1024  # kB
    except (OSError, ValueError, IndexError):
        return None
    return None


def _cgroup_headroom() -> int | None:
    """Bytes left under a cgroup v2 memory limit (containers), or None if unlimited."""
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit == "max":
            return None
        used = int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
        return max(int(limit) - used, 0)
    except (OSError, ValueError):
        return None


def available_memory() -> tuple[int, str]:
    """The memory available to a chunk.

    MemAvailable of /proc/meminfo, else the physical memory (sysconf), capped by what a
    cgroup v2 limit leaves.

    Returns:
        (bytes, where the number comes from).
    """
    avail, source = _meminfo("MemAvailable"), "MemAvailable"
    if avail is None:
        avail = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        source = "physical memory"
    headroom = _cgroup_headroom()
    if headroom is not None and headroom < avail:
        avail, source = headroom, "cgroup memory.max headroom"
    return int(avail), source


def _bytes(n: float) -> str:
    """`n` bytes in binary units, e.g. '10.1 GiB'."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


def check_chunk_memory(
    chunk: int,
    solver: SolverSpec,
    *,
    rows: int | None = None,
    available: tuple[int, str] | None = None,
    fraction: float = MEMORY_FRACTION,
    where: str = "",
) -> int:
    """Refuse a chunk that would need more memory than is available.

    Args:
        chunk: the chunk size.
        solver: the `SolverSpec` (for `estimate_sample_bytes`).
        rows: members of the padded batch (default `devices_for(chunk)`).
        available: (bytes, source) (default `available_memory()`).
        fraction: the share of the available memory a chunk may use.
        where: names the machine in the message (e.g. a Dask worker).

    Returns:
        The estimate [bytes].

    Raises:
        ChunkMemoryError: rows x `estimate_sample_bytes` exceeds `fraction` of the
            available memory.
    """
    rows = devices_for(chunk)[1] if rows is None else rows
    per = estimate_sample_bytes(solver)
    avail, source = available_memory() if available is None else available
    budget = int(fraction * avail)
    need = rows * per
    if need > budget:
        padded = f" (padded to {rows} rows)" if rows != chunk else ""
        fit = budget // per
        advice = f"use a chunk of at most {fit}" if fit >= 1 else "free memory first"
        raise ChunkMemoryError(
            f"chunk {chunk}{padded} is larger than memory allows: about {per:,} bytes per "
            f"sample (estimated for n_save={solver.n_save}, {solver.name}) x {rows:,} = "
            f"{_bytes(need)}, but {_bytes(budget)} may be used ({fraction:.0%} of "
            f"{_bytes(avail)} {source}{' on ' + where if where else ''}); {advice}"
        )
    return need
