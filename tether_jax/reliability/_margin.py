"""The failure margin g of one retrieval: smooth (for gradients, through the differentiable
solve of `tether_jax.tuning`) and exact (from the forward simulation the sweeps run)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np

from ..solve import Status
from ..sweep import batch_runner, devices_for
from ..tuning import GradConfig, Objective, soft_min_tension, solve_case
from ._space import StandardSpace

# outcomes the failure indicator is defined for; any other status (solver failure, invalid
# input, incomplete) is undetermined and reported apart
DEFINITE = (int(Status.REACHED_FINAL_LENGTH), int(Status.SLACK))


def soft_margin(u, space: StandardSpace, objective: Objective, config: GradConfig, inputs=None):
    """The smooth margin g(u) = T_soft - T_floor [N] of one retrieval.

    T_soft is the log-sum-exp soft minimum of both end tensions over the whole run
    (`tuning.soft_min_tension`, width `objective.tension_temperature`), computed by
    the differentiable solve (`tuning.solve_case`: the smooth saturation of
    `config.clip_sharpness`, the slack event if configured).  g > 0 safe, g < 0 failed.
    Pure and jit/vmap/grad-safe.  Finite while the tension comes within ~700 tau of the
    floor somewhere in the run (14 N at the default tau: e^{(floor - tension)/tau}
    underflows beyond): true of every retrieval to 250 m, not of short ones that stop at
    long lengths.

    Args:
        u: (dim,) standard-normal coordinates of the spec's random inputs.
        space: the `StandardSpace`.
        objective: its tension floor and soft-minimum scales are used.
        config: the `GradConfig` of the solve.
        inputs: the (params, scenario) the inputs are set in (default `space.base`).

    Returns:
        (g, metrics): the margin [N] and the dict of `solve_case`.
    """
    params, scenario = space.apply(space.values(u), inputs)
    m = solve_case(params, scenario, objective, config, space.spec.mode_counts)
    return soft_min_tension(m, objective) - objective.tension_floor, m


def margin_and_gradient(
    space: StandardSpace,
    objective: Objective,
    config: GradConfig,
    *,
    grad_rows: int | None = None,
):
    """A batched u -> (g, grad g) of the smooth margin (`soft_margin`), for `form`.

    Values and gradients of the one smooth function (reverse mode through the
    differentiable solve).  `form` pairs it with `exact_margins` (its `exact`
    argument) to land on the hard limit state the probabilities count.

    Args:
        space: the `StandardSpace`.
        objective: the `Objective` (floor and scales).
        config: the `GradConfig`.
        grad_rows: pad every batch to this many rows (one compiled program while FORM's
            starts stop one by one; default: the rows given).

    Returns:
        A function (k, dim) -> ((k,) g [N], (k, dim) dg/du [N]) returning NumPy arrays
        (a point whose solve failed gets NaN).  The rows are split over the local JAX
        devices (at least 2 rows each), each part run from its own thread, as
        `sweep.batch_runner` does.
    """

    def one(u, base):
        g, m = soft_margin(u, space, objective, config, base)
        return jnp.where(m["ok"], g, jnp.nan), m

    # the inputs are an argument, not constants of the program: analyses that differ only
    # in fixed values (the paper's or tuned gains) share one compiled program, also
    # across processes through the persistent compilation cache
    vg = jax.jit(jax.vmap(jax.value_and_grad(one, has_aux=True), in_axes=(0, None)))
    base = jax.tree.map(jnp.asarray, space.base)

    def run(u, device):
        (g, _), grad = vg(*jax.device_put((jnp.asarray(u, dtype=jnp.float64), base), device))
        return np.asarray(g), np.asarray(grad)

    def soft(u):
        devices = jax.local_devices()[: max(1, u.shape[0] // 2)]  # >= 2 rows per device
        parts = np.array_split(u, len(devices))
        if len(devices) == 1:
            return run(u, devices[0])
        with ThreadPoolExecutor(len(devices)) as pool:  # one thread per device, as sweeps
            outs = list(pool.map(run, parts, devices))
        return np.concatenate([o[0] for o in outs]), np.concatenate([o[1] for o in outs])

    def fn(u):
        u = np.atleast_2d(np.asarray(u, dtype=np.float64))
        n = u.shape[0]
        pad = max(n, grad_rows or 0) - n  # a fixed batch: no recompilation as starts stop
        g, grad = soft(np.concatenate([u, np.repeat(u[-1:], pad, axis=0)]))
        return g[:n], grad[:n]

    return fn


def failure_indicator(status, min_tension, floor: float):
    """Which retrievals failed: slack, or a minimum end tension below the floor.

    Args:
        status: (n,) `Status` codes.
        min_tension: (n,) the minimum end tension over the run [N].
        floor: the tension floor [N].

    Returns:
        (failed, definite): booleans; `definite` is False where the outcome is unknown
        (any status but reached-final-length and slack), and `failed` is False there.
    """
    status = np.asarray(status)
    definite = np.isin(status, DEFINITE)
    failed = definite & ((status == int(Status.SLACK)) | (np.asarray(min_tension) < floor))
    return failed, definite


def exact_margins(space: StandardSpace, u, floor: float, *, rows: int | None = None) -> dict:
    """The exact margin at given points, from the forward simulation (the spec's solver).

    g = min_tension - floor [N] (the hard minimum the sweeps report, the paper's hard
    saturation), -floor for a run that went slack, NaN where the outcome is unknown.

    Args:
        space: the `StandardSpace` (its spec gives the solver).
        u: (n, dim) standard-normal points.
        floor: the tension floor [N].
        rows: the rows of the compiled batch (padded; at least n): calls with the same
            rows share one compiled program (default n).

    Returns:
        {"u", "values", "margin", "status", "min_tension_N", "impulse_total_Ns"} as NumPy
        arrays, one row per point.
    """
    u = np.atleast_2d(np.asarray(u, dtype=np.float64))
    n = u.shape[0]
    devices, size = devices_for(max(n, 2, rows or 0))
    rows = np.concatenate([u, np.repeat(u[-1:], size - n, axis=0)])
    values = np.asarray(jax.vmap(space.values)(jnp.asarray(rows)))
    inputs = jax.vmap(lambda v: space.apply(v))(jnp.asarray(values))
    inputs = jax.tree.map(
        lambda a: jnp.broadcast_to(a, (size, *jnp.shape(a))) if jnp.ndim(a) == 0 else a, inputs
    )
    status, summary, _ = batch_runner(space.spec.solver, devices, space.spec.mode_counts)(*inputs)
    status = np.asarray(status)[:n]
    tmin = np.asarray(summary["min_tension_N"], dtype=np.float64)[:n]
    _, definite = failure_indicator(status, tmin, floor)
    g = np.where(status == int(Status.SLACK), -floor, tmin - floor)
    return {
        "u": u,
        "values": values[:n],
        "margin": np.where(definite, g, np.nan),
        "status": status,
        "min_tension_N": tmin,
        "impulse_total_Ns": np.asarray(summary["impulse_total_Ns"], dtype=np.float64)[:n],
    }
