"""Scale-out of a sweep on Dask distributed: the chunks of `sweep.run_sweep` as Dask tasks.

One task is one chunk: `compute_chunk` runs `sweep.run_chunk` on a worker, on the same
padded batch (the same compiled, vmapped program) as the embedded path, and returns the
chunk's columns.  The client process is the store's only writer: it commits each chunk
through `SweepStore.commit` (atomic) as it completes, in any order, and skips the chunks
already committed, exactly like `run_sweep`, so a store can be started on one machine and
resumed on a cluster or the other way round, with the same rows bit for bit.

    from tether_jax import sweep
    from tether_jax.sweep import cluster as sweep_cluster
    with sweep_cluster.connect("local") as client:        # or "tcp://scheduler:8786"
        run = sweep_cluster.run_sweep_cluster(spec, "out/my-sweep", client)

A worker that dies (kill -9, out of memory, lost machine) costs the chunk it was
computing: the scheduler sends that task to another worker (up to
`distributed.scheduler.allowed-failures` times, default 3, then the sweep stops with
`ChunkFailedError`; the committed chunks stay and the same call resumes).

Dask is optional: this module imports without it, and `connect` raises a one-line
`ClusterError` naming the `cluster` extra when it is missing.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.metadata
import json
import os
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence

import numpy as np

from ..version import __version__
from ._devices import devices_for
from ._execute import run_chunk
from ._loop import AbstractExecutor, SweepRun, plan_chunks, run_into_store  # noqa: F401
from ._memory import available_memory, check_chunk_memory
from ._spec import SweepSpec, base_inputs, with_overrides

try:  # optional: only the cluster path needs it
    from distributed import WorkerPlugin as _WorkerPlugin
except ImportError:  # pragma: no cover - exercised by the missing-extra test
    _WorkerPlugin = object

LOCAL = "local"
LOCAL_WORKERS = 2
KEY_PREFIX = "tether-jax-chunk"
EXTRA = "cluster"
INSTALL_HINT = "pip install 'tether_jax[cluster]'"
POLL_S = 0.1
WORKER_TIMEOUT_S = 60.0
VERSIONED = ("jax", "jaxlib", "numpy", "diffrax", "equinox", "lineax", "optimistix")


class ClusterError(ValueError):
    """The cluster cannot run this sweep: Dask missing, no scheduler, no workers, workers
    with other versions or too little memory.  Raised before any compute."""


class ChunkFailedError(RuntimeError):
    """A chunk failed on the cluster (its task raised, or it killed its workers too often).
    Chunks committed before are kept; running the same sweep again resumes."""


# ---- connecting ----------------------------------------------------------------------


def import_distributed():
    """Import Dask's `distributed`.

    Returns:
        The `distributed` module.

    Raises:
        ClusterError: it is not installed (naming the extra to install).
    """
    try:
        import distributed
    except ImportError:
        raise ClusterError(
            f"--cluster needs dask[distributed], which is not installed; "
            f"install the '{EXTRA}' extra: {INSTALL_HINT}"
        ) from None
    return distributed


def worker_env(environ: Mapping[str, str]) -> dict[str, str]:
    """The environment of the `local` cluster's worker processes.

    One XLA device each (a forced host device count in XLA_FLAGS is dropped), one
    BLAS/OpenMP thread, and no preallocation of an accelerator's memory by each of several
    processes.

    Args:
        environ: the client's environment (e.g. `os.environ`).

    Returns:
        The variables to set in the workers: XLA_FLAGS, JAX_NUM_CPU_DEVICES,
        XLA_PYTHON_CLIENT_PREALLOCATE and the thread counts.
    """
    flags = [
        f
        for f in environ.get("XLA_FLAGS", "").split()
        if not f.startswith("--xla_force_host_platform_device_count")
    ]
    return {
        "XLA_FLAGS": " ".join(flags),
        "JAX_NUM_CPU_DEVICES": "1",
        "XLA_PYTHON_CLIENT_PREALLOCATE": "false",
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
    }


def cpu_share(cpus: Sequence[int], index: int, n_workers: int) -> list[int]:
    """The CPUs a worker of the `local` cluster gets.

    Args:
        cpus: the CPUs to share (e.g. the affinity mask).
        index: the worker's index, 0 .. n_workers - 1.
        n_workers: the number of workers.

    Returns:
        A contiguous, even share of the sorted `cpus`, or one CPU, round robin, when there
        are at least as many workers as CPUs.
    """
    cpus = sorted(cpus)
    if n_workers >= len(cpus):
        return [cpus[index % len(cpus)]]
    return cpus[index * len(cpus) // n_workers : (index + 1) * len(cpus) // n_workers]


def _pin_process(cpus: Sequence[int]) -> None:
    """Restrict every thread of this process (threads started later inherit it)."""
    for tid in os.listdir("/proc/self/task"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(int(tid), cpus)


class PinCores(_WorkerPlugin):
    """Worker plugin of the `local` cluster: worker i of n runs on its share of the CPUs.

    The share is `cpu_share`'s, so XLA:CPU, which sizes its thread pool to the CPUs a
    process may use, starts one thread per core it owns and n workers never oversubscribe
    the machine.  Re-applied to a worker restarted after a crash (same name, same share).

    Attributes:
        n_workers: the number of workers of the cluster.
    """

    idempotent = True

    def __init__(self, n_workers: int):
        self.n_workers = n_workers

    def setup(self, worker) -> None:
        """Pin the worker's process to its CPUs (nothing for a worker whose name is not
        an int, or without `os.sched_setaffinity`).

        Args:
            worker: the Dask worker.
        """
        if not isinstance(worker.name, int) or not hasattr(os, "sched_setaffinity"):
            return
        with contextlib.suppress(OSError):
            _pin_process(cpu_share(os.sched_getaffinity(0), worker.name, self.n_workers))


def start_local_cluster(n_workers: int = LOCAL_WORKERS):
    """Start a `distributed.LocalCluster` for a sweep.

    Args:
        n_workers: the number of worker processes, each with one thread (one task, hence
            one chunk, at a time) and the environment `worker_env`.

    Returns:
        The `LocalCluster` (no dashboard).

    Raises:
        ClusterError: Dask is missing.
    """
    distributed = import_distributed()
    return distributed.LocalCluster(
        n_workers=n_workers,
        threads_per_worker=1,
        processes=True,
        env=worker_env(os.environ),
        dashboard_address=None,
    )


@contextlib.contextmanager
def connect(
    address: str, *, n_workers: int = LOCAL_WORKERS, timeout: float = WORKER_TIMEOUT_S
) -> Iterator:
    """A context manager that yields a `distributed.Client`.

    Args:
        address: `"local"` starts (and finally closes) a `LocalCluster` of `n_workers`
            processes pinned to their share of the CPUs (`PinCores`); anything else is a
            scheduler address (`tcp://host:8786`, a scheduler file's address, ...), whose
            cluster is left running.
        n_workers: the worker processes of a `"local"` cluster.
        timeout: how long to wait for a scheduler [s].

    Returns:
        The client, closed on exit.

    Raises:
        ClusterError: Dask is missing, or the scheduler cannot be reached within `timeout`.
    """
    distributed = import_distributed()
    if address == LOCAL:
        cluster = start_local_cluster(n_workers)
        try:
            with distributed.Client(cluster) as client:
                client.register_plugin(PinCores(n_workers), name="tether-jax-pin-cores")
                yield client
        finally:
            cluster.close()
        return
    try:
        client = distributed.Client(address, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as e:
        raise ClusterError(
            f"cannot connect to the Dask scheduler at {address!r}: {type(e).__name__}: {e}"
        ) from None
    try:
        yield client
    finally:
        client.close()


# ---- what runs on the workers --------------------------------------------------------


def package_versions() -> dict[str, str]:
    """The versions of the packages that decide the results' bits.

    Returns:
        {package: version} for tether_jax and `VERSIONED` ("missing" if not installed).
    """

    out = {"tether_jax": __version__}
    for name in VERSIONED:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "missing"
    return out


def worker_info(chunk: int) -> dict:
    """What a worker offers; run on each worker before the sweep.

    Args:
        chunk: the spec's chunk size.

    Returns:
        {"versions": `package_versions()`, "x64": float64 enabled, "devices": the device
        count, "platform": the first device's platform, "rows": the padded batch size it
        would run `chunk` as (`devices_for`), "cpus": its CPU count (or None), "memory":
        `available_memory()`, "pid": its process id}.
    """
    import jax

    devices, rows = devices_for(chunk)
    return {
        "versions": package_versions(),
        "x64": bool(jax.config.jax_enable_x64),
        "devices": len(devices),
        "platform": devices[0].platform,
        "rows": rows,
        "cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "memory": available_memory(),
        "pid": os.getpid(),
    }


@functools.lru_cache(maxsize=4)
def _worker_spec(spec_json: str) -> tuple[SweepSpec, tuple]:
    spec = SweepSpec.from_dict(json.loads(spec_json), source="cluster task")
    return spec, base_inputs(spec)


def compute_chunk(
    spec_json: str, spec_hash: str, indices: np.ndarray, size: int
) -> tuple[dict, float]:
    """The Dask task: `sweep.run_chunk` of the samples `indices` as one padded batch.

    The spec travels as JSON (its `to_dict`) and is rebuilt, validated and checked against
    `spec_hash` on the worker.

    Args:
        spec_json: the JSON of `spec.to_dict()`.
        spec_hash: the client's `spec.spec_hash`.
        indices: the chunk's sample indices.
        size: the rows of the padded batch.

    Returns:
        (columns, seconds): the chunk's columns and the compute time [s].

    Raises:
        RuntimeError: the spec rebuilt on the worker has another hash.
    """
    spec, base = _worker_spec(spec_json)
    if spec.spec_hash != spec_hash:
        raise RuntimeError("the spec rebuilt on the worker differs from the client's")
    t0 = time.perf_counter()
    cols = run_chunk(spec, indices, chunk=size, base=base)
    return cols, time.perf_counter() - t0


# ---- the client's side ---------------------------------------------------------------


def chunk_key(first: int, token: str) -> str:
    """The task key of a chunk.

    Args:
        first: the chunk's first sample.
        token: the run's token.

    Returns:
        "tether-jax-chunk-<first>-<token>": unique per run, readable on the dashboard.
    """
    return f"{KEY_PREFIX}-{first}-{token}"


def check_workers(client, spec: SweepSpec, *, timeout: float = WORKER_TIMEOUT_S) -> dict:
    """Wait for a worker and check that every worker can run the sweep.

    Args:
        client: the `distributed.Client`.
        spec: the sweep.
        timeout: how long to wait for a first worker [s].

    Returns:
        {worker address: `worker_info`}.

    Raises:
        ClusterError: no worker joined within `timeout`, or a worker cannot import
            tether_jax, runs other versions than this process (the rows would not be
            bit-identical) or lacks float64.
        ChunkMemoryError: a worker has too little memory for the chunk
            (`check_chunk_memory` against the lower of its available memory and its
            Dask memory limit).
    """
    try:
        client.wait_for_workers(1, timeout=timeout)
    except TimeoutError:
        raise ClusterError(f"no Dask worker joined the scheduler within {timeout:g} s") from None
    try:
        infos = client.run(worker_info, spec.chunk)
    except Exception as e:  # noqa: BLE001 - e.g. ModuleNotFoundError on the workers
        raise ClusterError(
            f"the Dask workers cannot run tether_jax: {type(e).__name__}: {e}"
        ) from None
    mine = package_versions()
    limits = {a: w.get("memory_limit") for a, w in client.scheduler_info()["workers"].items()}
    for addr, info in infos.items():
        diff = [
            f"{k} {v} (here {mine.get(k)})" for k, v in info["versions"].items() if mine.get(k) != v
        ]
        if diff:
            raise ClusterError(
                f"worker {addr} runs other versions than this process: "
                f"{', '.join(diff)}; results would not be bit-identical"
            )
        if not info["x64"]:
            raise ClusterError(f"worker {addr} runs JAX without float64 (jax_enable_x64)")
        avail, source = info["memory"]
        if limits.get(addr) and limits[addr] < avail:
            avail, source = limits[addr], "Dask memory_limit"
        check_chunk_memory(
            spec.chunk,
            spec.solver,
            rows=info["rows"],
            available=(avail, source),
            where=f"worker {addr}",
        )
    return infos


def _in_flight_limit(client) -> int:
    """How many chunks to keep submitted: one per worker thread of the cluster now."""
    return max(1, sum(client.nthreads().values()))


def _run_chunks(
    client, chunks: Mapping[str, np.ndarray], submit: Callable, stop, executor
) -> Iterator:
    """Submit the chunks (key -> samples) in order, keeping one per worker thread in flight
    (re-counted as workers join or leave), and yield each future as it completes.  After
    `stop.requested` (the first Ctrl-C) nothing new is submitted: the chunks in flight
    finish and are yielded, and `executor.stopped` is set.  Closing the generator cancels
    the chunks still in flight."""
    distributed = import_distributed()
    waiting = list(chunks.items())[::-1]  # a stack: pop() takes the next chunk
    running: dict = {}
    ac = None  # as_completed, made with the first future (it takes the client's loop)
    stopped = False
    try:
        while waiting or running:
            if stop.requested and waiting:
                waiting.clear()
                stopped = True
            if waiting and len(running) < _in_flight_limit(client):
                key, idx = waiting.pop()
                fut = running[key] = submit(key, idx)
                if ac is None:
                    ac = distributed.as_completed([fut])
                else:
                    ac.add(fut)
                continue
            batch = ac.next_batch(block=False)
            if not batch:
                time.sleep(POLL_S)
            for fut in batch:
                del running[fut.key]
                yield fut
        executor.stopped = stopped
    finally:
        with contextlib.suppress(Exception):
            client.cancel(list(running.values()))


class DaskExecutor(AbstractExecutor):
    """The chunks run as Dask tasks on `client`'s cluster (`compute_chunk` on a worker).

    They are committed here as they complete, in any order; one chunk per worker thread in
    flight.  Chunks are cut like the embedded run's on one device (`spec.chunk`, at least
    2), and each worker pads its batch for its own devices.

    Attributes:
        client: the `distributed.Client`.
        out: the store's directory, named in the message of a failed chunk.
        infos: {worker address: `worker_info`}, set by `check`.
    """

    def __init__(self, client, out=None):
        self.client = client
        self.out = out  # named in the message of a failed chunk

    def check(self, spec: SweepSpec) -> None:
        """Check the workers (`check_workers`) and set rows, devices, workers, cluster.

        Args:
            spec: the sweep.
        """
        self.infos = check_workers(self.client, spec)
        self.rows = max(spec.chunk, 2)  # what `devices_for` makes of it on one device
        self.devices = sum(i["devices"] for i in self.infos.values())
        self.workers = len(self.infos)
        self.cluster = self.client.scheduler.address

    def describe(self) -> str:
        """The worker count ("<n> worker(s)"), for the progress line."""
        return f"{self.workers} worker(s)"

    def run(self, spec: SweepSpec, chunks, stop):
        """Submit the chunks as tasks and yield each as it completes.

        Args:
            spec: the sweep.
            chunks: the sample indices of each chunk still to do (`plan_chunks`).
            stop: the stop request; no chunk is submitted once `stop.requested`.

        Returns:
            A generator of (samples, columns, None): the compute seconds are None (wall
            time is the measure on a cluster).

        Raises:
            ChunkFailedError: a chunk's task failed (the chunks in flight are cancelled).
        """
        token = uuid.uuid4().hex[:12]  # keys unique per run: no result reused by mistake
        keyed = {chunk_key(int(c[0]), token): c for c in chunks}
        spec_json = json.dumps(spec.to_dict())

        def submit(key, idx):
            return self.client.submit(
                compute_chunk, spec_json, spec.spec_hash, idx, self.rows, key=key, pure=False
            )

        stream = _run_chunks(self.client, keyed, submit, stop, self)
        try:
            for fut in stream:
                idx = keyed[fut.key]
                try:
                    cols, _ = fut.result()
                except Exception as e:  # noqa: BLE001 - re-raised with the chunk named
                    why = " ".join(str(e).split())  # one line
                    raise ChunkFailedError(
                        f"the chunk of samples {idx[0]}..{idx[-1]} failed on the cluster "
                        f"({type(e).__name__}: {why}); committed chunks are kept in "
                        f"{self.out} and the same command resumes"
                    ) from e
                fut.release()
                yield idx, cols, None  # wall time is the measure on a cluster
        finally:
            stream.close()


def run_sweep_cluster(
    spec: SweepSpec,
    out,
    client,
    *,
    samples: int | None = None,
    chunk: int | None = None,
    progress: bool = True,
    on_chunk: Callable[[dict], None] | None = None,
) -> SweepRun:
    """Run (or resume) a sweep into the store at `out` on a Dask cluster.

    The chunks are computed as Dask tasks on `client`'s cluster and committed here as they
    complete (in any order).  Same contract as `run_sweep` (the same run loop,
    `run_into_store`, with a `DaskExecutor`): everything (spec, overrides, workers,
    memory, store) is checked before any compute; committed chunks are skipped; the rows
    are the same bits as the embedded run's.  The first Ctrl-C submits no more: the
    chunks in flight are committed, then KeyboardInterrupt; a second one aborts at once.

    Args:
        spec: the sweep.
        out: the store's directory.
        client: the `distributed.Client` (e.g. from `connect`).
        samples: overrides `spec.samples`.
        chunk: overrides `spec.chunk`.
        progress: show a progress bar.
        on_chunk: called after each commit with a dict (see `run_into_store`).

    Returns:
        A `SweepRun` (its `seconds` the wall time).

    Raises:
        SweepSpecError: invalid `samples`/`chunk` overrides.
        ClusterError: the workers cannot run the sweep (`check_workers`).
        ChunkMemoryError: a worker has too little memory for the chunk.
        StoreError: the store at `out` holds another sweep.
        ChunkFailedError: a chunk failed; the rest are cancelled, what was committed stays.
        KeyboardInterrupt: after a Ctrl-C, once the chunks in flight are committed.
    """
    spec = with_overrides(spec, samples=samples, chunk=chunk)
    executor = DaskExecutor(client, out)
    return run_into_store(spec, out, executor, progress=progress, on_chunk=on_chunk)
