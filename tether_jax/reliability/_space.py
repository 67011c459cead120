"""The standard-normal space of a sweep spec's random inputs: u -> field values (SI) and
back, and the traceable setter that puts the values into (params, scenario)."""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from ..sweep import (
    SweepSpec,
    SweepSpecError,
    Target,
    base_inputs,
    random_fields,
    resolve_field,
    set_traced,
)


@dataclass(frozen=True)
class StandardSpace:
    """The random dispersions of a spec as independent standard-normal coordinates u.

    Field i takes the value mode_i(preset_i, F_i^-1(Phi(u_i))): each law's exact
    `from_standard_normal` (the Rosenblatt transform of independent inputs; the spec
    has no correlations, so no Nataf step is needed), then its mode ("offset" adds the
    preset, "scale" multiplies it).  u = 0 is the median of every input.

    Build with `standard_space`.

    Attributes:
        spec: the `SweepSpec`.
        names: the field paths, in spec order (the axes of u).
        targets: their resolved `Target`s.
        presets: the preset value of each field (SI; after the spec's `set`).
        base: the spec's base (params, scenario).
    """

    spec: SweepSpec
    names: tuple[str, ...]
    targets: tuple[Target, ...]
    presets: tuple[float, ...]
    base: tuple

    @property
    def dim(self) -> int:
        """The number of random inputs."""
        return len(self.names)

    def values(self, u):
        """The field values (SI) at standard-normal coordinates (JAX-differentiable).

        Args:
            u: (dim,) standard-normal coordinates (or (..., dim)).

        Returns:
            (..., dim) values, in the order of `names`.
        """
        u = jnp.asarray(u)
        cols = []
        for i, k in enumerate(self.names):
            d = self.spec.dispersions[k]
            x = d.from_standard_normal(u[..., i])
            cols.append(_mode(d.mode, self.presets[i], x))
        return jnp.stack(cols, axis=-1)

    def coordinates(self, values):
        """The standard-normal coordinates of field values (the inverse of `values`).

        Args:
            values: (..., dim) values (SI).

        Returns:
            (..., dim) u.
        """
        v = jnp.asarray(values)
        cols = []
        for i, k in enumerate(self.names):
            d = self.spec.dispersions[k]
            x = v[..., i]
            if d.mode == "offset":
                x = x - self.presets[i]
            elif d.mode == "scale":
                x = x / self.presets[i]
            cols.append(d.to_standard_normal(x))
        return jnp.stack(cols, axis=-1)

    def apply(self, values, inputs=None):
        """(params, scenario) with the fields set to `values` (traceable).

        Args:
            values: (dim,) values (SI).
            inputs: the (params, scenario) to set them in (default `base`).

        Returns:
            The new (params, scenario).
        """
        inputs = self.base if inputs is None else inputs
        return set_traced(self.targets, values, inputs)

    def as_dict(self, values) -> dict[str, float]:
        """{field: value} (JSON-ready floats).

        Args:
            values: (dim,) values (SI).

        Returns:
            The dict, in the order of `names`.
        """
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        return {k: float(v[i]) for i, k in enumerate(self.names)}


def _mode(mode: str, preset: float, x):
    if mode == "offset":
        return preset + x
    if mode == "scale":
        return preset * x
    return x


def standard_space(spec: SweepSpec) -> StandardSpace:
    """The `StandardSpace` of a spec's random dispersions.

    Args:
        spec: the `SweepSpec` (its `importance`, if any, is ignored: u is always the
            coordinate of the spec's own laws).

    Returns:
        The `StandardSpace`.

    Raises:
        SweepSpecError: the spec has no random dispersion, or a grid dispersion (a grid
            is not a probability law: fix it with `set`, or run one analysis per point).
    """
    grids = [k for k, d in spec.dispersions.items() if k not in random_fields(spec)]
    if grids:
        raise SweepSpecError(
            f"reliability needs random dispersions only; {', '.join(map(repr, grids))} "
            f"is a grid: fix it with 'set' (one analysis per grid point)"
        )
    names = random_fields(spec)
    if not names:
        raise SweepSpecError("reliability needs at least one random dispersion in the spec")
    base = base_inputs(spec)
    targets = tuple(resolve_field(k, base) for k in names)
    presets = tuple(float(t.get(base)) for t in targets)
    return StandardSpace(spec, names, targets, presets, base)
