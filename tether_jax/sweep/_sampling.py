"""Reproducible sampling: the draw of sample i and field f depends only on (seed, i, f)
(module docstring of `tether_jax.sweep`), and the padded, validated batches of a chunk."""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import jax
import numpy as np
from jax.scipy.special import ndtri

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
    if spec.importance is None:
        for k, d in spec.dispersions.items():
            if not isinstance(d, Grid):
                u = _uniforms(spec.seed, k, indices)
                out[k] = np.array([d.quantile(x) for x in u], dtype=np.float64)
    else:
        names, z, _ = standard_normal_draws(spec, indices)
        for i, k in enumerate(names):
            out[k] = np.asarray(spec.dispersions[k].from_standard_normal(z[:, i]), np.float64)
    return {k: out[k] for k in spec.dispersions}


IMPORTANCE_COMPONENT_STREAM = "importance.component"  # the stream of the mixture's choice


def random_fields(spec: SweepSpec) -> tuple[str, ...]:
    """The dispersed fields with a random (not grid) law, in spec order.

    Args:
        spec: the `SweepSpec`.

    Returns:
        Their field paths: the axes of the standard-normal space.
    """
    return tuple(k for k, d in spec.dispersions.items() if not isinstance(d, Grid))


def standard_normal_draws(
    spec: SweepSpec, indices
) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """The standard-normal coordinates u of the random draws of the sample indices.

    u = Phi^-1(U) of each field's reproducible uniform U, plus the center of the
    sample's mixture component when the spec has `importance` (the component is drawn
    from the uniform of the stream `IMPORTANCE_COMPONENT_STREAM`).  Without importance,
    `from_standard_normal(u)` of each law gives the spec's draws (to rounding; a
    truncated normal whose interval lies above its mean draws the mirror image, see
    `TruncNormal.from_standard_normal`).

    Args:
        spec: the `SweepSpec`.
        indices: the sample indices.

    Returns:
        (fields, u, component): the `random_fields`, u of shape (n, len(fields)) and the
        mixture component of each sample (all 0 without importance).

    Raises:
        ValueError: a negative index.
    """
    indices = _indices(indices)
    names = random_fields(spec)
    u = np.empty((len(indices), len(names)), dtype=np.float64)
    for i, k in enumerate(names):
        u[:, i] = np.asarray(ndtri(_uniforms(spec.seed, k, indices)), dtype=np.float64)
    comp = np.zeros(len(indices), dtype=np.int64)
    imp = spec.importance
    if imp is not None:
        edges = np.cumsum(imp.weights)[:-1]
        comp = np.searchsorted(edges, _uniforms(spec.seed, IMPORTANCE_COMPONENT_STREAM, indices))
        shifts = np.array([[c.get(k, 0.0) for k in names] for c in imp.centers], np.float64)
        u = u + shifts.reshape(len(imp.centers), len(names))[comp]
    return names, u, comp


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
