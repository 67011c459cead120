"""Reproducible sampling: the draw of sample i and field f depends only on (seed, i, f)
(module docstring of `tether_jax.sweep`), and the padded, validated batches of a chunk."""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import jax
import numpy as np

from ..model import Params, Scenario
from ._batches import _broadcast, _invalid_rows, _put_row, _row, validate_inputs
from ._distributions import Grid, _apply_mode
from ._spec import SweepSpec, base_inputs
from .fields import resolve_field


def _uniforms(seed: int, field_name: str, indices: np.ndarray) -> np.ndarray:
    key = zlib.crc32(field_name.encode("utf-8"))
    out = np.empty(len(indices), dtype=np.float64)
    for j, i in enumerate(indices):
        raw = np.random.PCG64(np.random.SeedSequence([seed, int(i), key])).random_raw()
        out[j] = ((int(raw) >> 11) + 0.5) * 2.0**-53  # in (0, 1), never 0 or 1
    return out


def grid_size(spec: SweepSpec) -> int:
    """Number of points of the Cartesian product of the grid fields.

    Args:
        spec: the `SweepSpec`.

    Returns:
        The number of grid points (1 if no grid field).
    """
    return int(
        np.prod(
            [len(d.points()) for d in spec.dispersions.values() if isinstance(d, Grid)],
            dtype=np.int64,
        )
    )


def draw(spec: SweepSpec, indices) -> dict[str, np.ndarray]:
    """The draws x (before `mode`) of each dispersed field for the given sample indices.

    Grid fields cycle through their points (the last grid field fastest); the others draw
    a quantile of a uniform that depends only on (seed, index, field).

    Args:
        spec: the `SweepSpec`.
        indices: the sample indices.

    Returns:
        {field: (n,) draws}, in the order of `spec.dispersions`.

    Raises:
        ValueError: a negative index.
    """
    indices = _indices(indices)
    out = {}
    grids = [(k, d.points()) for k, d in spec.dispersions.items() if isinstance(d, Grid)]
    rem = indices % grid_size(spec)
    for k, pts in reversed(grids):  # last grid field varies fastest
        out[k] = pts[rem % len(pts)]
        rem = rem // len(pts)
    for k, d in spec.dispersions.items():
        if not isinstance(d, Grid):
            u = _uniforms(spec.seed, k, indices)
            out[k] = np.array([d.quantile(x) for x in u], dtype=np.float64)
    return {k: out[k] for k in spec.dispersions}


def sample_values(spec: SweepSpec, indices, base=None) -> dict[str, np.ndarray]:
    """The values each dispersed field takes (after `mode`) for the sample indices.

    Args:
        spec: the `SweepSpec`.
        indices: the sample indices.
        base: the spec's `base_inputs` (computed if None).

    Returns:
        {field: (n,) values} (SI).

    Raises:
        ValueError: a negative index.
    """
    base = base_inputs(spec) if base is None else base
    x = draw(spec, indices)
    out = {}
    for k, d in spec.dispersions.items():
        out[k] = _apply_mode(d.mode, float(resolve_field(k, base).get(base)), x[k])
    return out


def _indices(indices) -> np.ndarray:
    a = np.asarray(indices, dtype=np.int64).reshape(-1)
    if a.size and a.min() < 0:
        raise ValueError("sample indices must be >= 0")
    return a


def sample_inputs(spec: SweepSpec, index: int) -> tuple[Params, Scenario]:
    """The inputs of one sample, as `simulate` takes them (validated).

    Args:
        spec: the `SweepSpec`.
        index: the sample index.

    Returns:
        (params, scenario).

    Raises:
        ValueError: the sample's values fail validation (or a negative index).
    """
    base = base_inputs(spec)
    values = sample_values(spec, [index], base)
    inputs = base
    for k, v in values.items():
        inputs = resolve_field(k, base).set(inputs, float(v[0]))
    validate_inputs(inputs)
    return inputs


@dataclass
class Batch:
    """A padded chunk: batched (params, scenario) with a leading axis of size `size`.

    Attributes:
        indices: (n,) the sample indices of the first `n` rows.
        values: {field: (n,) values} of the dispersed fields (SI).
        inputs: the batched (params, scenario); rows n.. are padding.
        invalid: {row: validation message} of the rows replaced by a valid row.
        n: the number of samples.
        size: the number of rows.
    """

    indices: np.ndarray
    values: dict[str, np.ndarray]
    inputs: tuple
    invalid: dict[int, str]
    n: int
    size: int


def make_batch(spec: SweepSpec, indices, size: int | None = None, base=None) -> Batch:
    """Batched inputs for the sample indices, padded.

    Rows whose values fail validation are replaced by a valid row (and listed in
    `invalid`); padding rows repeat a valid row.

    Args:
        spec: the `SweepSpec`.
        indices: the sample indices.
        size: rows of the batch (default len(indices)).
        base: the spec's `base_inputs` (computed if None).

    Returns:
        The `Batch`.

    Raises:
        ValueError: not 1 <= len(indices) <= size, or a negative index.
    """
    indices = _indices(indices)
    n = len(indices)
    size = n if size is None else size
    if not 0 < n <= size:
        raise ValueError(f"need 1 <= len(indices) <= size, got {n} and {size}")
    base = base_inputs(spec) if base is None else base
    values = sample_values(spec, indices, base)
    targets = {k: resolve_field(k, base) for k in values}
    inputs = _broadcast(base, size)
    for k, t in targets.items():
        inputs = t.set(inputs, values[k], rows=slice(0, n))
    invalid = _invalid_rows(inputs, n)
    good = [r for r in range(n) if r not in invalid]
    fill = _row(inputs, good[0]) if good else base
    for r in list(invalid) + list(range(n, size)):  # invalid rows and padding
        inputs = jax.tree.map(_put_row(r), inputs, fill)
    return Batch(indices, values, inputs, invalid, n, size)
