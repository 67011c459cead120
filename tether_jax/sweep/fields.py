"""Field paths of a sweep spec ("params.m_s", "q0.alpha", "schedule.law.K_B1", ...): their
resolution against (params, scenario) and setting their values on single inputs or
batches.  Public: the tuning and users address fields by these paths."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..model import COORDINATES
from ._checks import SweepSpecError

_ROOTS = {
    "params": ("params", ()),
    "q0": ("scenario", ("q0",)),
    "qd0": ("scenario", ("qd0",)),
    "gains": ("scenario", ("control", "gains")),
    "control": ("scenario", ("control",)),
    "schedule": ("scenario", ("schedule",)),
}


@dataclass(frozen=True)
class Target:
    """A resolved field path (build with `resolve_field`).

    Attributes:
        path: the field path, as given.
        root: which tree: "params" or "scenario".
        attrs: the attribute chain from the root.
        index: the index into q0/qd0 (None for scalar fields).
    """

    path: str
    root: str
    attrs: tuple[str, ...]
    index: int | None = None

    def node(self, inputs):
        """The node the attribute chain reaches (q0/qd0 whole for an indexed field).

        Args:
            inputs: (params, scenario).

        Returns:
            The node.
        """
        obj = inputs[0] if self.root == "params" else inputs[1]
        for a in self.attrs:
            obj = getattr(obj, a)
        return obj

    def get(self, inputs) -> np.ndarray:
        """The field's value (of every row of a batch).

        Args:
            inputs: (params, scenario), possibly batched.

        Returns:
            The value as a numpy array.
        """
        v = np.asarray(self.node(inputs))
        return v[..., self.index] if self.index is not None else v

    def set(self, inputs, value, rows=None):
        """A copy of the inputs with this field set.

        Args:
            inputs: (params, scenario), possibly batched.
            value: the value(s) to set (SI).
            rows: rows of a batch to set (None: all).

        Returns:
            The new (params, scenario), the field as float64 numpy arrays.
        """

        def replace(a):
            a = np.array(a, dtype=np.float64, copy=True)
            sel = (slice(None) if rows is None else rows,)
            if self.index is not None:
                sel = sel + (self.index,) if a.ndim > 1 else (self.index,)
            elif a.ndim == 0:
                return np.asarray(value, dtype=np.float64)
            a[sel] = value
            return a

        return eqx.tree_at(self.node, inputs, replace_fn=replace)


def set_traced(targets, values, inputs):
    """(params, scenario) with each target set to its value, traceable (jit/vmap/grad).

    The one traced setter of the package (tuning's tunables, reliability's standard
    space).  Entries of one q0/qd0 vector are set together; unlike `Target.set`, the
    values stay traced JAX arrays (no host copy).

    Args:
        targets: the `Target`s (distinct fields).
        values: one value per target (SI), e.g. a (n,) array.
        inputs: (params, scenario).

    Returns:
        The new (params, scenario).
    """
    scalars = [(t, values[i]) for i, t in enumerate(targets) if t.index is None]
    vectors: dict = {}
    for i, t in enumerate(targets):
        if t.index is not None:
            vectors.setdefault((t.root, t.attrs), (t, []))[1].append((t.index, values[i]))
    if scalars:
        inputs = eqx.tree_at(
            lambda tree: tuple(t.node(tree) for t, _ in scalars),
            inputs,
            replace=tuple(v for _, v in scalars),
        )
    for t, entries in vectors.values():
        idx = np.array([j for j, _ in entries])
        vals = jnp.stack([jnp.asarray(v) for _, v in entries])
        inputs = eqx.tree_at(t.node, inputs, replace_fn=lambda a: jnp.asarray(a).at[idx].set(vals))
    return inputs


def _fields_of(obj) -> list[str]:
    return [f.name for f in dataclasses.fields(obj) if not f.metadata.get("static", False)]


def resolve_field(path: str, inputs) -> Target:
    """Resolve a field path (see the module docstring) against (params, scenario).

    Args:
        path: e.g. "params.m_s", "q0.alpha", "schedule.law.K_B1".
        inputs: (params, scenario) whose structure the path is resolved in.

    Returns:
        The `Target`.

    Raises:
        SweepSpecError: an empty or unknown path, a path that names a structure, a static
            field, or a field that is not a real scalar.
    """
    if not isinstance(path, str) or not path:
        raise SweepSpecError(f"field names must be non-empty strings, got {path!r}")
    head, *rest = path.split(".")
    if head not in _ROOTS:
        raise SweepSpecError(
            f"unknown field {path!r}: the first part must be one of {', '.join(_ROOTS)}"
        )
    root, prefix = _ROOTS[head]
    if head in ("q0", "qd0"):
        if len(rest) != 1 or rest[0] not in COORDINATES:
            raise SweepSpecError(
                f"unknown field {path!r}: {head} entries are "
                f"{', '.join(f'{head}.{c}' for c in COORDINATES)}"
            )
        return Target(path, root, prefix, COORDINATES.index(rest[0]))
    if not rest:
        raise SweepSpecError(f"field {path!r} names a structure; name one of its fields")
    obj = inputs[0] if root == "params" else inputs[1]
    for a in prefix:
        obj = getattr(obj, a)
    attrs = list(prefix)
    for i, name in enumerate(rest):
        here = ".".join([head, *rest[:i]])
        if not dataclasses.is_dataclass(obj):
            raise SweepSpecError(f"unknown field {path!r}: {here} is not a structure")
        fields = {f.name: f for f in dataclasses.fields(obj)}
        if name not in fields:
            raise SweepSpecError(
                f"unknown field {path!r}: {type(obj).__name__} ({here}) has no field "
                f"{name!r}; its fields: {', '.join(_fields_of(obj))}"
            )
        if fields[name].metadata.get("static", False):
            raise SweepSpecError(
                f"field {path!r} is structural (static) and cannot be swept or set"
            )
        obj = getattr(obj, name)
        attrs.append(name)
    if dataclasses.is_dataclass(obj):
        raise SweepSpecError(
            f"field {path!r} is a {type(obj).__name__}; name one of its "
            f"fields: {', '.join(_fields_of(obj))}"
        )
    a = np.asarray(obj) if obj is not None else None
    if a is None or a.ndim != 0 or a.dtype.kind != "f":
        raise SweepSpecError(f"field {path!r} is not a real scalar (got {obj!r})")
    return Target(path, root, tuple(attrs))
