"""Batches of dispersed cases (the same draws as `tether-jax sweep`) and the batch loss with
its gradient (public: the benchmarks and users call `value_and_grad` and `loss_only`)."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model.assumed_modes import ModeCounts
from ..solve import exported_jit
from ..sweep import draw, make_batch
from ._objective import Objective
from ._solve import GradConfig, case_loss
from ._tunables import Tunables

HOLDOUT_OFFSET = 1_000_000  # held-out sample indices start here (training: 0, 1, ...)


class CaseBatch(eqx.Module):
    """Batched (params, scenario) with a leading axis, and per tuned field its dispersion.

    The value a case uses is mult * tuned + off (1, 0 for a field that is not dispersed;
    the draw, 0 for mode "scale"; 1, the draw for mode "offset").

    Attributes:
        inputs: the batched (params, scenario).
        mult: (n, n_tuned) factors.
        off: (n, n_tuned) offsets (SI).
        indices: the spec's sample indices (int64).
        modes: the tether model of the spec (static): None (A1-A8) or the
            assumed-modes `ModeCounts` (`SweepSpec.modes`).
    """

    inputs: tuple
    mult: jax.Array
    off: jax.Array
    indices: np.ndarray  # the spec's sample indices (int64)
    modes: ModeCounts | None = eqx.field(static=True, default=None)

    @property
    def size(self) -> int:
        """n, the number of cases."""
        return int(np.shape(self.indices)[0])


def case_batch(spec, indices, tset: Tunables) -> CaseBatch:
    """The dispersed cases of a sweep spec, prepared for `batch_loss`.

    The same draws as `tether-jax sweep`, and its tether model (`SweepSpec.modes`).

    Args:
        spec: the `SweepSpec`.
        indices: the sample indices.
        tset: the `Tunables`.

    Returns:
        The `CaseBatch`.

    Raises:
        ValueError: an empty batch, an index whose draw is invalid, or a tuned field
            dispersed with mode "absolute" (tuning would not reach it).
    """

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
    return CaseBatch(inputs, jnp.asarray(mult), jnp.asarray(off), idx.copy(), spec.mode_counts)


def aggregate(losses, cvar: float | None = None):
    """Aggregate the per-case losses: their mean, or their conditional value at risk.

    Args:
        losses: (n,) per-case losses.
        cvar: None (the mean), or beta in (0, 1]: the mean of the worst ceil(beta n).

    Returns:
        The aggregated loss (a scalar).
    """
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
    """The aggregated loss over the batch at normalized coordinates.

    Each case uses its dispersed inputs with the tuned values.

    Args:
        x: (n_tuned,) normalized coordinates.
        tset: the `Tunables`.
        batch: the `CaseBatch`.
        objective: the `Objective`.
        config: the `GradConfig`.
        cvar: as in `aggregate`.

    Returns:
        (J_batch, (losses, terms, metrics)): the aggregate and, per case, the loss, the
        weighted terms and the metrics of `case_loss`.
    """
    values = tset.values(x)

    def one(inputs, mult, off):
        params, scenario = tset.apply(mult * values + off, inputs)
        return case_loss(params, scenario, objective, config, batch.modes)

    losses, (terms, metrics) = jax.vmap(one)(batch.inputs, batch.mult, batch.off)
    return aggregate(losses, cvar), (losses, terms, metrics)


@exported_jit
def value_and_grad(
    x, tset: Tunables, batch: CaseBatch, objective: Objective, config: GradConfig, cvar=None
):
    """`batch_loss` and its gradient, jitted.

    Kept across processes (`solve.exported_jit`).  Reverse mode through the
    configured adjoint, or forward mode (jax.jacfwd) with adjoint "forward".

    Args:
        x: (n_tuned,) normalized coordinates.
        tset: the `Tunables`.
        batch: the `CaseBatch`.
        objective: the `Objective`.
        config: the `GradConfig` (its adjoint picks the mode).
        cvar: as in `aggregate`.

    Returns:
        ((J, aux), dJ/dx), aux as in `batch_loss`.
    """
    fn = lambda z: batch_loss(z, tset, batch, objective, config, cvar)  # noqa: E731
    if config.adjoint == "forward":
        grad, aux = jax.jacfwd(fn, has_aux=True)(x)
        return (aggregate(aux[0], cvar), aux), grad
    return jax.value_and_grad(fn, has_aux=True)(x)


_loss_only_jit = exported_jit(batch_loss)


def loss_only(
    x,
    tset: Tunables,
    batch: CaseBatch,
    objective: Objective,
    config: GradConfig,
    cvar: float | None = None,
):
    """`batch_loss`, jitted: the loss without its gradient.

    Args:
        x: (n_tuned,) normalized coordinates.
        tset: the `Tunables`.
        batch: the `CaseBatch`.
        objective: the `Objective`.
        config: the `GradConfig`.
        cvar: as in `aggregate`.

    Returns:
        (J, aux) as in `batch_loss`.
    """
    return _loss_only_jit(x, tset, batch, objective, config, cvar)
