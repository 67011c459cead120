"""The assumed-modes tether (`assumed_modes`: n transverse modes per plane, p longitudinal
modes, equations by autodiff) in a retrieval: the paper's length schedules, thrusters and
subsatellite drag acting on it (issue 17).

What the laws see.  The control laws (Eqs. 13, 15, 16), the length laws (Eqs. 17, 18)
and the sensors (Eqs. 19-20) are written for the paper's eight coordinates.  They are
fed the *paper view* of the state (`paper_view`): (alpha, gamma, A1, A2, B1, B2, C1,
C2*) with A1, A2, B1, B2 the first two transverse modes (0 where n = 1) and
C2* = sum_{l >= 2} C_l, so that C1 + C2* = sum_l C_l is the subsatellite's stretch
(psi_l(1) = 1 for every l) and Eq. 16's C1' + C2' its rate, exactly.  The higher modes
act on the dynamics only.

Forces.  A force F at the subsatellite (orbital-frame components) does the virtual work
F . dr_s with r_s = L (1 + sum C) j(alpha, gamma), so its generalized force is
Q = J_s^T F / (m_s L thetadot^2), J_s = d(r_s / L)/dq (`jax.jacfwd`).  The thrusts act
along the tether frame as in Eq. 8 (T_alpha along k, in plane and normal to the tether;
T_gamma along i, out of plane; T_c along j, the tether): at n = p = 2 Q reproduces
S_alpha = (1 + C1 + C2) T_alpha cos(gamma), S_gamma = -(1 + C1 + C2) T_gamma and the
C rows' T_c (`tests/test_assumed_modes.py`).  The subsatellite's drag is
`_environment.subsatellite_drag`, evaluated on the paper view (exact: it depends on the
subsatellite's position and velocity only).  With `ModelOptions.tether_drag` the
tether's drag is A1-A8's line force on the rigid chord (elastic velocities neglected,
`_environment.tether_line_drag`), projected by virtual work on the exact positions of
every mode (`_tether_drag_forces`; at zero elastic amplitude it is A1-A8's).

Length.  eta' comes from the scenario's schedule on the paper view; eta'' is its exact
derivative along the trajectory (a jvp, affine in q''), so the equations stay affine in
q'': (M + d g^T) q'' = -r0, with M the fixed-length mass matrix, d = dr/d eta'' and g =
d eta''/dq'' (`accelerations_and_thrusts`).

Not supported (a clear `ValueError` from `check_supported`): eccentric orbits (the
energies are those of a circular orbit), Kelvin-Voigt damping, and the quasi-static
longitudinal model.

State (`state_size(modes)` = 2 size + 5): [q (size), q' (size), eta, t [s],
I_alpha, I_gamma, I_c [N s]], primes d/dtheta, as `_state.py` but with the
assumed-modes coordinates.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import assumed_modes as am
from ._environment import subsatellite_drag, tether_frame, tether_line_drag
from ._options import ModelOptions
from ._params import Params
from ._state import length
from ._system import System, apply_limit, context, raw_thrusts
from ._validate import is_concrete


def state_size(modes: am.ModeCounts) -> int:
    """The length of the retrieval state: 2 modes.size + 5.

    Args:
        modes: the mode counts.

    Returns:
        The state size.
    """
    return 2 * modes.size + 5


def _slices(modes: am.ModeCounts):
    s = modes.size
    return slice(0, s), slice(s, 2 * s), 2 * s, 2 * s + 1, slice(2 * s + 2, 2 * s + 5)


def unpack(y, modes: am.ModeCounts):
    """(q, q', eta) of a retrieval state.

    Args:
        y: the state (state_size(modes),).
        modes: the mode counts.

    Returns:
        (q (size,), q' (size,), eta).
    """
    q, qd, eta, _, _ = _slices(modes)
    return y[q], y[qd], y[eta]


def view_matrix(modes: am.ModeCounts) -> np.ndarray:
    """The (8, size) matrix of `paper_view` (NumPy, float64).

    Args:
        modes: the mode counts.

    Returns:
        V with q8 = V q.
    """
    n = modes.n
    V = np.zeros((8, modes.size))
    V[0, 0] = V[1, 1] = 1.0
    for k in range(min(n, 2)):
        V[2 + k, 2 + k] = 1.0  # A1, A2
        V[4 + k, 2 + n + k] = 1.0  # B1, B2
    V[6, 2 + 2 * n] = 1.0  # C1
    V[7, 2 + 2 * n + 1 :] = 1.0  # C2* = sum of the higher longitudinal modes
    return V


def paper_view(q, modes: am.ModeCounts):
    """The paper's eight coordinates seen in an assumed-modes state (module docstring).

    Linear, so it maps the rates and accelerations too.

    Args:
        q: coordinates (or rates) (modes.size,).
        modes: the mode counts.

    Returns:
        (alpha, gamma, A1, A2, B1, B2, C1, sum_{l>=2} C_l) (8,).
    """
    return jnp.asarray(view_matrix(modes), dtype=q.dtype) @ q


def end_strains(q, modes: am.ModeCounts):
    """Strain eps = V_xi + (U_xi^2 + W_xi^2) / 2 at the shuttle (xi = 0) and the
    subsatellite (xi = 1), exact in the coordinates.

    At n = p = 2 this is `tether_jax.model.end_strains`.

    Args:
        q: coordinates (modes.size,).
        modes: the mode counts.

    Returns:
        (eps0, eps1) [-].
    """
    c = am.split(q, modes)
    _, dphi, _, dpsi = am.shape_functions(modes, jnp.asarray([0.0, 1.0], dtype=q.dtype))
    eps = dpsi @ c.C + 0.5 * ((dphi @ c.A) ** 2 + (dphi @ c.B) ** 2)
    return eps[0], eps[1]


def slack_measure(q, modes: am.ModeCounts, options: ModelOptions):
    """> 0 while taut, by `ModelOptions.slack_criterion` ("end_strain": both end strains;
    "c1": C1, the shuttle end's linear strain; "linear": min(C1, sum (2l - 1) C_l), the
    linear strains at both ends).

    Args:
        q: coordinates (modes.size,).
        modes: the mode counts.
        options: the scenario's `ModelOptions`.

    Returns:
        The measure (a strain).
    """
    c = am.split(q, modes)
    if options.slack_criterion == "end_strain":
        return jnp.minimum(*end_strains(q, modes))
    if options.slack_criterion == "c1":
        return c.C[0]
    odd = jnp.arange(1, modes.p + 1, dtype=q.dtype) * 2.0 - 1.0
    return jnp.minimum(c.C[0], jnp.dot(odd, c.C))


def check_supported(sys: System) -> None:
    """Refuse what the assumed-modes retrieval does not model (module docstring).

    Args:
        sys: the `System`.

    Raises:
        ValueError: an eccentric orbit, Kelvin-Voigt damping or the
            quasi-static longitudinal model.
    """
    o = sys.options
    if o.kelvin_voigt:
        raise ValueError(
            "the assumed-modes retrieval does not model Kelvin-Voigt damping "
            "(ModelOptions.kelvin_voigt must be False)"
        )
    if o.longitudinal != "full":
        raise ValueError(
            f"the assumed-modes retrieval integrates every longitudinal mode; "
            f"ModelOptions.longitudinal={o.longitudinal!r} is not supported"
        )
    e = sys.params.eccentricity
    if is_concrete(e) and np.any(np.asarray(e) != 0.0):
        raise ValueError(
            f"the assumed-modes energies are those of a circular orbit; eccentricity must "
            f"be 0, got {np.asarray(e)!r}"
        )


def _subsatellite_jacobian(q, modes: am.ModeCounts):
    """d(r_s / L)/dq (3, size), r_s / L = (1 + sum C) j(alpha, gamma)."""

    def r_s(x):
        return (1.0 + jnp.sum(am.split(x, modes).C)) * am.frame(x[0], x[1])[1]

    return jax.jacfwd(r_s)(q)


def _tether_drag_forces(theta, q, q8, qd8, ctx, sys: System, modes: am.ModeCounts):
    """The generalized forces of the tether's drag (`ModelOptions.tether_drag`): A1-A8's
    line force f(xi) on the rigid chord (`_environment.tether_line_drag`), by virtual
    work on the exact positions, Q = L int J(xi)^T f dxi / (m_s L thetadot^2) with
    J = d(r(xi) / L)/dq.  At zero elastic amplitude this is A1-A8's P (its transverse
    rows scaled by nu, the assumed-modes rows' units)."""
    xi, w, f = tether_line_drag(sys.params, ctx.orbit, theta, q8, qd8, ctx.eta_p, ctx.L)
    J = jax.vmap(lambda x: jax.jacfwd(lambda qq: am._point(qq, x, modes))(q))(xi)
    return ctx.L * jnp.einsum("n,nks,nk->s", w, J, f) / ctx.scale


def _parts(theta, q, qd, eta, sys: System, modes: am.ModeCounts):
    """(T, the `Context`, the residual r(q'', eta''), eta''(q'')) at this state."""
    p = sys.params
    V = jnp.asarray(view_matrix(modes), dtype=q.dtype)
    q8, qd8 = V @ q, V @ qd
    ctx = context(sys, theta, q8, qd8, eta)
    T = apply_limit(sys, ctx, raw_thrusts(sys, theta, q8, qd8, ctx))
    i, j, k = tether_frame(q[0], q[1])
    F = T[0] * k + T[1] * i + T[2] * j  # Eq. 8's directions
    F = F + subsatellite_drag(p, ctx.orbit, theta, q8, qd8, ctx.eta_p, ctx.L)
    Q = _subsatellite_jacobian(q, modes).T @ (F / ctx.scale)
    if sys.options.tether_drag:
        Q = Q + _tether_drag_forces(theta, q, q8, qd8, ctx, sys, modes)
    nu, omega_c2 = ctx.nd.nu, ctx.nd.omega_c2

    def eta_pp(qdd):
        # eta'' = d/dtheta eta'(theta, q8, q8', eta), exact and affine in q''
        f = lambda th, a, b, e: sys.schedule.eta_prime(p, th, a, b, e)  # noqa: E731
        tangents = (jnp.ones_like(theta), qd8, V @ qdd, ctx.eta_p)
        return jax.jvp(f, (theta, q8, qd8, eta), tangents)[1]

    def r(qdd, epp):
        return am.reel_in_residual(qdd, q, qd, ctx.eta_p, epp, nu, omega_c2, modes) - Q

    return T, ctx, r, eta_pp


def retrieval_residual(theta, q, qd, eta, sys: System, modes: am.ModeCounts):
    """The equations of motion in a retrieval as a function of q'' (eta'' taken along
    the trajectory): `assumed_modes.reel_in_residual` minus the generalized forces of
    the thrusts and the subsatellite's drag.

    Args:
        theta: true anomaly [rad].
        q: coordinates (modes.size,).
        qd: their rates q'.
        eta: ln(L / L_initial).
        sys: the `System`.
        modes: the mode counts (static).

    Returns:
        A function q'' -> residual (size,) (units of m_s L^2 thetadot^2).
    """
    _, _, r, eta_pp = _parts(theta, q, qd, eta, sys, modes)
    return lambda qdd: r(qdd, eta_pp(qdd))


def accelerations_and_thrusts(theta, q, qd, eta, sys: System, modes: am.ModeCounts):
    """q'' of the assumed-modes tether in a retrieval, with eta' and the applied thrusts.

    `retrieval_residual` is affine in q'' (and in eta'', itself affine in q''):
    (M + d g^T) q'' = -r0 with M the fixed-length mass matrix, d = dr/d eta'' and
    g = d eta''/dq''.

    Args:
        theta: true anomaly [rad].
        q: coordinates (modes.size,).
        qd: their rates q'.
        eta: ln(L / L_initial).
        sys: the `System` (params, control, schedule, options).
        modes: the mode counts (static).

    Returns:
        (q'' (size,), eta', T (3,) [N] after saturation and the switch-on).
    """
    qdd, ctx, T = _accelerations(theta, q, qd, eta, sys, modes)
    return qdd, ctx.eta_p, T


def _accelerations(theta, q, qd, eta, sys: System, modes: am.ModeCounts):
    """(q'', the `Context`, T): `accelerations_and_thrusts` with the context kept."""
    T, ctx, r, eta_pp = _parts(theta, q, qd, eta, sys, modes)
    zero = jnp.zeros_like(q)
    e0 = eta_pp(zero)
    r0 = r(zero, e0)
    d = jax.jvp(lambda e: r(zero, e), (e0,), (jnp.ones_like(e0),))[1]  # dr / d eta''
    g = jax.grad(eta_pp)(zero)  # d eta'' / dq''
    M = am.mass_matrix(q, ctx.nd.nu, modes) + jnp.outer(d, g)
    return jnp.linalg.solve(M, -r0), ctx, T


def vector_field_and_thrusts(theta, y, sys: System, modes: am.ModeCounts):
    """dy/dtheta of the retrieval state (module docstring) and the applied thrusts.

    Args:
        theta: true anomaly [rad].
        y: the state (state_size(modes),).
        sys: the `System`.
        modes: the mode counts (static).

    Returns:
        (dy/dtheta, T (3,) [N]).
    """
    q, qd, eta = unpack(y, modes)
    qdd, ctx, T = _accelerations(theta, q, qd, eta, sys, modes)
    dt = 1.0 / ctx.orbit.thetadot  # the orbit of this evaluation's context
    f = jnp.concatenate([qd, qdd, jnp.stack([ctx.eta_p, dt]), jnp.abs(T) * dt])
    return f, T


def initial_state(q0_paper, qd0_paper, modes: am.ModeCounts, dtype=jnp.float64):
    """The retrieval state from a scenario's eight initial coordinates.

    alpha, gamma, the first two transverse modes per plane and C1, C2 take the paper's
    values (the higher modes start at 0, and C2's value goes to C_2); eta = t =
    impulses = 0.  With n = 1 the second transverse modes are dropped; with p = 1, C2.

    Args:
        q0_paper: (8,) initial (alpha, gamma, A1, A2, B1, B2, C1, C2).
        qd0_paper: (8,) their theta-derivatives.
        modes: the mode counts.
        dtype: the state's dtype.

    Returns:
        y0 (state_size(modes),).
    """
    n, p = modes.n, modes.p
    E = np.zeros((modes.size, 8))
    E[0, 0] = E[1, 1] = 1.0
    for k in range(min(n, 2)):
        E[2 + k, 2 + k] = 1.0
        E[2 + n + k, 4 + k] = 1.0
    E[2 + 2 * n, 6] = 1.0
    if p >= 2:
        E[2 + 2 * n + 1, 7] = 1.0
    E = jnp.asarray(E, dtype=dtype)
    q0 = E @ jnp.asarray(q0_paper, dtype=dtype)
    qd0 = E @ jnp.asarray(qd0_paper, dtype=dtype)
    return jnp.concatenate([q0, qd0, jnp.zeros((5,), dtype=dtype)])


def tensions(p: Params, q, modes: am.ModeCounts):
    """End tensions EA eps [N] at the shuttle and the subsatellite.

    Args:
        p: the `Params`.
        q: coordinates (modes.size,).
        modes: the mode counts.

    Returns:
        (T_shuttle, T_subsatellite) [N].
    """
    e0, e1 = end_strains(q, modes)
    return p.EA * e0, p.EA * e1


def current_length(p: Params, y, modes: am.ModeCounts):
    """L [m] of a retrieval state.

    Args:
        p: the `Params`.
        y: the state.
        modes: the mode counts.

    Returns:
        L = L_initial exp(eta).
    """
    return length(p, unpack(y, modes)[2])


__all__ = [
    "accelerations_and_thrusts",
    "check_supported",
    "current_length",
    "end_strains",
    "initial_state",
    "paper_view",
    "retrieval_residual",
    "slack_measure",
    "state_size",
    "tensions",
    "unpack",
    "vector_field_and_thrusts",
    "view_matrix",
]
