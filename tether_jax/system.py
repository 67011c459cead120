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
from .dynamics import end_strains, mass_and_bias, residual, solve_unrolled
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
    sensor) instead of the true state."""

    gains: Gains
    L_on: float = 1e12  # thrusters fire for L <= L_on [m] (Fig. 2: always; Figs. 3/4: 20 km)
    limit: ThrustLimit = ThrustLimit()
    measured: bool = eqx.field(static=True, default=False)
    noise: SensorNoise | None = None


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


def thrusts(sys: System, theta, y):
    """Applied thrusts (T_alpha, T_gamma, T_c) [N] after saturation and gating."""
    p = sys.params
    q, qd, eta = unpack(y)
    orbit = orbit_at(p, theta)
    L = length(p, eta)
    nd = nd_groups(p, L, orbit.thetadot, orbit.F, orbit.G)
    eta_p = sys.schedule.eta_prime(p, theta, q, qd, eta)
    return _thrusts(sys, theta, q, qd, eta_p, nd, L, orbit.thetadot)


def _thrusts(sys, theta, q, qd, eta_p, nd, L, thetadot):
    p = sys.params
    ctl = sys.control
    if ctl.measured:  # Eqs. 19-20: the laws see the sensors' reconstruction
        q, qd = measured_state(q, qd, L, eta_p, theta, ctl.noise)
    T_nd = nondimensional_thrusts(ctl.gains, q, qd, eta_p, nd.nu, jnp.sqrt(nd.omega_c2), L)
    T = ctl.limit(T_nd * force_scale(p, L, thetadot), p.thrust_limit)
    return jnp.where(L <= ctl.L_on, T, 0.0)


def vector_field(theta, y, sys: System):
    """dy/dtheta for the full nonlinear model (A1-A8) with control and drag."""
    p, opt = sys.params, sys.options
    q, qd, eta = unpack(y)
    orbit = orbit_at(p, theta)
    L = length(p, eta)
    nd = nd_groups(p, L, orbit.thetadot, orbit.F, orbit.G)
    eta_p = sys.schedule.eta_prime(p, theta, q, qd, eta)

    T = _thrusts(sys, theta, q, qd, eta_p, nd, L, orbit.thetadot)
    forces = control_forces(T, q, force_scale(p, L, orbit.thetadot))  # S, Eq. 8
    forces = forces + aerodynamic_forces(p, orbit, theta, q, qd, eta_p, L, opt)  # P

    def eta_pp(qdd):
        # eta'' = d/dtheta eta'(theta, q, q', eta), exact (affine in q'')
        f = lambda th, a, b, e: sys.schedule.eta_prime(p, th, a, b, e)  # noqa: E731
        return jax.jvp(f, (theta, q, qd, eta), (jnp.ones_like(theta), qd, qdd, eta_p))[1]

    def r(qdd):
        return residual(qdd, eta_pp(qdd), q, qd, eta_p, nd, forces, opt)

    M, r0 = mass_and_bias(r, dtype=y.dtype)
    qdd = solve_unrolled(M, -r0)
    dt_dtheta = 1.0 / orbit.thetadot
    return jnp.concatenate([qd, qdd, jnp.stack([eta_p, dt_dtheta]), jnp.abs(T) * dt_dtheta])


def outputs(sys: System, theta, y):
    """User-facing quantities at one instant (SI): dict of scalars."""
    p = sys.params
    q, qd, eta = unpack(y)
    eps0, eps1 = end_strains(q)
    T = thrusts(sys, theta, y)
    return {
        "L": length(p, eta),
        "tension_shuttle": p.EA * eps0,
        "tension_subsatellite": p.EA * eps1,
        "T_alpha": T[0],
        "T_gamma": T[1],
        "T_c": T[2],
    }


def initial_state(q0, qd0=None, dtype=jnp.float64):
    """y0 from q0 (8,) [and q0' (8,)], with eta = t = impulses = 0."""
    q0 = jnp.asarray(q0, dtype=dtype)
    qd0 = jnp.zeros_like(q0) if qd0 is None else jnp.asarray(qd0, dtype=dtype)
    return jnp.concatenate([q0, qd0, jnp.zeros((5,), dtype=dtype)])
