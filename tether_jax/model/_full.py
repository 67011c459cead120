"""The full longitudinal model: C1 and C2 integrated with the other coordinates (the stiff C2
mode, ~3.24 Omega, resolved by the solver's steps)."""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp

from ._control import control_forces
from ._environment import aerodynamic_forces
from ._linalg import barrier, implicit_solution, solve_arrow_entries
from ._longitudinal import AbstractLongitudinalModel
from ._state import TIME, unpack
from ._system import (
    System,
    acceleration_residual,
    acceleration_system,
    apply_limit,
    context,
    kelvin_voigt,
    raw_thrusts,
)
from ._traced import traced_once


@traced_once  # one Python trace per program (`_traced.py`)
def vector_field_and_thrusts(theta, y, sys: System, implicit: bool = True):
    """The vector field of the full model and the applied thrusts.

    Args:
        theta: true anomaly [rad].
        y: the state (N_STATE,).
        sys: the `System`.
        implicit: differentiate the acceleration solve by the implicit function theorem
            (`_linalg.implicit_solution`; the default, and what `vector_field` does) or,
            with False, through the assembly of the mass matrix and the elimination
            (same numbers; kept as the reference for the tests and the gradient
            benchmark).

    Returns:
        (dy/dtheta, T): the vector field (N_STATE,) and the thrusts after saturation
        (3,) [N].
    """
    p, opt = sys.params, sys.options
    q, qd, eta = unpack(y)
    ctx = context(sys, theta, q, qd, eta)
    T = apply_limit(sys, ctx, raw_thrusts(sys, theta, q, qd, ctx))
    forces = control_forces(T, q, ctx.scale)  # S, Eq. 8
    forces = forces + aerodynamic_forces(p, ctx.orbit, theta, q, qd, ctx.eta_p, ctx.L, opt)  # P
    forces = forces - kelvin_voigt(sys, ctx, q, qd)
    args = (sys, theta, q, qd, eta, ctx, forces)
    fns = (_solve_qdd, _qdd_residual, solve_arrow_entries)
    qdd = implicit_solution(fns, args) if implicit else _solve_qdd(args)[0]
    dt_dtheta = 1.0 / ctx.orbit.thetadot
    f = jnp.concatenate([qd, qdd, jnp.stack([ctx.eta_p, dt_dtheta]), jnp.abs(T) * dt_dtheta])
    return f, T


def _qdd_residual(qdd, args):
    sys, theta, q, qd, eta, ctx, forces = args
    return acceleration_residual(sys, theta, q, qd, eta, ctx, forces)(qdd)


def _solve_qdd(args):
    """(q'', M): A1-A8 are affine in q'', r = M q'' + r0, with M of the arrow structure
    of `ARROW_ROWS` in closed form (`acceleration_system`: its entries, no (8, 8)
    array), solved by its Schur complement (`solve_arrow_entries`).  An optimization
    barrier keeps XLA from fusing the assembly into every operation of the solve (each
    would recompute its terms)."""
    M, r0 = acceleration_system(*args)
    M, r0 = barrier((M, r0))
    return solve_arrow_entries(M, -r0), M


class FullModel(AbstractLongitudinalModel):
    """C1, C2 integrated (the paper's model; the default).

    The methods are those of `AbstractLongitudinalModel`.

    Attributes:
        name: "full".
        resolves_fast_mode: True (the monitors sample inside each step).
        two_phase: False.
        event_root_tol: (rtol, atol) [rad] of the event root find.
    """

    name: ClassVar[str] = "full"
    resolves_fast_mode: ClassVar[bool] = True
    two_phase: ClassVar[bool] = False
    event_root_tol: ClassVar[tuple[float, float]] = (1e-10, 1e-12)

    def vector_field(self, theta, y, sys):
        return vector_field_and_thrusts(theta, y, sys)[0]

    def vector_field_and_thrusts(self, theta, y, sys, implicit: bool = True):
        return vector_field_and_thrusts(theta, y, sys, implicit)

    def state_and_thrusts(self, sys, theta, y):
        q, qd, eta = unpack(y)
        ctx = context(sys, theta, q, qd, eta)
        T = apply_limit(sys, ctx, raw_thrusts(sys, theta, q, qd, ctx))
        return q, qd, eta, jnp.zeros((2,), y.dtype), T

    def physical_state(self, sys, theta, y):
        q, qd, eta = unpack(y)  # no thrusts needed: skip their (traced) evaluation
        return q, qd, eta, jnp.zeros((2,), y.dtype)

    def smooth_impulse_rates(self, theta, y, sys, delta, implicit: bool = True):
        f, T = vector_field_and_thrusts(theta, y, sys, implicit)
        return f, (jnp.sqrt(T**2 + delta**2) - delta) * f[TIME]  # f[TIME] = dt/dtheta
