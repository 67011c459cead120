"""The solvers known by name (the CLI, sweep specs, tuning): one table."""

from __future__ import annotations

import diffrax
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import numpy as np


def as_solver(solver, *, differentiable: bool = False):
    """A diffrax solver from a name in `SOLVERS` (or an adaptive solver, unchanged).

    The looped step is for forward solves only: reverse mode recomputes each step from
    checkpoints, the recomputed looped step is not bit for bit its forward pass (XLA
    fuses the two programs differently), and on this stiff problem the step-size
    controller's accept/reject decisions then diverge between the passes, so the
    gradient is wrong (found by the finite-difference gradient test of
    tests/test_tuning.py; docs/api.md, `GRAD_SOLVERS`); diffrax's stage loop recomputes
    exactly.

    Args:
        solver: a name in `SOLVERS` (any case), or an adaptive diffrax solver instance.
        differentiable: for a solve that is differentiated (`tuning.GradConfig`): names
            map to diffrax's own steps (`GRAD_SOLVERS`), and a looped solver becomes the
            diffrax solver of the same tableau.

    Returns:
        A diffrax solver instance.

    Raises:
        ValueError: an unknown name, or not an adaptive diffrax solver.
    """
    table = GRAD_SOLVERS if differentiable else SOLVERS
    if isinstance(solver, str):
        try:
            return table[solver.lower()]()
        except KeyError:
            raise ValueError(
                f"unknown solver {solver!r}; known: {', '.join(table)} (or "
                f"pass an adaptive diffrax solver, e.g. diffrax.Dopri8())"
            ) from None
    if not isinstance(solver, diffrax.AbstractAdaptiveSolver):
        raise ValueError(
            f"SolverConfig.solver must be an adaptive diffrax solver (e.g. "
            f"diffrax.Dopri8()) or one of {', '.join(table)}, got "
            f"{solver!r}"
        )
    if differentiable and isinstance(solver, _LoopedRK):
        return _DIFFRAX_OF[type(solver)]()
    return solver


class _LoopedRK:
    """The step of an explicit FSAL Runge-Kutta tableau as one `fori_loop` over stages on a
    (stages, n) array, each stage combined by a multiply-and-reduce.

    diffrax's own step combines the stages with a dot product of the tableau row and the
    stage array; under `vmap` (a batch of retrievals) that array is (batch, stages, n),
    and XLA:CPU transposes all of it for every stage to call its matrix-vector kernel:
    the largest single cost of a batched step.  Here the combination is an elementwise
    product summed over the stage axis (no transpose), the loop body holds one copy of
    the vector field (as diffrax's), f(t0, y0) is evaluated by the first step and then
    carried (FSAL), and the dense output is diffrax's (`interpolation_cls` of the
    tableau).  The result agrees with diffrax's step to rounding (a different summation
    order).  For forward solves only: see `as_solver(..., differentiable=True)`."""

    def init(self, terms, t0, t1, y0, args):
        if not (self.tableau.fsal and self.tableau.ssal):
            raise ValueError(f"{type(self).__name__}: the looped step needs an FSAL tableau")
        # as diffrax's own step: f(t0, y0) is evaluated by the first step, not here
        return jnp.asarray(True), jnp.zeros_like(y0)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        tab = self.tableau
        n_stages = tab.num_stages
        a = np.zeros((n_stages, n_stages))
        for i, row in enumerate(tab.a_lower):
            a[i + 1, : i + 1] = row
        c = np.concatenate([[0.0], tab.c])
        dtype = jnp.result_type(y0)
        a, c = jnp.asarray(a, dtype), jnp.asarray(c, dtype)
        b_err = jnp.asarray(tab.b_error, dtype)
        first_step, f0 = solver_state
        # the first step, or a jump at t0: f(t0, y0) is stale (a real branch under vmap:
        # the predicate is unbatched, any member)
        fresh = eqxi.unvmap_any(first_step | made_jump)
        f0 = jax.lax.cond(fresh, lambda: terms.vf(t0, y0, args), lambda: f0)
        dt = t1 - t0
        ks = jnp.zeros((n_stages,) + jnp.shape(y0), dtype).at[0].set(f0 * dt)

        def combine(row, ks):  # sum_j row[j] ks[j], elementwise (no dot, no reduce op)
            out = row[0] * ks[0]
            for j in range(1, n_stages):
                out = out + row[j] * ks[j]
            return out

        def stage(i, carry):
            ks, _ = carry
            y_i = y0 + combine(a[i], ks)
            f_i = terms.vf(t0 + c[i] * dt, y_i, args)
            return ks.at[i].set(f_i * dt), f_i

        ks, f1 = jax.lax.fori_loop(1, n_stages, stage, (ks, f0))
        if tab.ssal:  # the last stage's input is y1
            y1 = y0 + combine(a[n_stages - 1], ks)
        else:
            y1 = y0 + combine(jnp.asarray(tab.b_sol, dtype), ks)
        y_error = combine(b_err, ks)
        dense_info = dict(y0=y0, y1=y1, k=ks)
        return y1, y_error, dense_info, (jnp.asarray(False), f1), diffrax.RESULTS.successful


class LoopedDopri8(_LoopedRK, diffrax.Dopri8):
    """diffrax's Dopri8 with the stage combination of `_LoopedRK`: the package's default.

    8th order, an embedded 7th-order error estimate, 8th-order dense output (diffrax's).
    """


class LoopedTsit5(_LoopedRK, diffrax.Tsit5):
    """diffrax's Tsit5 with the stage combination of `_LoopedRK`."""


class LoopedDopri5(_LoopedRK, diffrax.Dopri5):
    """diffrax's Dopri5 with the stage combination of `_LoopedRK`."""


# the solvers known by name (CLI, sweep specs, tuning): one table, name -> (forward
# solves, differentiated solves)
_TABLE = {
    "dopri8": (LoopedDopri8, diffrax.Dopri8),
    "dopri5": (LoopedDopri5, diffrax.Dopri5),
    "tsit5": (LoopedTsit5, diffrax.Tsit5),
}
SOLVERS = {name: fwd for name, (fwd, _) in _TABLE.items()}
GRAD_SOLVERS = {name: grad for name, (_, grad) in _TABLE.items()}
_DIFFRAX_OF = dict(_TABLE.values())
