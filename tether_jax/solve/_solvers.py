"""The solvers known by name (the CLI, sweep specs, tuning): one table."""

from __future__ import annotations

import diffrax

# the solvers known by name (CLI, sweep specs, tuning): one table
SOLVERS = {"dopri8": diffrax.Dopri8, "dopri5": diffrax.Dopri5, "tsit5": diffrax.Tsit5}


def as_solver(solver):
    """A diffrax solver from a name in `SOLVERS` (or an adaptive solver, unchanged)."""
    if isinstance(solver, str):
        try:
            return SOLVERS[solver.lower()]()
        except KeyError:
            raise ValueError(
                f"unknown solver {solver!r}; known: {', '.join(SOLVERS)} (or "
                f"pass an adaptive diffrax solver, e.g. diffrax.Dopri8())"
            ) from None
    if not isinstance(solver, diffrax.AbstractAdaptiveSolver):
        raise ValueError(
            f"SolverConfig.solver must be an adaptive diffrax solver (e.g. "
            f"diffrax.Dopri8()) or one of {', '.join(SOLVERS)}, got "
            f"{solver!r}"
        )
    return solver
