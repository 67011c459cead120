"""The package's only use of a private diffrax name, kept in one place with its test
(tests/test_simulation.py, implicit solvers through `simulate`)."""

from __future__ import annotations

import diffrax
import equinox as eqx


def resolve_root_finder_tols(solver, rtol, atol, norm):
    """Give an implicit solver's root finder the step controller's tolerances and norm.

    Only where it asks for them (diffrax's `use_stepsize_tol` placeholders), before the
    solver is wrapped (`MonitoredSolver`): diffrax cannot rewrite them through the wrapper.

    Args:
        solver: a diffrax solver (explicit solvers are returned unchanged).
        rtol: the step controller's relative tolerance.
        atol: the step controller's absolute tolerance.
        norm: the step controller's norm.

    Returns:
        The solver, with the placeholders replaced.
    """
    from diffrax._root_finder import use_stepsize_tol

    if not isinstance(solver, diffrax.AbstractImplicitSolver):
        return solver
    values = {"rtol": rtol, "atol": atol, "norm": norm}
    for attr, value in values.items():
        if getattr(solver.root_finder, attr) is use_stepsize_tol:
            solver = eqx.tree_at(lambda s, a=attr: getattr(s.root_finder, a), solver, value)
    return solver
