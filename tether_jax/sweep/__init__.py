"""Batched Monte Carlo sweeps: a spec (TOML or Python), reproducible sampling, and chunked,
sharded execution of thousands of retrievals with one status per sample, into a
resumable Parquet store (docs/sweeps.md).

A sweep is a preset scenario (`fig2`, `fig3`, `fig4`, `fig2-eq18`) with the paper's
parameters, fixed changes (`set`), per-field dispersions, a sample count and a seed:

    scenario = "fig4"
    samples = 1000
    seed = 2024
    chunk = 32                       # samples per vmapped batch (bounds memory)

    [set]                            # fixed changes to the preset (SI)
    "params.L_final" = 250.0

    [solver]                         # dopri8 | dopri5 | tsit5, tolerances, step budget
    name = "dopri8"
    max_steps = 400000

    [dispersions]
    "q0.alpha" = { dist = "normal", std = 0.0349, mode = "offset" }
    "params.m_s" = { dist = "normal", mean = 170.0, std = 5.0 }
    "params.youngs_modulus" = { dist = "lognormal", median = 190e9, sigma = 0.05 }

Field paths (`fields.py`; all values SI: kg, m, s, rad, N, Pa; the modal amplitudes A,
B, C are dimensionless, qd0 entries are d/dtheta):

    params.<field>              any `Params` field (params.m_s, params.youngs_modulus, ...)
    q0.<coord>, qd0.<coord>     coord in alpha, gamma, A1, A2, B1, B2, C1, C2
                                (q0.alpha is the absolute pitch: the nominal state is pi)
    gains.K_c, gains.L_T        and gains.<K>.<const|per_nu|per_inv_eta> for the seven
                                `Gain`s (K_gamma, K_A1, K_A2, K_0, K_alpha, K_B1, K_B2)
    control.L_on                length below which the thrusters fire [m]
    schedule.<field>[.<field>]  the preset's schedule, e.g. schedule.c_tilde (fig2),
                                schedule.L1, schedule.L2, schedule.law.K_B1 (fig3/fig4)

Each field is set on its own leaf only: fig3/fig4 switch the thrusters on at
control.L_on = L1, so dispersing schedule.L1 alone leaves control.L_on at 20 km; and
fig4 uses the same gain law for K_A1 and K_B1, but gains.K_A1.const changes K_A1 only.

Distributions (`_distributions.py`; `dist`, each also takes `mode`): normal (mean, std
>= 0), uniform (low < high), lognormal (median > 0, sigma >= 0: x = median exp(sigma z)),
truncnormal (mean, std > 0, low < high), grid (values = [...], or low, high, num).
`mode` says how a draw x becomes the field's value: "absolute" (default; value = x),
"offset" (value = preset + x; a normal's mean defaults to 0) or "scale" (value = preset
* x; mean and median default to 1).  The preset is the scenario's value after `set`.
Bounds (low/high) apply to the draw x, before the mode.  A dispersion whose whole range
is invalid (probed at `PROBE_QUANTILES`) is refused before any compute.

Reproducibility (`_sampling.py`): the draw for sample i and field f depends only on
(seed, i, f): one 64-bit output of PCG64 seeded with SeedSequence([seed, i, crc32(f)])
gives u in (0, 1), mapped through the inverse CDF.  No NumPy `Generator` method is used,
so the samples are the same on any machine, for any chunk size, in any order, and adding
or removing one dispersion leaves the draws of the others unchanged.  Grid fields form a
Cartesian product in spec order (last field fastest); sample i takes grid point i mod
(product size).

Execution (`_execute.py`, `_devices.py`, `_loop.py`): samples run in chunks of `chunk`
under `jax.vmap`, one compiled program per chunk size (the last chunk is padded with
copies of one of its members, and the padding dropped; a chunk is at least 2 rows per
device, see `devices_for`), sharded along the batch axis over `jax.local_devices()`
(each device runs the one-device program on its share of the chunk, from its own
thread; the same bits on any number of devices).  Every sample gets a `Status`: a draw
that makes an invalid `Params`/`Scenario` is not simulated and gets INVALID_INPUT with
the validation message, and a failing or diverging member never changes the others.
Results go chunk by chunk to a `SweepStore` (`store.py`): Parquet parts plus a manifest,
resumable after Ctrl-C or kill -9, damaged parts detected by checksum and recomputed.  A
chunk too large for the memory is refused before any compute (`check_chunk_memory`).
One run loop (`run_into_store`) drives both the in-process executor (`run_sweep`) and
the Dask one (`cluster.run_sweep_cluster`).
"""

from ..model import COORDINATES
from ..solve import SOLVERS as _SOLVER_TABLE
from ..solve import STEP_COLUMNS, SUMMARY_UNITS, Status
from ._batches import validate_inputs
from ._checks import SweepSpecError
from ._devices import batch_runner, devices_for
from ._distributions import (
    DISTRIBUTIONS,
    MODES,
    PROBE_QUANTILES,
    Distribution,
    Grid,
    LogNormal,
    Normal,
    TruncNormal,
    Uniform,
    distribution_from_dict,
)
from ._execute import run_chunk, run_samples
from ._loop import (
    INVALID_WARN_FRACTION,
    AbstractExecutor,
    LocalExecutor,
    SweepRun,
    count_statuses,
    plan_chunks,
    run_into_store,
    run_sweep,
    status_counts,
    todo_samples,
)
from ._memory import (
    HISTORY_COLUMNS,
    HOST_WORDS_PER_SAMPLE,
    MEMORY_FRACTION,
    MEMORY_SAFETY_FACTOR,
    ChunkMemoryError,
    available_memory,
    check_chunk_memory,
    estimate_sample_bytes,
    solver_stages,
)
from ._sampling import (
    IMPORTANCE_COMPONENT_STREAM,
    Batch,
    draw,
    grid_size,
    make_batch,
    random_fields,
    sample_inputs,
    sample_values,
    standard_normal_draws,
)
from ._spec import (
    ImportanceSampling,
    SolverSpec,
    SweepSpec,
    base_inputs,
    load_spec,
    with_overrides,
)
from .fields import Target, resolve_field, set_traced

SOLVERS = tuple(_SOLVER_TABLE)  # the solver names a spec may give
SampleStatus = Status  # deprecated alias: one status vocabulary (`tether_jax.Status`)

__all__ = [
    "COORDINATES",
    "DISTRIBUTIONS",
    "HISTORY_COLUMNS",
    "HOST_WORDS_PER_SAMPLE",
    "INVALID_WARN_FRACTION",
    "MEMORY_FRACTION",
    "MEMORY_SAFETY_FACTOR",
    "MODES",
    "PROBE_QUANTILES",
    "SOLVERS",
    "STEP_COLUMNS",
    "SUMMARY_UNITS",
    "AbstractExecutor",
    "Batch",
    "ChunkMemoryError",
    "Distribution",
    "IMPORTANCE_COMPONENT_STREAM",
    "ImportanceSampling",
    "Grid",
    "LocalExecutor",
    "LogNormal",
    "Normal",
    "SampleStatus",
    "SolverSpec",
    "Status",
    "SweepRun",
    "SweepSpec",
    "SweepSpecError",
    "Target",
    "TruncNormal",
    "Uniform",
    "available_memory",
    "base_inputs",
    "batch_runner",
    "check_chunk_memory",
    "count_statuses",
    "devices_for",
    "distribution_from_dict",
    "draw",
    "estimate_sample_bytes",
    "grid_size",
    "load_spec",
    "make_batch",
    "plan_chunks",
    "random_fields",
    "resolve_field",
    "run_chunk",
    "run_into_store",
    "run_samples",
    "run_sweep",
    "sample_inputs",
    "sample_values",
    "set_traced",
    "solver_stages",
    "standard_normal_draws",
    "status_counts",
    "todo_samples",
    "validate_inputs",
    "with_overrides",
]
