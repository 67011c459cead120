"""Batches of (params, scenario) as NumPy trees: a leading axis on every array leaf.
Conversion, broadcasting, row access and the per-row validation of a batch."""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np

from ..model import validate_tree


def _to_numpy(tree):
    def conv(x):
        if isinstance(x, bool | str) or not eqx.is_array_like(x):
            return x
        a = np.asarray(x)
        return a.astype(np.float64) if a.dtype.kind == "f" else a

    return jax.tree.map(conv, tree)


def _broadcast(tree, size):
    def b(x):
        if isinstance(x, np.ndarray):
            return np.array(np.broadcast_to(x, (size,) + x.shape), copy=True)
        return x

    return jax.tree.map(b, tree)


def _row(tree, i):
    return jax.tree.map(lambda x: x[i] if isinstance(x, np.ndarray) else x, tree)


def _rows(tree, rows):
    return jax.tree.map(lambda x: x[rows] if isinstance(x, np.ndarray) else x, tree)


def _put_row(r):
    def put(a, v):
        if isinstance(a, np.ndarray):
            a[r] = v
        return a

    return put


# run every `__check_init__` in (params, scenario) (eqx.tree_at skips them): one source
validate_inputs = validate_tree


def _invalid_rows(inputs, rows: int) -> dict[int, str]:
    """{row: validation message} of the invalid rows among the first `rows` of a batch:
    one batched check when the whole batch is valid, else one check per row."""
    try:
        validate_inputs(inputs)
        return {}
    except ValueError:
        pass
    invalid = {}
    for r in range(rows):
        try:
            validate_inputs(_row(inputs, r))
        except ValueError as e:
            invalid[r] = str(e)
    return invalid
