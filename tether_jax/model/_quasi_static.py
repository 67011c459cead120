"""Quasi-static C2: the stiff longitudinal mode slaved, its oscillation carried by averaging.

The second longitudinal mode (about 3.24 Omega: 151 per radian of orbit at 100 km,
~58,000 at 250 m) sets the step size of every explicit solver.  It lives almost entirely
in the internal stretching of the tether: its shape is (C1, C2) = (s - 1, 1) with
s = phi1 + 1 ~ 2 nu / 15, so the subsatellite barely moves and the C thruster, which
feeds back C1' + C2' = s a', barely sees it.  `ModelOptions(longitudinal="quasi_static")`
splits C2 into

* a slow part, slaved: A8 is solved as an algebraic equation for C2 (with C2'' = C2' = 0)
  together with the other seven accelerations, by one Newton step on the joint affine
  system and one simplified-Newton correction (the only non-affine couplings are
  products such as alpha'' (C1/3 + C2/5), far below the tolerances);
* a fast oscillation of amplitude a about it, carried by J = omega a^2 / 2 (the
  energy of the mode per unit modal mass over its frequency, an adiabatic invariant) in
  the state slot of C2 (the slot of C2' stays 0).  Averaging the modal equation
  m a'' + d a' + k a = phi^T f over the fast phase psi (first-order Krylov-Bogoliubov;
  omega, m, d slowly varying) gives the WKB law

      J' = -(d / m) J + <P> / (m omega),        a = sqrt(2 J / omega),

  with d the modal damping of the longitudinal block (its eta' and F terms, Kelvin-Voigt
  when enabled) and <P> the phase-averaged power of the C thruster on the mode, whose
  law sees the mode's rate s a' (saturation included: the phase average is taken of
  the saturated thrust, over `N_PHASE` points).

The slow equations see the phase-averaged thrusts, the impulse integrand is the phase
average of |T|, and the end strains swing by +-a |phi1| (shuttle) and +-a |phi1 + 3|
(subsatellite) about their quasi-static values: the monitors and the slack event use
the lower envelope.  What this drops (docs/model.md, "Quasi-static C2"): terms of
order C2' ~ eta' C2 in the other equations, the second-order (a^2) feedback of the
oscillation on the slow motion, and the modulation of the measured-state sensors by the
fast oscillation.  Its accuracy on the user-facing outputs is measured in
benchmarks/stiff.py against the full model.
"""

from __future__ import annotations

import math
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._control import control_forces
from ._environment import aerodynamic_forces
from ._linalg import implicit_solution, lu_solve_unrolled, lu_unrolled
from ._longitudinal import AbstractLongitudinalModel
from ._state import C1, C2, IMPULSE, QD, Q, unpack
from ._system import (
    Context,
    System,
    acceleration_entries,
    acceleration_residual,
    apply_limit,
    context,
    kelvin_voigt,
    raw_thrusts,
    tau_theta,
)
from ._traced import traced_once

N_PHASE = 32  # phase points of the averages (uniform: spectral for smooth integrands)


# numpy, not jnp: a module-level jnp array would start the JAX backend at import (and
# `--cpu-devices` must be set before it starts)
_PSI = 2.0 * math.pi * (np.arange(N_PHASE) + 0.5) / N_PHASE


_SIN = np.sin(_PSI)


def longitudinal_block(ctx: Context):
    """The (C1, C2) block of A7/A8 in the symmetric rows (A7, A7 - nu A8).

    Written out from A7/A8 (the test suite checks them against the residual's
    derivatives); in the symmetric rows M and K are the kinetic and strain-energy
    matrices of the longitudinal displacement (K with the (C1 + C2) EL term of A7,
    EL = eta'^2 - F eta' with eta'' left out), D holds the eta' and F terms (the
    Kelvin-Voigt part, tau K, is added by `fast_mode`).

    Args:
        ctx: the `Context` at this state.

    Returns:
        (M, D, K, d8): 2x2 nested tuples M, D, K (nondimensional) and d8, the C1', C2'
        coefficients of A8.
    """
    nd, ep = ctx.nd, ctx.eta_p
    nu, F, wc2, W2 = nd.nu, nd.F, nd.omega_c2, nd.Omega2
    kc = wc2 + ep**2 - F * ep  # omega_c^2 + EL
    M = ((1.0 + nu / 3.0, 1.0 + nu / 5.0), (1.0 + nu / 5.0, 1.0 + nu / 7.0))
    K = ((kc, kc), (kc, kc + 0.8 * nu * W2))
    d7 = (-F * (1.0 + nu / 3.0) + (2.0 + nu) * ep, -F * (1.0 + nu / 5.0) + (2.0 + 0.7 * nu) * ep)
    d8 = (-F * 2.0 / 15.0 + 0.5 * ep, -F * 2.0 / 35.0 + 19.0 / 70.0 * ep)
    D = (d7, (d7[0] - nu * d8[0], d7[1] - nu * d8[1]))
    return M, D, K, d8


def fast_mode(ctx: Context, tau_theta):
    """The fast longitudinal mode phi = (s - 1, 1) of the (C1, C2) block.

    All its quantities are free of the O(nu) cancellations that a generic 2x2 eigen-solve
    would suffer at short lengths, where nu is small (`nd_groups_at_length` gives nu for
    a `Params` and length).

    Args:
        ctx: the `Context` at this state.
        tau_theta: the Kelvin-Voigt retardation time in radians of orbit (0 without
            material damping).

    Returns:
        (omega, s, m, d): frequency omega [per rad], shape offset s = phi1 + 1, modal mass
        m and modal damping d.
    """
    nu, wc2 = ctx.nd.nu, ctx.nd.omega_c2
    M, D, K, d8 = longitudinal_block(ctx)
    kc = K[0][0]
    det_M = 8.0 * nu / 105.0 + 4.0 * nu**2 / 525.0
    det_K = 0.8 * kc * wc2  # kc (kc + 0.8 nu W2) - kc^2, nu W2 = omega_c^2
    minus_b = kc * 8.0 * nu / 105.0 + 0.8 * wc2 * (1.0 + nu / 3.0)
    lam = (minus_b + jnp.sqrt(minus_b**2 - 4.0 * det_M * det_K)) / (2.0 * det_M)
    s = lam * (2.0 * nu / 15.0) / (lam * (1.0 + nu / 3.0) - kc)
    m = 8.0 * nu / 105.0 - 4.0 * nu * s / 15.0 + s**2 * M[0][0]
    # phi^T D phi with phi = (s - 1, 1); D00 - D01 - D10 + D11 = nu (d8_0 - d8_1) exactly
    d = nu * (d8[0] - d8[1]) + s * (D[0][1] + D[1][0] - 2.0 * D[0][0]) + s**2 * D[0][0]
    d = d + tau_theta * lam * m  # Kelvin-Voigt: phi^T (tau K) phi = tau lam m
    return jnp.sqrt(lam), s, m, d


def slow_frequency(ctx: Context, omega_fast):
    """The frequency of the slow longitudinal mode: lam_slow = det K / (det M lam_fast).

    Args:
        ctx: the `Context` at this state.
        omega_fast: the fast mode's frequency [per rad] (`fast_mode`).

    Returns:
        omega_slow [per rad].
    """
    nu, wc2 = ctx.nd.nu, ctx.nd.omega_c2
    kc = wc2 + ctx.eta_p**2 - ctx.nd.F * ctx.eta_p
    det_M = 8.0 * nu / 105.0 + 4.0 * nu**2 / 525.0
    return jnp.sqrt(0.8 * kc * wc2 / (det_M * omega_fast**2))


def amplitude(J, omega):
    """The fast mode's amplitude a = sqrt(2 J / omega).

    With a zero (and zero-gradient) branch at J = 0.

    Args:
        J: the fast mode's adiabatic action.
        omega: its frequency [per rad].

    Returns:
        a (0 where 2 J / omega <= 0).
    """
    x = 2.0 * J / omega
    pos = x > 0.0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def _slow_state(y):
    """(q, q', eta, J) with C2 and C2' zeroed in q, q' (their slow values are solved for)."""
    q, qd, eta = unpack(y)
    J = q[C2]
    return q.at[C2].set(0.0), qd.at[C2].set(0.0), eta, J


def _averaged(sys: System, theta, q, qd, ctx: Context, a, omega, s):
    """Phase averages of the saturated thrusts, of |T| and of the C thruster's power on the
    fast mode, for a mode displacement a cos psi (rate -omega a sin psi)."""
    T_raw = raw_thrusts(sys, theta, q, qd, ctx)
    gains = sys.control.gains
    # T_c = -K_c omega_c (C1' + C2') + floor; the mode adds C1' + C2' = -s omega a sin psi
    dT_c = gains.K_c * jnp.sqrt(ctx.nd.omega_c2) * s * omega * a * ctx.scale  # [N]
    T_psi = jax.vmap(lambda x: apply_limit(sys, ctx, T_raw.at[2].add(dT_c * x)))(_SIN)
    T_mean = jnp.mean(T_psi, axis=0)
    T_abs = jnp.mean(jnp.abs(T_psi), axis=0)
    # <P> = <s T~_c(psi) (-omega a sin psi)>, T~ = T / scale
    power = -s * omega * a * jnp.mean(T_psi[:, 2] * _SIN) / ctx.scale
    return T_mean, T_abs, power


def _solve_slow(sys: System, theta, q, qd, eta, ctx: Context, T):
    """(q'' with C2'' = 0, slaved C2) from A1-A8 with C2 as the eighth unknown;
    differentiated by the implicit function theorem (`_linalg.implicit_solution`)."""
    p, opt = sys.params, sys.options
    aero = aerodynamic_forces(p, ctx.orbit, theta, q, qd, ctx.eta_p, ctx.L, opt)
    base = aero - kelvin_voigt(sys, ctx, q, qd)  # the forces that do not depend on C2
    z = implicit_solution((_slaved_solve, _slaved_residual), (sys, theta, q, qd, eta, ctx, T, base))
    return z.at[C2].set(0.0), z[C2]


def _slaved_residual(z, args):
    """A1-A8 residual at z = (q''_0..6, C2), with C2'' = 0."""
    sys, theta, q, qd, eta, ctx, T, base = args
    qz = q.at[C2].set(z[C2])
    forces = control_forces(T, qz, ctx.scale) + base
    return acceleration_residual(sys, theta, qz, qd, eta, ctx, forces)(z.at[C2].set(0.0))


def _slaved_solve(args):
    """(z, None): the residual is affine in q'' but bilinear in (C2, q''): one LU of its
    Jacobian at z = 0, then one simplified-Newton correction with the same factors.  The
    Jacobian's q'' columns are the mass matrix's (`acceleration_entries`, closed form),
    its C2 column one forward-mode tangent.  The Jacobian at the solution (for the
    implicit-function derivative) is left to forward mode."""
    sys, theta, q, qd, eta, ctx = args[:6]
    R = lambda z: _slaved_residual(z, args)  # noqa: E731
    zero = jnp.zeros_like(q)
    r0, dr_dc2 = jax.jvp(R, (zero,), (zero.at[C2].set(1.0),))
    M = acceleration_entries(sys, theta, q.at[C2].set(0.0), qd, eta, ctx)
    lu = lu_unrolled([[*row[:C2], dr_dc2[i]] for i, row in enumerate(M)])
    z = lu_solve_unrolled(lu, -r0)
    z = z + lu_solve_unrolled(lu, -R(z))  # simplified-Newton correction (bilinear terms)
    return z, None


class _Evaluation(NamedTuple):
    """Everything one evaluation of the quasi-static model computes at a state."""

    q: jax.Array  # with C2 and C2' zeroed (their slow values are solved for)
    qd: jax.Array
    eta: jax.Array
    J: jax.Array  # the fast mode's action (the C2 slot of the state)
    ctx: Context
    omega: jax.Array  # fast mode: frequency, shape offset, modal mass, damping
    s: jax.Array
    m: jax.Array
    d: jax.Array
    a: jax.Array  # its amplitude
    T_mean: jax.Array  # phase-averaged saturated thrusts [N], |T| and power on the mode
    T_abs: jax.Array
    power: jax.Array
    qdd: jax.Array  # q'' with C2'' = 0
    c2: jax.Array  # the slaved C2


@traced_once  # one Python trace per program (`_traced.py`)
def _evaluate(sys: System, theta, y) -> _Evaluation:
    q, qd, eta, J = _slow_state(y)
    ctx = context(sys, theta, q, qd, eta)
    omega, s, m, d = fast_mode(ctx, tau_theta(sys, ctx))
    a = amplitude(J, omega)
    T_mean, T_abs, power = _averaged(sys, theta, q, qd, ctx, a, omega, s)
    qdd, c2 = _solve_slow(sys, theta, q, qd, eta, ctx, T_mean)
    return _Evaluation(q, qd, eta, J, ctx, omega, s, m, d, a, T_mean, T_abs, power, qdd, c2)


def vector_field(theta, y, sys: System):
    """dy/dtheta of the quasi-static model.

    The same state layout as the full model, with the fast mode's action J in the slot of
    C2 and 0 in that of C2'.

    Args:
        theta: true anomaly [rad].
        y: the quasi-static state.
        sys: the `System`.

    Returns:
        dy/dtheta, shaped like y.
    """
    e = _evaluate(sys, theta, y)
    dJ = -(e.d / e.m) * e.J + e.power / (e.m * e.omega)
    dt_dtheta = 1.0 / e.ctx.orbit.thetadot
    return jnp.concatenate(
        [e.qd.at[C2].set(dJ), e.qdd, jnp.stack([e.ctx.eta_p, dt_dtheta]), e.T_abs * dt_dtheta]
    )


def state_and_thrusts(sys: System, theta, y):
    """The coordinates a user reads, the fast swing and the phase-averaged thrusts.

    Args:
        sys: the `System`.
        theta: true anomaly [rad].
        y: the quasi-static state.

    Returns:
        (q, q', eta, swing, T): q with the slaved C2, q' with C2' = 0, eta, the fast-mode
        strain amplitude at the shuttle and subsatellite ends (2,), and the
        phase-averaged thrusts (3,) [N].
    """
    e = _evaluate(sys, theta, y)
    swing = e.a * jnp.stack([jnp.abs(e.s - 1.0), jnp.abs(e.s + 2.0)])  # |phi1|, |phi1 + 3|
    return e.q.at[C2].set(e.c2), e.qd, e.eta, swing, e.T_mean


def frequency_ratio(sys: System, theta, y):
    """omega_fast / omega_slow of the longitudinal block at this state.

    The hand-over criterion of the two-phase quasi-static solve.

    Args:
        sys: the `System`.
        theta: true anomaly [rad].
        y: a full-model state.

    Returns:
        The frequency ratio (nondimensional).
    """
    q, qd, eta = unpack(y)
    ctx = context(sys, theta, q, qd, eta)
    omega = fast_mode(ctx, 0.0)[0]
    return omega / slow_frequency(ctx, omega)


def reduce_initial_state(sys: System, y0, theta=0.0):
    """The quasi-static state that starts from a full-model state.

    Projects the initial departure of (C1, C2) from the slow manifold on the fast mode
    (M-orthogonally), keeps its action J0 in the C2 slot, and removes the fast mode's C1
    component from C1 and C1'.

    Args:
        sys: the `System`.
        y0: the full-model state.
        theta: true anomaly [rad] of y0.

    Returns:
        The quasi-static y0.
    """
    theta = jnp.asarray(theta, y0.dtype)
    q, qd, eta = unpack(y0)
    c2_0, dc2_0 = q[C2], qd[C2]
    q_s, qd_s = q.at[C2].set(0.0), qd.at[C2].set(0.0)
    ctx = context(sys, theta, q_s, qd_s, eta)
    omega, s, m, _ = fast_mode(ctx, tau_theta(sys, ctx))
    T0 = apply_limit(sys, ctx, raw_thrusts(sys, theta, q_s, qd_s, ctx))
    _, c2_qs = _solve_slow(sys, theta, q_s, qd_s, eta, ctx, T0)
    nu = ctx.nd.nu
    # a_f = phi^T M delta / m with phi = (s - 1, 1) and delta the departure from the slow
    # manifold: (0, C2 - C2_qs) in position, the whole (C1', C2') in rate (the slow mode's
    # part of either is M-orthogonal to phi).  phi^T M = (e0, e1), written cancellation-free
    e0 = s * (1.0 + nu / 3.0) - 2.0 * nu / 15.0
    e1 = s * (1.0 + nu / 5.0) - 2.0 * nu / 35.0
    a0 = e1 * (c2_0 - c2_qs) / m
    adot0 = (e0 * qd[C1] + e1 * dc2_0) / m
    J0 = 0.5 * omega * (a0**2 + (adot0 / omega) ** 2)
    q_new = q.at[C1].add(-(s - 1.0) * a0).at[C2].set(J0)
    qd_new = qd.at[C1].add(-(s - 1.0) * adot0).at[C2].set(0.0)
    return y0.at[Q].set(q_new).at[QD].set(qd_new)


class QuasiStaticModel(AbstractLongitudinalModel):
    """C2 slaved to its quasi-static value, its fast oscillation carried by its action.

    The adiabatic action of the fast mode is integrated in the slot of C2.  It runs after
    the full model, once omega_fast / omega_slow reaches `ModelOptions.quasi_static_ratio`
    (the two-phase solve).  The methods are those of `AbstractLongitudinalModel`.

    Attributes:
        name: "quasi_static".
        resolves_fast_mode: False (its swing is an envelope: step ends suffice).
        two_phase: True.
        event_root_tol: (rtol, atol) [rad] of the event root find, loosened because the
            slaved solve in its slack measure is noisy near machine precision.
    """

    name: ClassVar[str] = "quasi_static"
    resolves_fast_mode: ClassVar[bool] = False  # its swing is an envelope: step ends suffice
    two_phase: ClassVar[bool] = True
    # the slaved solve in its slack measure is noisy at the 1e-12 level, where Newton on
    # the event time can stall (seen on Fig. 3); 1e-8 rad is ~10 us of retrieval time
    event_root_tol: ClassVar[tuple[float, float]] = (1e-8, 1e-8)

    def vector_field(self, theta, y, sys):
        return vector_field(theta, y, sys)

    def vector_field_and_thrusts(self, theta, y, sys, implicit: bool = True):
        del implicit  # the slaved solve is always differentiated implicitly
        return vector_field(theta, y, sys), state_and_thrusts(sys, theta, y)[4]

    def state_and_thrusts(self, sys, theta, y):
        return state_and_thrusts(sys, theta, y)

    def physical_state(self, sys, theta, y):
        return state_and_thrusts(sys, theta, y)[:4]

    def smooth_impulse_rates(self, theta, y, sys, delta, implicit: bool = True):
        del delta, implicit  # the phase average of |T| is smooth in the state already
        f = vector_field(theta, y, sys)
        return f, f[IMPULSE]

    def initial_state(self, sys, y0, theta=0.0):
        return reduce_initial_state(sys, y0, theta)

    def handover_measure(self, sys, theta, y):
        return frequency_ratio(sys, theta, y)
