"""Sweeps on Dask distributed (`tether_jax.sweep_cluster`) and the chunk-memory check.

A real `LocalCluster` of 2 worker processes (the `--cluster local` one, pinned to one CPU
each) runs the short Fig. 4 spec of test_sweep.py (100 km -> 15 km, chunks of 4); the
rows must be the embedded run's bit for bit, after a resume, a Ctrl-C, a worker killed
with SIGKILL in the middle of a chunk's integration (0.3 s into its compiled solve), and
one killed as its chunk starts.  Every cluster run uses the chunk-of-4 program, so each
worker compiles it once (in parallel with this process, which computes the local
reference in a thread meanwhile); the worker-killing tests come last, as a restarted
worker is cold.  About 60-120 s on the 2-core development machine, mostly compilation.
"""

import json
import os
import re
import signal
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import jax
import numpy as np
import pytest

pytest.importorskip("distributed")

from test_sweep import SHORT_TOML, assert_columns_equal, short_dict, table_columns  # noqa: E402

from tether_jax import cli, sweep  # noqa: E402
from tether_jax.sweep import ChunkMemoryError, SolverSpec, SweepSpec, _devices, _execute  # noqa: E402  # noqa: E402
from tether_jax.sweep import cluster as sweep_cluster  # noqa: E402
from tether_jax.sweep import store as sweep_store  # noqa: E402
from tether_jax.sweep.cluster import ClusterError  # noqa: E402
from tether_jax.sweep.store import SweepStore  # noqa: E402

ABSURD = 10**9


@pytest.fixture(scope="module")
def spec():
    return SweepSpec.from_dict(short_dict(), source="short")


@pytest.fixture(scope="module")
def started(spec, tmp_path_factory):
    """The local reference sweep, computed in a thread of this process while the
    LocalCluster starts and runs the same sweep: (client, local store, cluster store,
    cluster SweepRun).  The cluster is closed at the end of the module."""
    out = tmp_path_factory.mktemp("cluster")
    ref: dict = {}

    def local():
        try:
            ref["run"] = sweep.run_sweep(spec, out / "local", progress=False)
        except BaseException as e:  # noqa: BLE001 - re-raised below
            ref["error"] = e

    thread = threading.Thread(target=local, name="local-reference")
    thread.start()
    try:
        with sweep_cluster.connect(sweep_cluster.LOCAL) as client:
            run = sweep_cluster.run_sweep_cluster(spec, out / "cluster", client, progress=False)
            thread.join()
            if "error" in ref:
                raise ref["error"]
            yield client, out / "local", out / "cluster", run
    finally:
        thread.join()


@pytest.fixture(scope="module")
def reference(started):
    return table_columns(sweep_store.read_results(started[1]))


def parts_by_samples(path) -> dict:
    return {json.dumps(p["samples"]): p["sha256"] for p in SweepStore.open(path).parts}


# ---- the cluster run equals the embedded run ------------------------------------------


def test_cluster_rows_equal_local_bit_for_bit(started, reference):
    client, local, cluster, run = started
    assert (run.computed, run.chunks, run.chunk, run.workers, run.devices) == (7, 2, 4, 2, 2)
    assert run.cluster == client.scheduler.address
    assert_columns_equal(table_columns(sweep_store.read_results(cluster)), reference)
    meta = sweep_store.read_results(cluster).schema.metadata
    assert meta == sweep_store.read_results(local).schema.metadata
    # the same Parquet bytes chunk by chunk, whatever order the chunks were committed in
    assert parts_by_samples(cluster) == parts_by_samples(local)
    SweepStore.open(cluster).verify()


def test_local_cluster_workers_are_pinned_single_device(started):
    client = started[0]
    info = client.run(sweep_cluster.worker_info, 4)
    assert len(info) == 2
    for w in info.values():
        assert w["devices"] == 1 and w["x64"] and w["rows"] == 4
        assert w["versions"] == sweep_cluster.package_versions()
    cpus = client.run(lambda: sorted(os.sched_getaffinity(0)))
    if len(os.sched_getaffinity(0)) >= 2:  # one CPU each, not the same one
        assert sorted(len(c) for c in cpus.values()) == [1, 1]
        assert len({c[0] for c in cpus.values()}) == 2


def test_cluster_resumes_a_local_store_and_skips_committed_chunks(
    started, spec, reference, tmp_path
):
    client, local, _, _ = started
    out = tmp_path / "store"
    first = sweep.run_sweep(spec, out, samples=4, progress=False)  # chunk 0, here
    assert (first.computed, first.chunks) == (4, 1)
    seen = []
    run = sweep_cluster.run_sweep_cluster(spec, out, client, progress=False, on_chunk=seen.append)
    assert (run.done_before, run.computed, run.chunks) == (4, 3, 1)
    assert [s["samples"].tolist() for s in seen] == [[4, 5, 6]] and seen[0]["done"] == 7
    again = sweep_cluster.run_sweep_cluster(spec, out, client, progress=False)
    assert (again.computed, again.chunks) == (0, 0)
    assert_columns_equal(table_columns(sweep_store.read_results(out)), reference)
    # the part of chunk 0 records samples = 4 in its spec metadata; chunk 1's is the same
    assert parts_by_samples(out)["[[4, 7]]"] == parts_by_samples(local)["[[4, 7]]"]


def test_cluster_ctrl_c_commits_chunks_in_flight_then_resume(started, spec, reference, tmp_path):
    client = started[0]
    out = tmp_path / "store"
    big = short_dict(samples=16)  # 4 chunks: 2 in flight, 2 waiting; the same sweep
    spec16 = SweepSpec.from_dict(big)
    assert spec16.spec_hash == spec.spec_hash

    def ctrl_c(info):
        if info["done"] == 4:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(KeyboardInterrupt):
        sweep_cluster.run_sweep_cluster(spec16, out, client, progress=False, on_chunk=ctrl_c)
    done = SweepStore.open(out).done_samples()
    assert 4 <= len(done) < 16 and len(done) % 4 == 0  # whole chunks only
    run = sweep.run_sweep(spec16, out, progress=False)  # resumed here, on 1 device
    assert run.done_before == len(done) and run.computed == 16 - len(done)
    cols = table_columns(sweep_store.read_results(out))
    assert cols["sample"].tolist() == list(range(16))
    assert_columns_equal({k: v[:7] for k, v in cols.items()}, reference)


# ---- CLI -------------------------------------------------------------------------------


def spec_file(tmp_path) -> Path:
    f = tmp_path / "short.toml"
    f.write_text(SHORT_TOML)
    return f


def test_cli_cluster_address(started, reference, tmp_path, capsys):
    client = started[0]
    out = tmp_path / "cli"
    rc = cli.main(
        [
            "sweep",
            str(spec_file(tmp_path)),
            "--samples",
            "3",
            "--out",
            str(out),
            "--cluster",
            client.scheduler.address,
            "--json",
        ]
    )
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert (res["computed"], res["chunk"], res["workers"]) == (3, 4, 2)
    assert res["cluster"] == client.scheduler.address
    assert_columns_equal(
        table_columns(sweep_store.read_results(out)), {k: v[:3] for k, v in reference.items()}
    )
    rc = cli.main(
        [
            "sweep",
            str(spec_file(tmp_path)),
            "--samples",
            "3",
            "--out",
            str(out),
            "--cluster",
            client.scheduler.address,
            "--no-progress",
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0 and "3 already there, 0 computed" in text, text
    assert f"of 2 Dask worker(s) at {client.scheduler.address}" in text, text


def one_line_error(captured) -> str:
    """The one line of stderr (from capsys, or the text) that is tether-jax's error."""
    err = captured if isinstance(captured, str) else captured.readouterr().err
    ours = [line for line in err.splitlines() if line.startswith("tether-jax")]
    assert len(ours) == 1 and ours[0].startswith("tether-jax: error: "), err
    assert "Traceback" not in err, err
    return ours[0]


def test_cli_cluster_errors(tmp_path, capsys, monkeypatch):
    f, out = spec_file(tmp_path), tmp_path / "never"
    rc = cli.main(["sweep", str(f), "--out", str(out), "--cluster", "local", "--cpu-devices", "2"])
    assert rc == 2 and "--cpu-devices" in one_line_error(capsys)
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if dask were not installed
    with pytest.raises(ClusterError, match=r"tether_jax\[cluster\]"):
        sweep_cluster.import_distributed()
    rc = cli.main(["sweep", str(f), "--out", str(out), "--cluster", "local"])
    assert rc == 2
    err = one_line_error(capsys)
    assert "dask[distributed]" in err and "'cluster' extra" in err
    assert not out.exists()


# ---- the memory check ------------------------------------------------------------------


def test_absurd_chunk_is_rejected_before_any_compute(spec, tmp_path, capsys, monkeypatch):
    out = tmp_path / "never"
    per = sweep.estimate_sample_bytes(spec.solver)
    with pytest.raises(ChunkMemoryError) as e:
        sweep.run_sweep(spec, out, chunk=ABSURD, progress=False)
    msg = str(e.value)
    assert f"chunk {ABSURD}" in msg and f"{per:,} bytes per sample" in msg
    assert "MemAvailable" in msg or "physical memory" in msg or "cgroup" in msg
    assert "\n" not in msg and not out.exists()
    with pytest.raises(ChunkMemoryError, match=f"chunk {ABSURD}"):
        sweep.run_samples(spec, chunk=ABSURD)
    monkeypatch.setattr(sweep_cluster, "connect", None)  # no cluster may be started
    for extra in ([], ["--cluster", "local"]):
        rc = cli.main(
            [
                "sweep",
                str(spec_file(tmp_path)),
                "--chunk",
                str(ABSURD),
                "--out",
                str(out),
                "--no-progress",
                *extra,
            ]
        )
        assert rc == 2
        err = one_line_error(capsys)
        assert f"chunk {ABSURD}" in err and "bytes per sample" in err and "may be used" in err
        assert not out.exists()


def test_absurd_chunk_is_rejected_by_the_workers(started, spec, tmp_path):
    client, out = started[0], tmp_path / "never"
    with pytest.raises(ChunkMemoryError, match=f"chunk {ABSURD} .* on worker tcp://"):
        sweep_cluster.run_sweep_cluster(spec, out, client, chunk=ABSURD, progress=False)
    assert not out.exists()


def test_memory_estimate_and_ordinary_chunks():
    small, default = SolverSpec(n_save=11), SolverSpec()
    assert sweep.solver_stages(default) == 14 and sweep.solver_stages(SolverSpec(name="tsit5")) == 7
    # conservative against XLA:CPU's measured buffers per member (see the docstring)
    assert sweep.estimate_sample_bytes(small) > 2.5 * 16_300
    assert sweep.estimate_sample_bytes(default) > 2.5 * 325_000
    assert sweep.estimate_sample_bytes(SolverSpec(n_save=2001)) > 2.4 * 1_620_000
    for chunk, solver in ((4, small), (64, default), (256, default)):
        need = sweep.check_chunk_memory(chunk, solver)
        assert need == chunk * sweep.estimate_sample_bytes(solver)
    avail = (10 * sweep.estimate_sample_bytes(small), "test memory")
    assert sweep.check_chunk_memory(5, small, available=avail) > 0  # 5 x <= 50 % of 10 x
    with pytest.raises(
        ChunkMemoryError,
        match=r"chunk 6 .* \(50% of .* test memory\); "
        r"use a chunk of at most 5$",
    ):
        sweep.check_chunk_memory(6, small, available=avail)


def test_pure_helpers():
    assert sweep_cluster.cpu_share(range(8), 1, 2) == [4, 5, 6, 7]
    assert sweep_cluster.cpu_share([0, 1], 0, 2) == [0]
    assert sweep_cluster.cpu_share([0, 1], 2, 3) == [0]  # more workers than CPUs
    env = sweep_cluster.worker_env(
        {"XLA_FLAGS": "--xla_force_host_platform_device_count=4 --xla_dump_to=/tmp/x"}
    )
    assert env["XLA_FLAGS"] == "--xla_dump_to=/tmp/x" and env["OMP_NUM_THREADS"] == "1"
    chunks = sweep_cluster.plan_chunks(np.array([0, 1, 2, 5, 6, 9, 10]), 3)
    assert [c.tolist() for c in chunks] == [[0, 1, 2], [5, 6, 9], [10]]
    assert sweep_cluster.chunk_key(4, "ab") == "tether-jax-chunk-4-ab"


# ---- a worker killed in the middle of the sweep (last: the restarted worker is cold) ---

KEY = sweep_cluster.KEY_PREFIX
# the kill lands this fraction into the chunk's solve, timed on the same worker just before
# (a fixed delay does not: the solve took 1.2-1.5 s on one machine, 0.19 s on another)
KILL_AT = 0.3


def live_worker_pids(client, n: int = 2, timeout: float = 120.0) -> set[int]:
    """The pids of n workers that answer, once a killed one has been noticed and replaced
    (`wait_for_workers` alone can count a worker that is dying)."""
    deadline = time.monotonic() + timeout
    while True:
        client.wait_for_workers(n, timeout=timeout)
        try:
            pids = set(client.run(os.getpid).values())
        except OSError:  # distributed's CommClosedError: a worker went away under the call
            pids = set()
        if len(pids) == n:
            return pids
        if time.monotonic() > deadline:
            raise TimeoutError(f"{n} live workers not seen in {timeout} s")
        time.sleep(0.5)


def kill_mid_solve_plugin(first: int, log: Path, marker: Path, at: float = KILL_AT):
    """A worker plugin that logs ("key pid event time") each chunk a worker starts executing
    ("start") and the start and end of its solve ("solve", "solved"), and SIGKILLs its own
    worker process a fraction `at` into the solve of the chunk starting at `first`, the
    first time that chunk runs.  It wraps `sweep._execute.batch_runner` on the worker, so
    the solve is the chunk's real, compiled one; a worker that has not run a chunk yet
    first runs the solve once to compile it ("compile"), then once more to time it
    ("timed"), so that the kill lands in the integration, not in the compilation, and
    not after it on a fast machine.  (A local class: pickled by value.)"""
    from distributed import WorkerPlugin

    prefix = sweep_cluster.chunk_key(first, "")

    class KillMidSolve(WorkerPlugin):
        def setup(self, worker):
            self.key, self.real = "", _execute.batch_runner
            _execute.batch_runner = self.runner

        def teardown(self, worker):
            _execute.batch_runner = self.real

        def transition(self, key, start, finish, **kwargs):
            if finish == "executing" and str(key).startswith(sweep_cluster.KEY_PREFIX):
                self.key = str(key)
                self.log("start")

        def log(self, event):
            with open(log, "a") as f:
                f.write(f"{self.key} {os.getpid()} {event} {time.time():.3f}\n")

        def runner(self, solver, devices, modes=None):
            warm = (solver, devices, modes) in _devices._RUNNERS
            run = self.real(solver, devices, modes)

            def solve(*inputs):
                if self.key.startswith(prefix) and self.arm():
                    if not warm:
                        self.log("compile")
                        run(*inputs)
                    self.log("timed")
                    t = time.perf_counter()
                    jax.block_until_ready(run(*inputs))
                    delay = at * (time.perf_counter() - t)
                    threading.Timer(delay, os.kill, (os.getpid(), signal.SIGKILL)).start()
                self.log("solve")
                out = run(*inputs)
                self.log("solved")
                return out

            return solve

        def arm(self):
            try:
                os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
                return True
            except FileExistsError:
                return False

    return KillMidSolve()


def test_worker_killed_mid_integration_costs_only_its_chunk(started, spec, reference, tmp_path):
    client = started[0]
    log, marker, out = tmp_path / "events.log", tmp_path / "killed", tmp_path / "store"
    pids = live_worker_pids(client)  # one chunk per worker (none queued behind)
    client.register_plugin(kill_mid_solve_plugin(4, log, marker), name="test-kill-mid-solve")
    try:
        run = sweep_cluster.run_sweep_cluster(spec, out, client, progress=False)
    finally:
        client.unregister_worker_plugin("test-kill-mid-solve")
        live_worker_pids(client)  # the killed one restarted, for the next test
    assert marker.exists()
    events = [line.split() for line in log.read_text().splitlines()]
    starts = Counter(int(key.split("-")[3]) for key, _, event, _ in events if event == "start")
    assert starts == {0: 1, 4: 2}, events  # only the killed chunk was computed again
    chunk4 = [(pid, event) for key, pid, event, _ in events if key.startswith(f"{KEY}-4-")]
    killed = chunk4[0][0]  # the first worker that ran it
    mine = [event for pid, event in chunk4 if pid == killed]
    assert mine[-1] == "solve", events  # killed while integrating: its solve never ended
    assert int(killed) in pids
    with pytest.raises(ProcessLookupError):
        os.kill(int(killed), 0)  # that worker process is gone
    assert (run.computed, run.chunks) == (7, 2)
    assert_columns_equal(table_columns(sweep_store.read_results(out)), reference)
    assert parts_by_samples(out) == parts_by_samples(started[1])


def kill_once_plugin(first: int, log: Path, marker: Path):
    """A worker plugin that logs every chunk a worker starts executing ("key pid"), and
    SIGKILLs its own worker process the first time the chunk starting at `first` starts.
    (A local class: pickled by value, so the workers need not import this module.)"""
    from distributed import WorkerPlugin

    prefix = sweep_cluster.chunk_key(first, "")

    class KillOnce(WorkerPlugin):
        def transition(self, key, start, finish, **kwargs):
            key = str(key)
            if finish != "executing" or not key.startswith(sweep_cluster.KEY_PREFIX):
                return
            with open(log, "a") as f:
                f.write(f"{key} {os.getpid()}\n")
            if key.startswith(prefix):
                try:
                    os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
                except FileExistsError:
                    return
                os.kill(os.getpid(), signal.SIGKILL)

    return KillOnce()


def test_killed_worker_costs_only_its_chunk(started, spec, reference, tmp_path):
    client = started[0]
    log, marker, out = tmp_path / "executions.log", tmp_path / "killed", tmp_path / "store"
    pids = live_worker_pids(client)
    client.register_plugin(kill_once_plugin(4, log, marker), name="test-kill-once")
    try:
        run = sweep_cluster.run_sweep_cluster(spec, out, client, progress=False)
    finally:
        client.unregister_worker_plugin("test-kill-once")
    assert marker.exists()
    runs = [line.split() for line in log.read_text().splitlines()]
    firsts = Counter(int(key.split("-")[3]) for key, _ in runs)
    assert firsts == {0: 1, 4: 2}, runs  # only the killed chunk was computed again
    killed = next(int(pid) for key, pid in runs if key.startswith("tether-jax-chunk-4-"))
    assert killed in pids
    with pytest.raises(ProcessLookupError):
        os.kill(killed, 0)  # that worker process is gone
    assert (run.computed, run.chunks) == (7, 2)
    assert_columns_equal(table_columns(sweep_store.read_results(out)), reference)
    assert parts_by_samples(out) == parts_by_samples(started[1])


def test_chunk_that_keeps_killing_workers_fails_the_sweep(
    started, spec, reference, tmp_path, capsys
):
    # with allowed-failures = 0 the first worker death of a chunk is final (KilledWorker):
    # the CLI reports it in one line (exit code 1); the committed chunks stay and resume
    client = started[0]
    log, marker, out = tmp_path / "executions.log", tmp_path / "killed", tmp_path / "store"
    set_failures = lambda n: client.run_on_scheduler(
        lambda dask_scheduler: setattr(dask_scheduler, "allowed_failures", n)
    )
    set_failures(0)
    client.register_plugin(kill_once_plugin(4, log, marker), name="test-kill-once")
    try:
        rc = cli.main(
            [
                "sweep",
                str(spec_file(tmp_path)),
                "--out",
                str(out),
                "--no-progress",
                "--cluster",
                client.scheduler.address,
            ]
        )
    finally:
        client.unregister_worker_plugin("test-kill-once")
        set_failures(3)
    err = capsys.readouterr().err
    assert rc == 1 and marker.exists(), (rc, err, log.read_text() if log.exists() else None)
    err = one_line_error(err)
    # chunk 4's worker died; chunk 0 dies with it if the scheduler had put it there too
    assert re.search(r"samples (4\.\.6|0\.\.3) failed on the cluster \(KilledWorker", err), err
    assert "resumes" in err
    done = SweepStore.open(out).done_samples().tolist()
    assert done in ([], [0, 1, 2, 3])
    run = sweep.run_sweep(spec, out, progress=False)
    assert run.computed == 7 - len(done)
    assert_columns_equal(table_columns(sweep_store.read_results(out)), reference)
