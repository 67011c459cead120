"""`traced_once`: a model function traced once per program and argument signature.

A solve evaluates the model from the solver's stages, its error estimate, the monitors,
the event conditions and their root find, and the output grid: the full model's vector
field ran 9 times while one Fig. 4 solve was traced, the quasi-static slow solve 21 times
in a Fig. 2 solve, each Python trace of an acceleration solve ~0.7 s.
`jax.jit(..., inline=True)` keeps the traced jaxpr in JAX's cache and inlines it at every
call: the emitted program is the computation without the decorator, with no function
calls (XLA's compile time unchanged within noise; the reproduced report byte-identical),
only the Python tracing is done once.  A plain nested jit
would also cache the trace, but it lowers to function calls that lengthen XLA's compile
(measured: +20 % on the quasi-static Fig. 2 solve); docs/performance.md, "Tracing".
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax


def traced_once(fn):
    """`fn`, with its trace cached: array leaves of the arguments traced, the rest static.

    Args:
        fn: a function of pytrees (e.g. `(theta, y, sys)`) returning arrays; its
            non-array leaves (options, schedules, Python scalars) must be hashable, as
            for `equinox.filter_jit`.

    Returns:
        A function with `fn`'s signature and results, transformable as `fn` (jit, vmap,
        grad, custom derivatives inside).
    """

    @functools.partial(jax.jit, static_argnums=(1, 2), inline=True)
    def traced(dynamic_leaves, static_leaves, treedef):
        leaves = _merge(dynamic_leaves, static_leaves)
        args, kwargs = jax.tree_util.tree_unflatten(treedef, leaves)
        return fn(*args, **kwargs)

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        leaves, treedef = jax.tree_util.tree_flatten((args, kwargs))
        dynamic = [x if eqx.is_array(x) else None for x in leaves]
        static = tuple(_Static(x) if not eqx.is_array(x) else None for x in leaves)
        return traced(dynamic, static, treedef)

    return wrapper


class _Static:
    """A static leaf, hashed and compared by value (floats, strings, functions)."""

    __slots__ = ("value",)

    def __init__(self, value):
        self.value = value

    def __hash__(self):
        return hash((type(self.value), self.value))

    def __eq__(self, other):
        return (
            isinstance(other, _Static)
            and type(self.value) is type(other.value)
            and self.value == other.value
        )


def _merge(dynamic, static):
    return [s.value if s is not None else d for d, s in zip(dynamic, static, strict=True)]
