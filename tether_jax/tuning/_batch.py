"""Batches of dispersed cases (the same draws as `tether-jax sweep`) and the batch loss with
its gradient (public: the benchmarks and users call `value_and_grad` and `loss_only`)."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..sweep import draw, make_batch
from ._objective import Objective
from ._solve import GradConfig, case_loss
from ._tunables import Tunables

HOLDOUT_OFFSET = 1_000_000  # held-out sample indices start here (training: 0, 1, ...)


class CaseBatch(eqx.Module):
    """Batched (params, scenario) with a leading axis, and per tuned field the factor
    and offset of its dispersion: the value a case uses is mult * tuned + off (1, 0 for
    a field that is not dispersed; the draw, 0 for mode "scale"; 1, the draw for mode
    "offset")."""

    inputs: tuple
    mult: jax.Array
    off: jax.Array
    indices: np.ndarray  # the spec's sample indices (int64)

    @property
    def size(self) -> int:
        return int(np.shape(self.indices)[0])


def case_batch(spec, indices, tset: Tunables) -> CaseBatch:
    """The dispersed cases `indices` of a sweep spec (same draws as `tether-jax sweep`),
    prepared for `batch_loss`.  `ValueError` for an empty batch, an index whose draw is
    invalid, or a tuned field dispersed with mode "absolute" (tuning would not reach it)."""

    idx = np.asarray(indices, dtype=np.int64).reshape(-1)
    if idx.size == 0:
        raise ValueError("empty training batch: give at least one sample index")
    batch = make_batch(spec, idx)
    if batch.invalid:
        r, msg = next(iter(batch.invalid.items()))
        raise ValueError(f"sample {int(idx[r])} of the spec is invalid: {msg}")
    x = draw(spec, idx)
    n = len(idx)
    mult = np.ones((n, tset.size))
    off = np.zeros((n, tset.size))
    for i, name in enumerate(tset.names):
        d = spec.dispersions.get(name)
        if d is None:
            continue
        if d.mode == "absolute":
            raise ValueError(
                f"{name!r} is both tuned and dispersed with mode 'absolute'; "
                f"use mode 'scale' or 'offset' (relative to the tuned value)"
            )
        if d.mode == "scale":
            mult[:, i] = x[name]
        else:
            off[:, i] = x[name]
    inputs = jax.tree.map(
        lambda a: jnp.asarray(a) if isinstance(a, np.ndarray) else a, batch.inputs
    )
    return CaseBatch(inputs, jnp.asarray(mult), jnp.asarray(off), idx.copy())


def aggregate(losses, cvar: float | None = None):
    """Mean of the per-case losses, or with `cvar` = beta in (0, 1] the conditional value
    at risk: the mean of the worst ceil(beta n) of them."""
    if cvar is None:
        return jnp.mean(losses)
    k = max(1, math.ceil(cvar * losses.shape[0]))
    return jnp.mean(jnp.sort(losses)[-k:])


def batch_loss(
    x,
    tset: Tunables,
    batch: CaseBatch,
    objective: Objective,
    config: GradConfig,
    cvar: float | None = None,
):
    """(J_batch, (losses, terms, metrics)): the aggregated loss over the batch at the
    normalized coordinates x (each case: its dispersed inputs with the tuned values)."""
    values = tset.values(x)

    def one(inputs, mult, off):
        params, scenario = tset.apply(mult * values + off, inputs)
        return case_loss(params, scenario, objective, config)

    losses, (terms, metrics) = jax.vmap(one)(batch.inputs, batch.mult, batch.off)
    return aggregate(losses, cvar), (losses, terms, metrics)


@eqx.filter_jit
def value_and_grad(
    x, tset: Tunables, batch: CaseBatch, objective: Objective, config: GradConfig, cvar=None
):
    """((J, aux), dJ/dx) of `batch_loss`, jitted (`value_and_grad.lower(...)` compiles it
    ahead of time): reverse mode through the configured adjoint, or forward mode
    (jax.jacfwd) with adjoint "forward"."""
    fn = lambda z: batch_loss(z, tset, batch, objective, config, cvar)  # noqa: E731
    if config.adjoint == "forward":
        grad, aux = jax.jacfwd(fn, has_aux=True)(x)
        return (aggregate(aux[0], cvar), aux), grad
    return jax.value_and_grad(fn, has_aux=True)(x)


_loss_only_jit = eqx.filter_jit(batch_loss)


def loss_only(
    x,
    tset: Tunables,
    batch: CaseBatch,
    objective: Objective,
    config: GradConfig,
    cvar: float | None = None,
):
    """(J, aux) of `batch_loss`, jitted: the loss without its gradient."""
    return _loss_only_jit(x, tset, batch, objective, config, cvar)
