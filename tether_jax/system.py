"""The full vector field f(theta, y, args) in diffrax's convention.

State y (21,) = [q (8), q' (8), eta, t [s], I_alpha, I_gamma, I_c [N s]] with
q = (alpha, gamma, A1, A2, B1, B2, C1, C2), primes d/dtheta, eta = ln(L/L_i),
t the elapsed time, and I the impulse integral of |T| per thruster.

Pipeline per call (each a small pure stage):
    orbit -> groups -> eta' (schedule) -> thrusts (control, saturation) -> S (Eq. 8)
    -> P (aerodynamics) -> mass matrix & bias of A1-A8 (with eta'' from the schedule
    by jvp) -> q''.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from .control import Gains, ThrustLimit, control_forces, nondimensional_thrusts
from .dynamics import (
    end_strains,
    implicit_solution,
    kelvin_voigt_forces,
    mass_and_bias,
    residual,
    solve_unrolled,
)
from .environment import aerodynamic_forces
from .measurements import SensorNoise, measured_state
from .options import ModelOptions
from .params import Params, force_scale, nd_groups, orbit_at

N_STATE = 21
Q = slice(0, 8)
QD = slice(8, 16)
ETA, TIME = 16, 17
IMPULSE = slice(18, 21)
THRUSTERS = ("alpha", "gamma", "c")


class Control(eqx.Module):
    """Thruster control: gains, the length below which the thrusters fire, saturation,
    and what the laws see.

    measured: if True, the laws are fed the state reconstructed from the sensors of
    Eqs. 19-20 (bowing angles, range, rotations and their rates; `measurements.py`),
    optionally corrupted by `noise` (seeded, smooth Gaussian noise and bias per
    sensor) instead of the true state.

    gate_width: None (default) switches the thrusters on at L = L_on exactly (the
    paper); a positive width w [m] replaces that step by the logistic
    1 / (1 + exp((L - L_on) / w)), so that the loss is differentiable in L_on and
    across the switch (gradient-based tuning)."""

    gains: Gains
    L_on: float = 1e12  # thrusters fire for L <= L_on [m] (Fig. 2: always; Figs. 3/4: 20 km)
    limit: ThrustLimit = ThrustLimit()
    measured: bool = eqx.field(static=True, default=False)
    noise: SensorNoise | None = None
    gate_width: float | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if self.gate_width is not None and not self.gate_width > 0:
            raise ValueError(f"Control.gate_width must be None or > 0 m, got {self.gate_width!r}")


class System(eqx.Module):
    """Everything the vector field needs: the `args` pytree of diffrax."""

    params: Params
    control: Control
    schedule: Any
    options: ModelOptions = ModelOptions()


def unpack(y):
    return y[Q], y[QD], y[ETA]


def length(p: Params, eta):
    return p.L_initial * jnp.exp(eta)


class Context(eqx.Module):
    """Per-evaluation quantities shared by the stages of the vector field."""

    orbit: Any
    L: jax.Array
    nd: Any
    eta_p: jax.Array
    scale: jax.Array  # m_s L thetadot^2 [N], the unit of the nondimensional forces (Eq. 9)


def context(sys: System, theta, q, qd, eta) -> Context:
    p = sys.params
    orbit = orbit_at(p, theta)
    L = length(p, eta)
    nd = nd_groups(p, L, orbit.thetadot, orbit.F, orbit.G)
    eta_p = sys.schedule.eta_prime(p, theta, q, qd, eta)
    return Context(orbit, L, nd, eta_p, force_scale(p, L, orbit.thetadot))


def thrusts(sys: System, theta, y):
    """Applied thrusts (T_alpha, T_gamma, T_c) [N] after saturation and gating.

    In the quasi-static longitudinal model: their averages over the fast mode's phase."""
    return state_and_thrusts(sys, theta, y)[4]


def raw_thrusts(sys: System, theta, q, qd, ctx: Context):
    """Thrusts [N] of Eqs. 13, 15, 16 before saturation and gating."""
    ctl = sys.control
    if ctl.measured:  # Eqs. 19-20: the laws see the sensors' reconstruction
        q, qd = measured_state(q, qd, ctx.L, ctx.eta_p, theta, ctl.noise)
    omega_c = jnp.sqrt(ctx.nd.omega_c2)
    T_nd = nondimensional_thrusts(ctl.gains, q, qd, ctx.eta_p, ctx.nd.nu, omega_c, ctx.L)
    return T_nd * ctx.scale


def apply_limit(sys: System, ctx: Context, T):
    """Saturation at +-T_max and the switch-on at L_on (hard, or logistic of width
    `gate_width`)."""
    ctl = sys.control
    T = ctl.limit(T, sys.params.thrust_limit)
    if ctl.gate_width is None:
        return jnp.where(ctx.L <= ctl.L_on, T, 0.0)
    return T * jax.nn.sigmoid((ctl.L_on - ctx.L) / ctl.gate_width)


def tau_theta(sys: System, ctx: Context):
    """Kelvin-Voigt retardation time in true anomaly [rad] (0 with damping off)."""
    if not sys.options.kelvin_voigt:
        return 0.0
    return sys.params.kv_retardation_time * ctx.orbit.thetadot  # d/dt = thetadot d/dtheta


def kelvin_voigt(sys: System, ctx: Context, q, qd):
    """Material-damping generalized forces (0 unless `ModelOptions.kelvin_voigt`)."""
    if not sys.options.kelvin_voigt:
        return 0.0
    return kelvin_voigt_forces(q, qd, ctx.nd, tau_theta(sys, ctx))


def vector_field(theta, y, sys: System):
    """dy/dtheta for the nonlinear model (A1-A8) with control and drag.

    `ModelOptions.longitudinal` selects the full model or the quasi-static treatment of
    the fast longitudinal mode (`fast_mode.vector_field`)."""
    if sys.options.longitudinal == "quasi_static":
        from .fast_mode import vector_field as reduced

        return reduced(theta, y, sys)
    return vector_field_and_thrusts(theta, y, sys)[0]


def vector_field_and_thrusts(theta, y, sys: System, implicit: bool = True):
    """(dy/dtheta, T [N]) of the full model: the vector field and the applied thrusts.

    implicit: differentiate the acceleration solve by the implicit function theorem
    (`dynamics.implicit_solution`; the default, and what `vector_field` does) or, with
    False, through the forward-mode assembly of the mass matrix and the elimination
    (same numbers; kept as the reference for the tests and the gradient benchmark)."""
    p, opt = sys.params, sys.options
    q, qd, eta = unpack(y)
    ctx = context(sys, theta, q, qd, eta)
    T = apply_limit(sys, ctx, raw_thrusts(sys, theta, q, qd, ctx))
    forces = control_forces(T, q, ctx.scale)  # S, Eq. 8
    forces = forces + aerodynamic_forces(p, ctx.orbit, theta, q, qd, ctx.eta_p, ctx.L, opt)  # P
    forces = forces - kelvin_voigt(sys, ctx, q, qd)
    args = (sys, theta, q, qd, eta, ctx, forces)
    qdd = implicit_solution((_solve_qdd, _qdd_residual), args) if implicit else _solve_qdd(args)[0]
    dt_dtheta = 1.0 / ctx.orbit.thetadot
    f = jnp.concatenate([qd, qdd, jnp.stack([ctx.eta_p, dt_dtheta]), jnp.abs(T) * dt_dtheta])
    return f, T


def _qdd_residual(qdd, args):
    sys, theta, q, qd, eta, ctx, forces = args
    return acceleration_residual(sys, theta, q, qd, eta, ctx, forces)(qdd)


def _solve_qdd(args):
    """(q'', M): A1-A8 are affine in q'', r = M q'' + r0 (M assembled by forward mode)."""
    M, r0 = mass_and_bias(lambda x: _qdd_residual(x, args), dtype=args[2].dtype)
    return solve_unrolled(M, -r0), M


def acceleration_residual(sys: System, theta, q, qd, eta, ctx: Context, forces):
    """q'' -> residual of A1-A8 at this state, eta'' taken exactly along the trajectory."""
    p = sys.params

    def eta_pp(qdd):
        # eta'' = d/dtheta eta'(theta, q, q', eta), exact (affine in q'')
        f = lambda th, a, b, e: sys.schedule.eta_prime(p, th, a, b, e)  # noqa: E731
        return jax.jvp(f, (theta, q, qd, eta), (jnp.ones_like(theta), qd, qdd, ctx.eta_p))[1]

    def r(qdd):
        return residual(qdd, eta_pp(qdd), q, qd, ctx.eta_p, ctx.nd, forces, sys.options)

    return r


def physical_state(sys: System, theta, y):
    """(q, q', eta, swing) with q the generalized coordinates the user reads.

    Full model: y itself and zero swing.  Quasi-static model: C2 is the slaved
    (quasi-static) value and C2' = 0, and `swing` (2,) holds the amplitude of the
    fast-mode strain oscillation at the shuttle and subsatellite ends."""
    if sys.options.longitudinal == "quasi_static":
        return state_and_thrusts(sys, theta, y)[:4]
    q, qd, eta = unpack(y)  # no thrusts needed: skip their (traced) evaluation
    return q, qd, eta, jnp.zeros((2,), y.dtype)


def state_and_thrusts(sys: System, theta, y):
    """(q, q', eta, swing, T): `physical_state` and `thrusts` from one evaluation."""
    if sys.options.longitudinal == "quasi_static":
        from .fast_mode import state_and_thrusts as reduced

        return reduced(sys, theta, y)
    q, qd, eta = unpack(y)
    ctx = context(sys, theta, q, qd, eta)
    T = apply_limit(sys, ctx, raw_thrusts(sys, theta, q, qd, ctx))
    return q, qd, eta, jnp.zeros((2,), y.dtype), T


def outputs(sys: System, theta, y):
    """User-facing quantities at one instant (SI): dict of scalars.  The tensions are
    the instantaneous ones (full model) or the slow, mean ones (quasi-static model; the
    fast-mode swing about them is in `physical_state`)."""
    return outputs_and_q(sys, theta, y)[0]


def outputs_and_q(sys: System, theta, y):
    """(`outputs`, q) from one evaluation."""
    p = sys.params
    q, qd, eta, swing, T = state_and_thrusts(sys, theta, y)
    eps0, eps1 = end_strains(q)
    return {
        "L": length(p, eta),
        "tension_shuttle": p.EA * eps0,
        "tension_subsatellite": p.EA * eps1,
        "tension_swing_shuttle": p.EA * swing[0],
        "tension_swing_subsatellite": p.EA * swing[1],
        "T_alpha": T[0],
        "T_gamma": T[1],
        "T_c": T[2],
    }, q


def initial_state(q0, qd0=None, dtype=jnp.float64):
    """y0 from q0 (8,) [and q0' (8,)], with eta = t = impulses = 0."""
    q0 = jnp.asarray(q0, dtype=dtype)
    qd0 = jnp.zeros_like(q0) if qd0 is None else jnp.asarray(qd0, dtype=dtype)
    return jnp.concatenate([q0, qd0, jnp.zeros((5,), dtype=dtype)])
