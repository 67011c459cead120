"""Independent reference: equations of motion of the Galerkin tether from its Lagrangian.

Nothing here is taken from `tether_jax`: the kinematics are built from the frame
definitions of the notes (section 0) and the equations of motion follow from
Euler-Lagrange by automatic differentiation.

Scope: fixed unstretched length (eta' = eta'' = 0), circular shuttle orbit
(e = 0, F = 0, G = 1), no drag, no thrust.

Units: m_s = 1, L = 1, thetadot = 1, so that

    rho_t = rho_t L / m_s = nu,   EA = EA / (m_s L thetadot^2) = omega_c^2,
    EA / (rho_t L^2 thetadot^2) = Omega^2 = omega_c^2 / nu,

and time derivatives are derivatives with respect to the true anomaly theta.

Generalized coordinates q = (alpha, gamma, A1, A2, B1, B2, C1, C2).

Frames (components in the orbital frame (x0, y0, z0): x0 = orbit normal,
y0 = radial outward, z0 = x0 x y0 = flight direction; it rotates at rate 1 about x0):

    e = c(alpha) y0 + s(alpha) z0
    j = c(gamma) e - s(gamma) x0
    i = c(gamma) x0 + s(gamma) e
    k = -s(alpha) y0 + c(alpha) z0

Tether point at xi in [0, 1]:  r = U i + (xi + V) j + W k with
U = sum A_n sqrt2 sin(n pi xi), W = sum B_n sqrt2 sin(n pi xi), V = sum C_n xi^(2n-1).
Subsatellite (point mass 1):   r_s = (1 + C1 + C2) j.

Energies (the origin is the shuttle, in free fall on the circular orbit, so gravity
enters through the linear tidal potential):

    T = 1/2 nu int |r_dot + w x r|^2 dxi + 1/2 |r_s_dot + w x r_s|^2,   w = x0
    V_grav = nu int g(r) dxi + g(r_s),   g(r) = -1/2 (3 (r . y0)^2 - |r|^2)
    V_el = 1/2 omega_c^2 int eps^2 dxi,  eps = V_xi + 1/2 (U_xi^2 + W_xi^2)

The xi-integrals use Gauss-Legendre quadrature.  The integrands are products of
polynomials of degree <= 7 with sin/cos(n pi xi), n <= 4 after squaring; these are
entire functions, and 48 nodes (exact for polynomials of degree 95) integrate them
to float64 round-off.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

N_QUAD = 48
_x, _w = np.polynomial.legendre.leggauss(N_QUAD)
XI = jnp.asarray(0.5 * (_x + 1.0))  # nodes on [0, 1]
WQ = jnp.asarray(0.5 * _w)  # weights on [0, 1]

SQRT2 = math.sqrt(2.0)
PI = math.pi
OMEGA = jnp.array([1.0, 0.0, 0.0])  # angular velocity of the orbital frame, = x0

# (N, 2) basis values on the nodes
PHI = jnp.stack([SQRT2 * jnp.sin(n * PI * XI) for n in (1, 2)], axis=1)
DPHI = jnp.stack([SQRT2 * n * PI * jnp.cos(n * PI * XI) for n in (1, 2)], axis=1)
PSI = jnp.stack([XI ** (2 * n - 1) for n in (1, 2)], axis=1)
DPSI = jnp.stack([(2 * n - 1) * XI ** (2 * n - 2) for n in (1, 2)], axis=1)


def frame(alpha, gamma):
    """Unit vectors (i, j, k) of the tether frame, in orbital-frame components."""
    sa, ca = jnp.sin(alpha), jnp.cos(alpha)
    sg, cg = jnp.sin(gamma), jnp.cos(gamma)
    x0 = jnp.array([1.0, 0.0, 0.0])
    e = jnp.array([0.0, ca, sa])
    i = cg * x0 + sg * e
    j = cg * e - sg * x0
    k = jnp.array([0.0, -sa, ca])
    return i, j, k


def positions(q):
    """(tether points on the quadrature nodes (N, 3), subsatellite (3,))."""
    i, j, k = frame(q[0], q[1])
    U = PHI @ q[2:4]
    W = PHI @ q[4:6]
    V = PSI @ q[6:8]
    # explicit broadcasting (the test suite runs with jax_numpy_rank_promotion='raise')
    r = U[:, None] * i[None, :] + (XI + V)[:, None] * j[None, :] + W[:, None] * k[None, :]
    r_s = (1.0 + q[6] + q[7]) * j
    return r, r_s


def strain(q):
    """Lagrangian strain eps(xi) = V_xi + (U_xi^2 + W_xi^2)/2 on the nodes."""
    Ux = DPHI @ q[2:4]
    Wx = DPHI @ q[4:6]
    Vx = DPSI @ q[6:8]
    return Vx + 0.5 * (Ux**2 + Wx**2)


def _tidal(r):
    """Linear tidal potential per unit mass, -1/2 (3 (r.y0)^2 - |r|^2) (G = 1)."""
    ry = r[..., 1]  # r . y0
    return -0.5 * (3.0 * ry**2 - jnp.sum(r * r, axis=-1))


def kinetic_energy(q, qd, nu):
    """T = 1/2 int |v|^2 dm with v = r_dot (relative to the orbital frame) + w x r."""
    (r, r_s), (rd, rd_s) = jax.jvp(positions, (q,), (qd,))
    v = rd + jnp.cross(OMEGA[None, :], r)
    v_s = rd_s + jnp.cross(OMEGA, r_s)
    return 0.5 * nu * jnp.sum(WQ * jnp.sum(v * v, axis=1)) + 0.5 * jnp.dot(v_s, v_s)


def gravity_potential(q, nu):
    r, r_s = positions(q)
    return nu * jnp.sum(WQ * _tidal(r)) + _tidal(r_s)


def strain_energy(q, omega_c2):
    eps = strain(q)
    return 0.5 * omega_c2 * jnp.sum(WQ * eps**2)


def lagrangian(q, qd, nu, omega_c2):
    return kinetic_energy(q, qd, nu) - gravity_potential(q, nu) - strain_energy(q, omega_c2)


@jax.jit
def mass_matrix(q, nu):
    """d^2 T / d qd^2 (independent of qd, since T is quadratic in qd)."""
    return jax.hessian(kinetic_energy, argnums=1)(q, jnp.zeros_like(q), nu)


@jax.jit
def euler_lagrange(qdd, q, qd, nu, omega_c2):
    """d/dt(dL/dqd) - dL/dq, in physical (unscaled) rows; zero on the motion."""
    dL_dqd = jax.grad(lagrangian, argnums=1)
    dL_dq = jax.grad(lagrangian, argnums=0)
    # d/dt (dL/dqd) = (d/dq dL/dqd) qd + (d/dqd dL/dqd) qdd
    _, dp_q = jax.jvp(lambda x: dL_dqd(x, qd, nu, omega_c2), (q,), (qd,))
    _, dp_qd = jax.jvp(lambda y: dL_dqd(q, y, nu, omega_c2), (qd,), (qdd,))
    return dp_q + dp_qd - dL_dq(q, qd, nu, omega_c2)


def lagrangian_accelerations(q, qd, nu, omega_c2):
    """q'' (8,) from Euler-Lagrange: M(q) q'' = -bias(q, q'), M = d^2 L / d qd^2.

    Built from the two jitted kernels `mass_matrix` and `euler_lagrange` (each compiled
    once and shared with the other checks) and one 8 x 8 solve.
    """
    M = mass_matrix(q, nu)
    bias = euler_lagrange(jnp.zeros_like(q), q, qd, nu, omega_c2)  # EL residual at qdd = 0
    return jnp.linalg.solve(M, -bias)


def paper_row_scaling(nu):
    """Matrix S mapping physical Euler-Lagrange rows to the paper's rows A1-A8.

    A1, A2, A7 (alpha, gamma, C1): divided by m_s L^2 thetadot^2 = 1;
    A3-A6 (A1, A2, B1, B2): divided by rho_t L^3 thetadot^2 = nu;
    A8 = (C1-row - C2-row) / nu.
    """
    inv = 1.0 / nu
    one = jnp.ones_like(inv)
    diag = jnp.stack([one, one, inv, inv, inv, inv, one, 0.0 * one])
    S = jnp.diag(diag)
    return S.at[7, 6].set(inv).at[7, 7].set(-inv)


def scaled_euler_lagrange(qdd, q, qd, nu, omega_c2):
    """Euler-Lagrange residual in the paper's row scaling (comparable to A1-A8 LHS)."""
    return paper_row_scaling(nu) @ euler_lagrange(qdd, q, qd, nu, omega_c2)


def scaled_mass_matrix(q, nu):
    return paper_row_scaling(nu) @ mass_matrix(q, nu)


@jax.jit
def scaled_stiffness_force(q, nu, omega_c2):
    """dV_el/dq in the paper's row scaling (the purely elastic terms of A1-A8)."""
    return paper_row_scaling(nu) @ jax.grad(strain_energy)(q, omega_c2)


def equilibrium(nu, omega_c2):
    """Fixed-length equilibrium: alpha = pi (below the shuttle), gamma = A = B = 0 and

        C1 = (3 / omega_c^2)(1 + nu/2),   C2 = -1 / (2 Omega^2) = -nu / (2 omega_c^2),

    i.e. the static strain eps(xi) = C1 + 3 C2 xi^2 = (3 + 3 nu (1 - xi^2)/2)/omega_c^2
    (tension 3 m_s w^2 L + 3/2 rho_t w^2 (L^2 - y^2)), which the (xi, xi^3) basis contains.
    This is the equilibrium of A1-A8, which evaluate the tidal/centrifugal load at the
    unstretched position.  The full Lagrangian here also loads the stretch (3 w^2 v per
    unit mass), so its own equilibrium has C larger by a relative ~ (3 + nu)/omega_c^2.
    """
    Omega2 = omega_c2 / nu
    c2 = -1.0 / (2.0 * Omega2)
    c1 = 3.0 / omega_c2 * (1.0 + nu / 2.0)
    return jnp.array([math.pi, 0.0, 0.0, 0.0, 0.0, 0.0, c1, c2])
