"""`System` (the `args` pytree of diffrax) and the stages every longitudinal model's vector
field is built from.

Pipeline per call (each a small pure stage):
    orbit -> groups -> eta' (schedule) -> thrusts (control, saturation) -> S (Eq. 8)
    -> P (aerodynamics) -> mass matrix & bias of A1-A8 (with eta'' from the schedule
    by jvp) -> q''.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ._control import Control, nondimensional_thrusts
from ._equations import kelvin_voigt_forces, mass_entries, residual
from ._linalg import stack_entries
from ._options import ModelOptions
from ._params import NDGroups, Orbit, Params, force_scale, nd_groups, orbit_at
from ._state import length
from .measurements import measured_state
from .schedules import AbstractSchedule


class System(eqx.Module):
    """Everything the vector field needs: the `args` pytree of diffrax.

    Attributes:
        params: the `Params`.
        control: the thruster `Control`.
        schedule: the length schedule (`AbstractSchedule`).
        options: the `ModelOptions` (default: the corrected model).
    """

    params: Params
    control: Control
    schedule: AbstractSchedule
    options: ModelOptions = ModelOptions()


class Context(eqx.Module):
    """Per-evaluation quantities shared by the stages of the vector field.

    Attributes:
        orbit: the `Orbit` at this true anomaly.
        L: unstretched length [m].
        nd: the `NDGroups` at this state.
        eta_p: eta' from the schedule.
        scale: m_s L thetadot^2 [N], the unit of the nondimensional forces (Eq. 9).
    """

    orbit: Orbit
    L: jax.Array
    nd: NDGroups
    eta_p: jax.Array
    scale: jax.Array  # m_s L thetadot^2 [N], the unit of the nondimensional forces (Eq. 9)


def context(sys: System, theta, q, qd, eta) -> Context:
    p = sys.params
    orbit = orbit_at(p, theta)
    L = length(p, eta)
    nd = nd_groups(p, L, orbit.thetadot, orbit.F, orbit.G)
    eta_p = sys.schedule.eta_prime(p, theta, q, qd, eta)
    return Context(orbit, L, nd, eta_p, force_scale(p, L, orbit.thetadot))


def raw_thrusts(sys: System, theta, q, qd, ctx: Context):
    """The thrusts of Eqs. 13, 15, 16 (plus `Control.feedforward`, if any) before
    saturation and gating.

    Args:
        sys: the `System`.
        theta: true anomaly [rad].
        q: coordinates (8,).
        qd: their rates (8,).
        ctx: the `Context` at this state.

    Returns:
        (T_alpha, T_gamma, T_c) (3,) [N].
    """
    ctl = sys.control
    if ctl.measured:  # Eqs. 19-20: the laws see the sensors' reconstruction
        q, qd = measured_state(q, qd, ctx.L, ctx.eta_p, theta, ctl.noise)
    omega_c = jnp.sqrt(ctx.nd.omega_c2)
    T_nd = nondimensional_thrusts(ctl.gains, q, qd, ctx.eta_p, ctx.nd.nu, omega_c, ctx.L)
    T = T_nd * ctx.scale
    if ctl.feedforward is not None:  # open-loop thrust on top (`_feedforward.py`)
        T = T + ctl.feedforward(jnp.log(ctx.L / sys.params.L_initial))
    return T


def apply_limit(sys: System, ctx: Context, T):
    """Saturation at +-T_max and the switch-on at L_on.

    The switch-on is hard, or the logistic of width `Control.gate_width`.

    Args:
        sys: the `System`.
        ctx: the `Context` at this state.
        T: thrusts (3,) [N].

    Returns:
        The applied thrusts (3,) [N].
    """
    ctl = sys.control
    T = ctl.limit(T, sys.params.thrust_limit)
    if ctl.gate_width is None:
        return jnp.where(ctx.L <= ctl.L_on, T, 0.0)
    return T * jax.nn.sigmoid((ctl.L_on - ctx.L) / ctl.gate_width)


def tau_theta(sys: System, ctx: Context):
    """The Kelvin-Voigt retardation time in true anomaly.

    Args:
        sys: the `System`.
        ctx: the `Context` at this state.

    Returns:
        tau thetadot [rad] (0.0 unless `ModelOptions.kelvin_voigt`).
    """
    if not sys.options.kelvin_voigt:
        return 0.0
    return sys.params.kv_retardation_time * ctx.orbit.thetadot  # d/dt = thetadot d/dtheta


def kelvin_voigt(sys: System, ctx: Context, q, qd):
    """The material-damping generalized forces.

    Args:
        sys: the `System`.
        ctx: the `Context` at this state.
        q: coordinates (8,).
        qd: their rates (8,).

    Returns:
        The forces (8,), nondimensional (0.0 unless `ModelOptions.kelvin_voigt`).
    """
    if not sys.options.kelvin_voigt:
        return 0.0
    return kelvin_voigt_forces(q, qd, ctx.nd, tau_theta(sys, ctx))


def acceleration_residual(sys: System, theta, q, qd, eta, ctx: Context, forces):
    """The residual of A1-A8 at this state, as a function of q''.

    eta'' is taken exactly along the trajectory (a jvp of the schedule's eta').

    Args:
        sys: the `System`.
        theta: true anomaly [rad].
        q: coordinates (8,).
        qd: their rates (8,).
        eta: ln(L / L_initial).
        ctx: the `Context` at this state.
        forces: the generalized forces (8,), nondimensional.

    Returns:
        A function q'' (8,) -> residual (8,).
    """
    p = sys.params

    def eta_pp(qdd):
        # eta'' = d/dtheta eta'(theta, q, q', eta), exact (affine in q'')
        f = lambda th, a, b, e: sys.schedule.eta_prime(p, th, a, b, e)  # noqa: E731
        return jax.jvp(f, (theta, q, qd, eta), (jnp.ones_like(theta), qd, qdd, ctx.eta_p))[1]

    def r(qdd):
        return residual(qdd, eta_pp(qdd), q, qd, ctx.eta_p, ctx.nd, forces, sys.options)

    return r


def acceleration_entries(sys: System, theta, q, qd, eta, ctx: Context):
    """d residual / d q'' of A1-A8 at this state (the mass matrix M), in closed form.

    `mass_entries`' M plus e g^T where the schedule's eta' depends on the rates (Eq. 17:
    eta'' = eta''(q'' = 0) + g . q'', g = d eta' / d q'); g enters the alpha and gamma
    columns only (the other rates do not enter any length law here: the tests compare
    the whole matrix with forward-mode derivatives for every scenario), so M keeps its
    arrow structure.  Without forward-mode tangents of the residual, which cost about
    four residuals.

    Args:
        sys: the `System`.
        theta: true anomaly [rad].
        q: coordinates (8,).
        qd: their rates (8,).
        eta: ln(L / L_initial).
        ctx: the `Context` at this state.

    Returns:
        M as 8 rows of 8 scalars (`solve_arrow_entries` reads them).
    """
    p = sys.params
    g = jax.grad(lambda b: sys.schedule.eta_prime(p, theta, q, b, eta))(qd)
    M, e = mass_entries(q, ctx.nd, sys.options)
    return [[row[0] + e[i] * g[0], row[1] + e[i] * g[1], *row[2:]] for i, row in enumerate(M)]


def acceleration_matrix(sys: System, theta, q, qd, eta, ctx: Context):
    """`acceleration_entries` as an (8, 8) array.

    Args:
        sys: the `System`.
        theta: true anomaly [rad].
        q: coordinates (8,).
        qd: their rates (8,).
        eta: ln(L / L_initial).
        ctx: the `Context` at this state.

    Returns:
        M, (8, 8).
    """
    return stack_entries(acceleration_entries(sys, theta, q, qd, eta, ctx), q.dtype)


def acceleration_system(sys: System, theta, q, qd, eta, ctx: Context, forces):
    """A1-A8 at this state as the affine system M q'' + r0 = 0.

    Args:
        sys: the `System`.
        theta: true anomaly [rad].
        q: coordinates (8,).
        qd: their rates (8,).
        eta: ln(L / L_initial).
        ctx: the `Context` at this state.
        forces: the generalized forces (8,), nondimensional.

    Returns:
        (M, r0): `acceleration_entries` (8 rows of 8 scalars) and the residual at
        q'' = 0, (8,).
    """
    r0 = acceleration_residual(sys, theta, q, qd, eta, ctx, forces)(jnp.zeros_like(q))
    return acceleration_entries(sys, theta, q, qd, eta, ctx), r0
