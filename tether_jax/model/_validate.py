"""Validation helpers shared by the model's modules: concreteness (traced values are
checked inside compiled code instead) and running every constructor check of a tree."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax


def is_concrete(x) -> bool:
    """Whether `x` has a value now.

    Args:
        x: any value.

    Returns:
        True unless `x` is a tracer (inside jit/vmap/grad, where values are unknown).
    """
    return not isinstance(x, jax.core.Tracer)


def validate_tree(tree) -> None:
    """Run every `__check_init__` in a pytree of modules.

    `eqx.tree_at` and `dataclasses.replace` of a leaf skip these checks, so the public
    entry points call this on what they are given.  Works on batches too (any invalid
    member raises); traced values are skipped.

    Args:
        tree: modules, nested in modules, tuples and lists (e.g. (params, scenario)).

    Raises:
        ValueError: a check fails, naming the field (what the modules' checks raise).
    """

    def visit(obj):
        if isinstance(obj, eqx.Module):
            for cls in type(obj).__mro__:
                check = cls.__dict__.get("__check_init__")
                if check is not None:
                    check(obj)
            for f in dataclasses.fields(obj):
                visit(getattr(obj, f.name))
        elif isinstance(obj, tuple | list):
            for x in obj:
                visit(x)

    visit(tree)
