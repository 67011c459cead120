"""The run loop of a sweep: resume from the store, run the chunks still to do, commit each
atomically, count statuses, report progress, stop cleanly on Ctrl-C."""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..solve import Status
from ._devices import devices_for
from ._execute import _progress, run_chunk
from ._memory import check_chunk_memory
from ._spec import SweepSpec, base_inputs, with_overrides
from .store import SweepStore


def _counts_note(counts: dict[str, int]) -> str:
    return ", ".join(f"{Status.from_key(k).label} {v}" for k, v in counts.items() if v)


class _StopRequest:
    """First SIGINT: note it (the loop stops after committing the chunk in flight);
    second: KeyboardInterrupt at once.  Only in the main thread; restores the handler."""

    def __init__(self):
        self.requested = False
        self._old = None
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print(
            "\ntether-jax: stopping after the chunk in flight is committed "
            "(Ctrl-C again to abort it)",
            file=sys.stderr,
        )

    def restore(self):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            self._old = None


INVALID_WARN_FRACTION = 0.10  # a store with more invalid_input rows than this is flagged


@dataclass
class SweepRun:
    """What `run_sweep` (or `cluster.run_sweep_cluster`) did.

    Attributes:
        path: the store's directory.
        samples: the samples the store holds.
        done_before: the samples already in the store when this call started.
        computed: the samples this call computed.
        chunks: the chunks this call committed.
        seconds: the time spent computing [s] (on a cluster: wall time from the first
            submission to the last commit).
        status_counts: {`Status` key: count} of this call's samples.
        devices: the JAX devices a chunk was sharded over.
        chunk: the rows of a compiled chunk.
        workers: Dask workers (0: the embedded, in-process run).
        cluster: the Dask scheduler's address, or None.
        invalid: INVALID_INPUT rows in the whole store (of `samples`); `warning` says so
            above `INVALID_WARN_FRACTION`.
        repaired: the damaged parts that were moved aside and recomputed.
    """

    path: Path
    samples: int
    done_before: int
    computed: int
    chunks: int
    seconds: float
    status_counts: dict[str, int]
    devices: int
    chunk: int
    workers: int = 0  # Dask workers (0: the embedded, in-process run)
    cluster: str | None = None  # the Dask scheduler's address, or None
    invalid: int = 0  # INVALID_INPUT rows in the whole store (of `samples`)
    repaired: list[str] = field(default_factory=list)  # damaged parts moved aside, redone

    @property
    def rate(self) -> float:
        """Samples computed per second of `seconds` (NaN when `seconds` is 0)."""
        return self.computed / self.seconds if self.seconds > 0 else float("nan")

    @property
    def invalid_fraction(self) -> float:
        """`invalid` / `samples` (0 for an empty store)."""
        return self.invalid / self.samples if self.samples else 0.0

    @property
    def warning(self) -> str | None:
        """One line when more than `INVALID_WARN_FRACTION` of the rows are invalid, else None."""
        if self.invalid_fraction <= INVALID_WARN_FRACTION:
            return None
        return (
            f"{self.invalid:,} of {self.samples:,} samples ({self.invalid_fraction:.1%}) in "
            f"{self.path}/ are invalid_input (more than {INVALID_WARN_FRACTION:.0%}): their "
            f"drawn values fail validation and were not simulated; the 'error' column says "
            f"why (tether-jax report {self.path})"
        )


def todo_samples(spec: SweepSpec, done: np.ndarray) -> np.ndarray:
    """The sample indices of `spec` still to compute.

    Args:
        spec: the sweep.
        done: the sample indices already in the store.

    Returns:
        The indices in 0 .. spec.samples - 1 not in `done`, sorted (int64).
    """
    return np.setdiff1d(np.arange(spec.samples, dtype=np.int64), done)


def status_counts() -> dict[str, int]:
    """A zero count per status.

    Returns:
        {`Status` key: 0} for every `Status`.
    """
    return {s.key: 0 for s in Status}


def count_statuses(counts: dict[str, int], status) -> None:
    """Add a chunk's status column to `counts`, in place.

    Args:
        counts: {`Status` key: count}, as from `status_counts`.
        status: the chunk's status codes (`Status` values).
    """
    for st in status:
        counts[Status(int(st)).key] += 1


class AbstractExecutor:
    """How the chunks of a sweep are computed.

    The one run loop (`run_into_store`) asks an executor for its chunk size and checks,
    then hands it the chunks still to do and commits what it yields.  Subclasses define
    `check`, `rows`, `describe` and `run`.

    Attributes:
        rows: the samples per chunk (set by `check`).
        devices: the JAX devices a chunk is sharded over (set by `check`).
        workers: Dask workers (0: in-process).
        cluster: the Dask scheduler's address, or None.
        stopped: set by `run` when it left chunks undone.
    """

    rows: int
    devices: int
    workers: int = 0
    cluster: str | None = None
    stopped: bool = False

    def check(self, spec: SweepSpec) -> None:
        """Validate before any compute (e.g. memory) and set `rows` and `devices`.

        Args:
            spec: the sweep.
        """
        raise NotImplementedError

    def describe(self) -> str:
        """A short description of where the chunks run, for the progress line."""
        raise NotImplementedError

    def run(self, spec: SweepSpec, chunks, stop):
        """Compute the chunks, yielding each as it is done, in any order.

        Stops handing out new chunks once `stop.requested` (the chunks in flight are still
        yielded) and sets `self.stopped` when it left chunks undone.

        Args:
            spec: the sweep.
            chunks: the sample indices of each chunk still to do (`plan_chunks`).
            stop: the stop request; `stop.requested` is set by the first Ctrl-C.

        Returns:
            A generator of (samples, columns, compute seconds or None).
        """
        raise NotImplementedError


class LocalExecutor(AbstractExecutor):
    """The chunks run here, one after another, each sharded over this process's JAX devices.

    The compiled chunk is `devices_for`'s size: a multiple of the device count, at least 2
    rows per device.  `check` also raises `ChunkMemoryError` when the chunk does not fit
    in memory (`check_chunk_memory`).
    """

    def check(self, spec: SweepSpec) -> None:
        """Set `rows` and `devices` (`devices_for`), check the memory, build the base inputs.

        Args:
            spec: the sweep.

        Raises:
            ChunkMemoryError: the chunk does not fit in memory (`check_chunk_memory`).
        """
        devices, self.rows = devices_for(spec.chunk)
        self.devices = len(devices)
        check_chunk_memory(spec.chunk, spec.solver, rows=self.rows)
        self._base = base_inputs(spec)

    def describe(self) -> str:
        """The device count ("<n> device(s)"), for the progress line."""
        return f"{self.devices} device(s)"

    def run(self, spec: SweepSpec, chunks, stop):
        """Run the chunks in order (`run_chunk`), yielding each with its compute seconds;
        after `stop.requested`, stop before the next chunk (see `AbstractExecutor.run`)."""
        for k, idx in enumerate(chunks):
            t0 = time.perf_counter()
            cols = run_chunk(spec, idx, chunk=self.rows, base=self._base)
            yield idx, cols, time.perf_counter() - t0
            if stop.requested and k + 1 < len(chunks):
                self.stopped = True
                return


def plan_chunks(todo: np.ndarray, size: int) -> list[np.ndarray]:
    """Cut the samples still to do, in order, into chunks.

    Args:
        todo: the sample indices still to do.
        size: the samples per chunk.

    Returns:
        A list of index arrays of `size` samples each (the last shorter).
    """
    return [todo[s : s + size] for s in range(0, len(todo), size)]


def run_into_store(
    spec: SweepSpec,
    out,
    executor: AbstractExecutor,
    *,
    progress: bool = True,
    on_chunk: Callable[[dict], None] | None = None,
) -> SweepRun:
    """The run loop of every sweep (`run_sweep` here, `cluster.run_sweep_cluster` on Dask).

    Checks the executor, opens or resumes the store, runs the chunks still to do through
    the executor and commits each as it arrives, with progress, status counts and a clean
    stop on Ctrl-C (see `run_sweep`).

    Args:
        spec: the sweep.
        out: the store's directory.
        executor: computes the chunks (`LocalExecutor`, or the Dask one).
        progress: show a progress bar.
        on_chunk: called after each commit with {"part": the part's name, "samples": the
            chunk's sample indices, "done": the samples in the store, "total":
            spec.samples}.

    Returns:
        A `SweepRun`.

    Raises:
        ChunkMemoryError: from the executor's check (`check_chunk_memory`).
        StoreError: the store at `out` holds another sweep or is not a store.
        KeyboardInterrupt: after a Ctrl-C, once the chunks in flight are committed.
    """
    executor.check(spec)
    store = SweepStore.create_or_resume(out, spec)
    try:
        done = store.done_samples()
        chunks = plan_chunks(todo_samples(spec, done), executor.rows)
        counts = status_counts()
        bar = _progress(spec.samples, int(np.sum(done < spec.samples)), progress, spec.scenario)
        seconds, n_chunks, t_start = 0.0, 0, time.perf_counter()
        stop = _StopRequest()
        stream = executor.run(spec, chunks, stop)
        try:
            if chunks:
                bar.note(f"compiling, {executor.describe()}")
            for idx, cols, compute_s in stream:
                seconds = seconds + compute_s if compute_s is not None else None
                name = store.commit(cols, spec)
                n_chunks += 1
                count_statuses(counts, cols["status"])
                bar.note(_counts_note(counts))
                bar.update(len(idx))
                if on_chunk is not None:
                    on_chunk(
                        {
                            "part": name,
                            "samples": idx,
                            "done": len(done) + int(sum(counts.values())),
                            "total": spec.samples,
                        }
                    )
            if executor.stopped:
                raise KeyboardInterrupt
        finally:
            stream.close()
            stop.restore()
            bar.close()
        return SweepRun(
            path=store.path,
            samples=store.n_rows,
            done_before=len(done),
            computed=int(sum(counts.values())),
            chunks=n_chunks,
            seconds=time.perf_counter() - t_start if seconds is None else seconds,
            status_counts=counts,
            devices=executor.devices,
            chunk=executor.rows,
            workers=executor.workers,
            cluster=executor.cluster,
            invalid=store.invalid_rows(),
            repaired=list(store.repaired),
        )
    finally:
        store.close()


def run_sweep(
    spec: SweepSpec,
    out,
    *,
    samples: int | None = None,
    chunk: int | None = None,
    progress: bool = True,
    on_chunk: Callable[[dict], None] | None = None,
) -> SweepRun:
    """Run (or resume) a sweep into the store at `out`, in this process.

    Everything is validated before any compute: the spec (and the `samples`/`chunk`
    overrides), the chunk's memory and the store, which must be new, empty, or hold this
    same sweep (same `spec.identity()`); otherwise nothing is touched.  Samples already in
    the store are skipped; the rest run in chunks, each committed atomically.  A committed
    part that fails its checksum (or size, or is missing) is moved aside to `_damaged/`
    and its samples are computed again (one line on stderr).  The first Ctrl-C (SIGINT,
    in the main thread) lets the chunk in flight finish and be committed, then raises
    KeyboardInterrupt; a second one aborts that chunk; kill -9 loses at most the chunk in
    flight.  Running the same call again resumes.

    Args:
        spec: the sweep.
        out: the store's directory.
        samples: overrides `spec.samples`.
        chunk: overrides `spec.chunk`.
        progress: show a progress bar.
        on_chunk: called after each commit with a dict (see `run_into_store`).

    Returns:
        A `SweepRun`.

    Raises:
        SweepSpecError: invalid `samples`/`chunk` overrides.
        ChunkMemoryError: the chunk does not fit in memory (`check_chunk_memory`).
        StoreError: the store at `out` holds another sweep.
        KeyboardInterrupt: after a Ctrl-C, once the chunk in flight is committed.
    """
    spec = with_overrides(spec, samples=samples, chunk=chunk)
    return run_into_store(spec, out, LocalExecutor(), progress=progress, on_chunk=on_chunk)
