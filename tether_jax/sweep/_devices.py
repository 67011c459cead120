"""The devices a chunk runs on, and the runner that shards a padded batch over them (one
thread per device, each running the one-device program)."""

from __future__ import annotations

import threading

import jax
import numpy as np

from ..model.assumed_modes import ModeCounts
from ..solve import simulate_assumed_modes_batch, simulate_batch
from ._batches import _rows
from ._spec import SolverSpec


def devices_for(chunk: int):
    """The devices a chunk is sharded over, and the compiled batch size.

    The batch size is `chunk` rounded up to a multiple of the device count, and at least 2
    rows per device (XLA compiles a batch of one row as a different, unbatched program
    whose rounding differs; from 2 rows on, every row's result is the same bits whatever
    the batch size).

    Args:
        chunk: the requested chunk size (rows).

    Returns:
        (devices, size): the local JAX devices (a tuple) and the compiled batch size.
    """
    devices = tuple(jax.local_devices())
    n = len(devices)
    return devices, max(-(-chunk // n) * n, 2 * n)


_RUNNERS: dict = {}


def batch_runner(solver: SolverSpec, devices: tuple, modes: ModeCounts | None = None):
    """A function that runs a batch on the given devices; cached per (solver, devices,
    modes).

    One device: `simulate_batch` on the whole batch.  N devices: the batch (a multiple of
    N rows) is split into N contiguous sub-batches, each run by `simulate_batch` on its
    own device from its own thread.  Each device thus runs the single-device program
    (compiled once per device, in parallel, on the first chunk) with its own while loop:
    no step-by-step synchronisation between devices, and the same bits as one device.
    (A batch sharded with `NamedSharding` under one `jit` works too, but its vmapped
    while loop all-reduces its stop condition every step, which on XLA:CPU serialises the
    devices; `shard_map` fails inside lineax's root finder.)

    Args:
        solver: a `SolverSpec`, or any hashable object whose `config()` gives the
            `SolverConfig`.
        devices: a tuple of JAX devices.
        modes: None (the A1-A8 model, `simulate_batch`) or the assumed-modes
            `ModeCounts` (`simulate_assumed_modes_batch`; its summary has the names of
            `ASSUMED_MODES_SUMMARY_NAMES`).

    Returns:
        A function (params, scenario) -> (status, summary, stats) as numpy arrays.
    """
    key = (solver, devices, modes)
    if key in _RUNNERS:
        return _RUNNERS[key]
    cfg = solver.config()

    def local(params, scenario):
        if modes is None:
            r = simulate_batch(params, scenario, batch_params=True, batch_scenario=True, config=cfg)
        else:
            r = simulate_assumed_modes_batch(
                params, scenario, modes, batch_params=True, batch_scenario=True, config=cfg
            )
        return jax.tree.map(np.asarray, (r.status, r.summary, r.stats))

    if len(devices) == 1:
        run = local
    else:

        def run(params, scenario):
            size = np.shape(params.m_s)[0]
            k = size // len(devices)
            outs: list = [None] * len(devices)

            def work(i):
                part = _rows((params, scenario), slice(i * k, (i + 1) * k))
                try:
                    outs[i] = local(*jax.device_put(part, devices[i]))
                except BaseException as e:  # noqa: BLE001 - re-raised in the caller
                    outs[i] = e

            # daemon threads: an aborted sweep (second Ctrl-C) does not wait for them
            threads = [
                threading.Thread(target=work, args=(i,), daemon=True, name=f"tether-jax-device-{i}")
                for i in range(len(devices))
            ]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            for o in outs:
                if isinstance(o, BaseException):
                    raise o
            return jax.tree.map(lambda *xs: np.concatenate(xs), *outs)

    _RUNNERS[key] = run
    return run
