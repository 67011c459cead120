"""Assumed-modes tether with any number of modes, equations of motion by autodiff.

The paper's model (Eqs. A1-A8, `tether_jax.model.residual`) keeps two transverse modes
per plane and two longitudinal modes, and truncates the rigid-elastic coupling at first
order in the elastic coordinates.  This module builds the same Galerkin (assumed-modes)
tether with ``n`` transverse modes per plane and ``p`` longitudinal modes from its
energies, exactly in the coordinates: the kinetic energy T(q, q') and the potential
V(q) are written from the kinematics, and the equations of motion are Euler-Lagrange,

    M(q) q'' = dL/dq - (d/dq dL/dq') q',   M = d^2 T / dq'^2,   L = T - V,

evaluated by `jax.grad` / `jax.jvp` / `jax.hessian`.  It is an alternative model for
analysis and checks; the package's default stays A1-A8.

Scope: circular shuttle orbit (F = 0, G = 1), no drag, no thrust, no material
damping.  Fixed length: Euler-Lagrange from T and V (`accelerations`).  Variable
length (reel-in, prescribed eta' and eta''): `reel_in_residual` /
`reel_in_accelerations`, the Galerkin projection of Newton's law with the material
acceleration, since Lagrange's equations do not hold for the open system (material
leaves through the shuttle end).  How the reel is modelled:

    The paper (section "Description of the System and Its Dynamics", Eqs. 1-2) expands
    the displacements in functions of y / L(t) on the current length, phi_i(y, t),
    psi_i(y, t), and refers to its Ref. 6 (extended Hamilton's principle) for the
    derivation; it does not say how the material moves.  As in the project's notes
    (seed-notes.md sec. 0, "Reel at the shuttle"), the tether is reeled in at the
    shuttle end: every material point moves along the tether with dy/dt = dL/dt, so
    xi' = eta' (1 - xi), and the subsatellite (xi = 1) is a fixed material point.  The
    eta', eta'' terms of A1-A8 follow from the material derivative of
    r = L [U i + (xi + V) j + W k]: L' = eta' L and L'' = (eta'' + eta'^2) L
    (dividing by the current m_s L^2 thetadot^2, so nu and omega_c^2 are the current
    values), and xi'' = (eta'' - eta'^2)(1 - xi).  At n = p = 2 this reproduces every
    reel-in coefficient of A1-A8 (3 eta', 8/3 eta', the eta'^2 and eta'' coefficients
    of A3-A6, 6 eta' - F, (2 + nu) eta' C1', A8's 1/4, ...) at first order in the
    elastic coordinates, up to terms the paper drops (tests/test_assumed_modes.py,
    `test_reel_in_terms_of_a1_a8`, lists them).

Units (the same as tests/reference_lagrangian.py): m_s = 1, L = 1, thetadot = 1, so
time derivatives (primes) are d/dtheta, frequencies are per radian of theta (units of
the orbital rate), and

    rho_t -> nu = rho_t L / m_s,    EA -> omega_c^2 = EA / (m_s L thetadot^2),

the paper's groups (`tether_jax.model.nd_groups`); `groups` gets them from SI `Params`.

Generalized coordinates (layout `ModeCounts.size` = 2 + 2 n + p):

    q = (alpha, gamma, A_1..A_n, B_1..B_n, C_1..C_p)

Frames (components in the orbital frame (x0, y0, z0): x0 = orbit normal, y0 = radial
outward, z0 = x0 x y0 = flight direction; the frame rotates at rate 1 about x0; paper
Eqs. 1-2, docs/model.md "Frames and kinematics"):

    e = c(alpha) y0 + s(alpha) z0,   j = c(gamma) e - s(gamma) x0,
    i = c(gamma) x0 + s(gamma) e,    k = -s(alpha) y0 + c(alpha) z0.

Tether point at xi in [0, 1] (0: shuttle, 1: subsatellite):

    r(xi) = U i + (xi + V) j + W k,
    U = sum_m A_m sqrt2 sin(m pi xi),  W = sum_m B_m sqrt2 sin(m pi xi)  (m = 1..n),
    V = sum_l C_l xi^(2l-1)  (l = 1..p),

and the subsatellite (point mass 1) at r_s = r(1) = (1 + sum_l C_l) j.

Energies (the origin is the shuttle, in free fall on the circular orbit, so gravity
enters through the linear tidal potential; w = x0 is the frame's angular velocity):

    T = 1/2 nu int |r' + w x r|^2 dxi + 1/2 |r_s' + w x r_s|^2,
    V = nu int g(r) dxi + g(r_s) + 1/2 omega_c^2 int eps^2 dxi,
    g(r) = -1/2 (3 (r . y0)^2 - |r|^2),   eps = V_xi + 1/2 (U_xi^2 + W_xi^2)

(the paper's strain measure, exact in the coordinates; nothing is dropped).

Quadrature rule (`ModeCounts.quadrature_nodes`): Gauss-Legendre on [0, 1] with

    N = 2 p + ceil(1.5 n pi) + 12

nodes.  The integrands are polynomials in xi of degree <= d = 4 p - 2 (from V^2 in T
and g) times trigonometric polynomials of frequency <= w = 4 n pi (from
(U_xi^2 + W_xi^2)^2 in eps^2).  An N-node rule is exact for degree 2 N - 1.  Mapped to
[-1, 1], exp(i w xi) has frequency a = w / 2 = 2 n pi and Chebyshev coefficients
2 J_k(a), which stay below 1e-17 for k > a + 20 + 2.5 n (checked for n <= 10), i.e.
for k > 3 n pi + 25.  So 2 N - 1 >= d + 3 n pi + 25 integrates every integrand to
float64 round-off; the rule above has one node more than the smallest such N.
tests/test_assumed_modes.py checks it against a rule with twice the nodes.

Reference: at n = p = 2 these are the energies of tests/reference_lagrangian.py, and
the first-order part of the equations is A1-A8 plus the omissions documented in
tests/test_lagrangian.py (docs/model.md, "Assumed-modes model with any number of
modes").
"""

from __future__ import annotations

import dataclasses
import functools
import math
import operator
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._params import Params, nd_groups

_SQRT2 = math.sqrt(2.0)


@dataclasses.dataclass(frozen=True)
class ModeCounts:
    """How many assumed modes the tether keeps (hashable: a static argument for jit).

    Attributes:
        n: transverse modes per plane (A_1..A_n out of plane, B_1..B_n in plane), >= 1.
        p: longitudinal modes (C_1..C_p, shapes xi^(2l-1)), >= 1.

    Raises:
        ValueError: n or p is not an integer >= 1 (bool is rejected).
    """

    n: int = 2
    p: int = 2

    def __post_init__(self):
        for name in ("n", "p"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ValueError(f"ModeCounts.{name} must be an integer >= 1, got {v!r}")
            if operator.index(v) < 1:
                raise ValueError(f"ModeCounts.{name} must be an integer >= 1, got {v!r}")
            object.__setattr__(self, name, int(v))

    @classmethod
    def parse(cls, text) -> ModeCounts:
        """Mode counts from their text form "NxP" (e.g. "3x3"), or from (n, p).

        Args:
            text: "NxP" (case-insensitive, spaces allowed), a pair (n, p), or a
                `ModeCounts` (returned as is).

        Returns:
            The `ModeCounts`.

        Raises:
            ValueError: not of that form, or a count < 1.
        """
        if isinstance(text, cls):
            return text
        if isinstance(text, str):
            parts = text.lower().replace(" ", "").split("x")
            try:
                n, p = (int(v) for v in parts)
            except ValueError:
                raise ValueError(f"mode counts must read NxP, like 3x3, got {text!r}") from None
            return cls(n, p)
        if isinstance(text, tuple | list) and len(text) == 2:
            return cls(*text)
        raise ValueError(f"mode counts must read NxP, like 3x3, got {text!r}")

    @property
    def label(self) -> str:
        """The text form "NxP" (`parse` reads it back)."""
        return f"{self.n}x{self.p}"

    @property
    def size(self) -> int:
        """Number of generalized coordinates, 2 + 2 n + p."""
        return 2 + 2 * self.n + self.p

    @property
    def quadrature_nodes(self) -> int:
        """Gauss-Legendre nodes of the xi-integrals, 2 p + ceil(1.5 n pi) + 12 (see above)."""
        return 2 * self.p + math.ceil(1.5 * self.n * math.pi) + 12


class Coordinates(NamedTuple):
    """The generalized coordinates split by kind (or their rates)."""

    alpha: jax.Array  # pitch [rad]
    gamma: jax.Array  # roll [rad]
    A: jax.Array  # (n,) out-of-plane amplitudes (per unit L)
    B: jax.Array  # (n,) in-plane amplitudes
    C: jax.Array  # (p,) longitudinal amplitudes


def coordinate_names(modes: ModeCounts) -> tuple[str, ...]:
    """Names of the coordinates in the layout of q.

    Args:
        modes: the mode counts.

    Returns:
        ("alpha", "gamma", "A1", ..., "An", "B1", ..., "Bn", "C1", ..., "Cp").
    """
    a = tuple(f"A{m}" for m in range(1, modes.n + 1))
    b = tuple(f"B{m}" for m in range(1, modes.n + 1))
    c = tuple(f"C{m}" for m in range(1, modes.p + 1))
    return ("alpha", "gamma", *a, *b, *c)


def split(q, modes: ModeCounts) -> Coordinates:
    """Split q (size 2 + 2 n + p) into `Coordinates`.

    Args:
        q: coordinates (or rates) in the module's layout.
        modes: the mode counts.

    Returns:
        The `Coordinates`.

    Raises:
        ValueError: q does not have modes.size entries.
    """
    if q.shape != (modes.size,):
        raise ValueError(f"q must have shape ({modes.size},) for {modes}, got {q.shape}")
    n, p = modes.n, modes.p
    return Coordinates(q[0], q[1], q[2 : 2 + n], q[2 + n : 2 + 2 * n], q[2 + 2 * n : 2 + 2 * n + p])


def quadrature(modes: ModeCounts, nodes: int | None = None):
    """Gauss-Legendre nodes and weights on [0, 1].

    Args:
        modes: the mode counts (they set the default number of nodes).
        nodes: override of `modes.quadrature_nodes` (for convergence checks).

    Returns:
        (xi, w), NumPy arrays of shape (N,).
    """
    N = modes.quadrature_nodes if nodes is None else int(nodes)
    x, w = np.polynomial.legendre.leggauss(N)
    return 0.5 * (x + 1.0), 0.5 * w


def shape_functions(modes: ModeCounts, xi):
    """Mode shapes and their xi-derivatives at the points xi.

    Args:
        modes: the mode counts.
        xi: points in [0, 1], shape (N,).

    Returns:
        (phi, dphi, psi, dpsi): phi_m = sqrt2 sin(m pi xi) (N, n), its derivative,
        psi_l = xi^(2l-1) (N, p) and its derivative.
    """
    xi = jnp.asarray(xi)
    m = jnp.arange(1, modes.n + 1, dtype=xi.dtype)
    arg = math.pi * xi[:, None] * m[None, :]
    phi = _SQRT2 * jnp.sin(arg)
    dphi = _SQRT2 * math.pi * m[None, :] * jnp.cos(arg)
    e = jnp.arange(1, modes.p + 1, dtype=xi.dtype) * 2.0 - 1.0  # exponents 2l - 1
    psi = xi[:, None] ** e[None, :]
    dpsi = e[None, :] * xi[:, None] ** (e[None, :] - 1.0)
    return phi, dphi, psi, dpsi


def frame(alpha, gamma):
    """Unit vectors (i, j, k) of the tether frame in orbital-frame components (Eq. 1).

    Args:
        alpha: pitch [rad].
        gamma: roll [rad].

    Returns:
        (i, j, k), each of shape (3,).
    """
    sa, ca = jnp.sin(alpha), jnp.cos(alpha)
    sg, cg = jnp.sin(gamma), jnp.cos(gamma)
    zero = jnp.zeros_like(sa)
    x0 = jnp.stack([jnp.ones_like(sa), zero, zero])
    e = jnp.stack([zero, ca, sa])
    i = cg * x0 + sg * e
    j = cg * e - sg * x0
    k = jnp.stack([zero, -sa, ca])
    return i, j, k


def positions(q, modes: ModeCounts, nodes: int | None = None):
    """Tether points on the quadrature nodes and the subsatellite position.

    Args:
        q: coordinates (modes.size,).
        modes: the mode counts.
        nodes: quadrature override (see `quadrature`).

    Returns:
        (r (N, 3), r_s (3,)), per unit L, orbital-frame components.
    """
    rho, rho_s = body_positions(q, modes, nodes)
    axes = jnp.stack(frame(q[0], q[1]))  # rows i, j, k in orbital-frame components
    return rho @ axes, rho_s @ axes


def strain(q, modes: ModeCounts, nodes: int | None = None):
    """Strain eps = V_xi + (U_xi^2 + W_xi^2) / 2 on the quadrature nodes.

    Args:
        q: coordinates (modes.size,).
        modes: the mode counts.
        nodes: quadrature override.

    Returns:
        eps (N,) [-].
    """
    c = split(q, modes)
    xi, _ = quadrature(modes, nodes)
    _, dphi, _, dpsi = shape_functions(modes, xi)
    Ux, Wx, Vx = dphi @ c.A, dphi @ c.B, dpsi @ c.C
    return Vx + 0.5 * (Ux**2 + Wx**2)


def _displacements(q, modes: ModeCounts, nodes: int | None):
    """Elastic displacements (U, V, W) on the nodes and (0, sum C, 0) at the subsatellite.

    Linear in the elastic coordinates (q[2:]), so applied to q' it gives their rates.
    """
    c = split(q, modes)
    xi, _ = quadrature(modes, nodes)
    phi, _, psi, _ = shape_functions(modes, xi)
    d = jnp.stack([phi @ c.A, psi @ c.C, phi @ c.B], axis=1)
    zero = jnp.zeros_like(c.alpha)
    return d, jnp.stack([zero, jnp.sum(c.C), zero])


def body_positions(q, modes: ModeCounts, nodes: int | None = None):
    """Tether points and subsatellite in tether-frame components (i, j, k).

    Args:
        q: coordinates (modes.size,).
        modes: the mode counts.
        nodes: quadrature override.

    Returns:
        (rho (N, 3) = (U, xi + V, W) on the nodes, rho_s (3,) = (0, 1 + sum C, 0)).
    """
    xi = jnp.asarray(quadrature(modes, nodes)[0])
    d, d_s = _displacements(q, modes, nodes)
    base = jnp.stack([jnp.zeros_like(xi), xi, jnp.zeros_like(xi)], axis=1)
    return base + d, d_s + jnp.asarray([0.0, 1.0, 0.0])


def body_angular_velocity(q, qd):
    """Inertial angular velocity of the tether frame in its own components (i, j, k).

    The frame turns at (1 + alpha') about x0 and gamma' about k (Eq. 1), and
    x0 = c(gamma) i - s(gamma) j.

    Args:
        q: coordinates (at least alpha, gamma first).
        qd: rates.

    Returns:
        ((1 + alpha') c(gamma), -(1 + alpha') s(gamma), gamma').
    """
    ap = 1.0 + qd[0]
    return jnp.stack([ap * jnp.cos(q[1]), -ap * jnp.sin(q[1]), qd[1]])


def kinetic_energy(q, qd, nu, modes: ModeCounts, nodes: int | None = None):
    """T = 1/2 int |v|^2 dm, v = inertial velocity, in tether-frame components.

    v = rho' + Omega x rho with rho the body-frame position (`body_positions`), rho'
    its rate at fixed frame, and Omega = `body_angular_velocity`; this equals
    r' + w x r with r the orbital-frame position (`positions`) and w = x0.

    Args:
        q: coordinates (modes.size,).
        qd: their rates q' (modes.size,).
        nu: mass ratio rho_t L / m_s.
        modes: the mode counts.
        nodes: quadrature override.

    Returns:
        T in units of m_s L^2 thetadot^2.
    """
    _, wq = quadrature(modes, nodes)
    rho, rho_s = body_positions(q, modes, nodes)
    rho_d, rho_sd = _displacements(qd, modes, nodes)  # rates at fixed frame
    om = body_angular_velocity(q, qd)
    v = rho_d + jnp.cross(om[None, :], rho)
    v_s = rho_sd + jnp.cross(om, rho_s)
    return 0.5 * nu * jnp.sum(jnp.asarray(wq) * jnp.sum(v * v, axis=1)) + 0.5 * jnp.dot(v_s, v_s)


def gravity_potential(q, nu, modes: ModeCounts, nodes: int | None = None):
    """Tidal (gravity-gradient) potential nu int g(r) dxi + g(r_s).

    g = -1/2 (3 (rho . y0)^2 - |rho|^2) with the radial unit vector in tether-frame
    components y0 = (c(alpha) s(gamma), c(alpha) c(gamma), -s(alpha)).

    Args:
        q: coordinates (modes.size,).
        nu: mass ratio.
        modes: the mode counts.
        nodes: quadrature override.

    Returns:
        V_grav in units of m_s L^2 thetadot^2.
    """
    _, wq = quadrature(modes, nodes)
    rho, rho_s = body_positions(q, modes, nodes)
    ca = jnp.cos(q[0])
    y0 = jnp.stack([ca * jnp.sin(q[1]), ca * jnp.cos(q[1]), -jnp.sin(q[0])])

    def g(r):
        return -0.5 * (3.0 * (r @ y0) ** 2 - jnp.sum(r * r, axis=-1))

    return nu * jnp.sum(jnp.asarray(wq) * g(rho)) + g(rho_s)


def strain_energy(q, omega_c2, modes: ModeCounts, nodes: int | None = None):
    """Elastic energy 1/2 omega_c^2 int eps^2 dxi.

    Args:
        q: coordinates (modes.size,).
        omega_c2: omega_c^2 = EA / (m_s L thetadot^2).
        modes: the mode counts.
        nodes: quadrature override.

    Returns:
        V_el in units of m_s L^2 thetadot^2.
    """
    _, wq = quadrature(modes, nodes)
    eps = strain(q, modes, nodes)
    return 0.5 * omega_c2 * jnp.sum(jnp.asarray(wq) * eps**2)


def potential_energy(q, nu, omega_c2, modes: ModeCounts, nodes: int | None = None):
    """V = V_grav + V_el (see `gravity_potential`, `strain_energy`).

    Args:
        q: coordinates (modes.size,).
        nu: mass ratio.
        omega_c2: omega_c^2.
        modes: the mode counts.
        nodes: quadrature override.

    Returns:
        V in units of m_s L^2 thetadot^2.
    """
    return gravity_potential(q, nu, modes, nodes) + strain_energy(q, omega_c2, modes, nodes)


def lagrangian(q, qd, nu, omega_c2, modes: ModeCounts, nodes: int | None = None):
    """L = T - V (see `kinetic_energy`, `potential_energy`).

    Args:
        q: coordinates (modes.size,).
        qd: rates (modes.size,).
        nu: mass ratio.
        omega_c2: omega_c^2.
        modes: the mode counts.
        nodes: quadrature override.

    Returns:
        L in units of m_s L^2 thetadot^2.
    """
    return kinetic_energy(q, qd, nu, modes, nodes) - potential_energy(q, nu, omega_c2, modes, nodes)


def mass_matrix(q, nu, modes: ModeCounts):
    """M(q) = d^2 T / dq'^2 (T is quadratic in q', so M does not depend on q').

    Args:
        q: coordinates (modes.size,).
        nu: mass ratio.
        modes: the mode counts.

    Returns:
        (size, size) symmetric positive-definite matrix.
    """
    return jax.hessian(kinetic_energy, argnums=1)(q, jnp.zeros_like(q), nu, modes)


def euler_lagrange_residual(qdd, q, qd, nu, omega_c2, modes: ModeCounts):
    """d/dtheta (dL/dq') - dL/dq: zero on the motion (unscaled rows).

    Args:
        qdd: accelerations q'' (modes.size,).
        q: coordinates.
        qd: rates.
        nu: mass ratio.
        omega_c2: omega_c^2.
        modes: the mode counts.

    Returns:
        (size,) residual in units of m_s L^2 thetadot^2.
    """

    def dL_dqd(x, y):
        return jax.grad(lagrangian, argnums=1)(x, y, nu, omega_c2, modes)

    _, dp_q = jax.jvp(lambda x: dL_dqd(x, qd), (q,), (qd,))
    _, dp_qd = jax.jvp(lambda y: dL_dqd(q, y), (qd,), (qdd,))
    return dp_q + dp_qd - jax.grad(lagrangian, argnums=0)(q, qd, nu, omega_c2, modes)


def accelerations(q, qd, nu, omega_c2, modes: ModeCounts):
    """q'' from Euler-Lagrange: M(q) q'' = -(residual at q'' = 0).

    Args:
        q: coordinates (modes.size,).
        qd: rates (modes.size,).
        nu: mass ratio.
        omega_c2: omega_c^2.
        modes: the mode counts.

    Returns:
        q'' (modes.size,), per radian^2 of theta.
    """
    M = mass_matrix(q, nu, modes)
    bias = euler_lagrange_residual(jnp.zeros_like(q), q, qd, nu, omega_c2, modes)
    return jnp.linalg.solve(M, -bias)


def _point(q, xi, modes: ModeCounts):
    """Orbital-frame position (per unit L) of the tether point at the scalar xi."""
    c = split(q, modes)
    phi, _, psi, _ = shape_functions(modes, jnp.reshape(xi, (1,)))
    i, j, k = frame(c.alpha, c.gamma)
    return (phi @ c.A)[0] * i + (xi + (psi @ c.C)[0]) * j + (phi @ c.B)[0] * k


def _inertial_minus_gravity(P, Pd, Pdd, eta_p, eta_pp):
    """a - f per unit mass (units L thetadot^2) of a point at r = L P(theta).

    With P' = Pd and P'' = Pdd its total derivatives along the point's path:
    r'/L = eta' P + Pd, r''/L = (eta'' + eta'^2) P + 2 eta' Pd + Pdd; in the orbital
    frame (rate 1 about x0) a = r'' + 2 x0 x r' + x0 x (x0 x r), and the tidal force
    per unit mass is f = 3 (r.y0) y0 - r.
    """
    x0 = jnp.asarray([1.0, 0.0, 0.0])
    vel = eta_p * P + Pd
    acc = (eta_pp + eta_p**2) * P + 2.0 * eta_p * Pd + Pdd
    a = acc + 2.0 * jnp.cross(x0, vel) + jnp.cross(x0, jnp.cross(x0, P))
    f = 3.0 * P[1] * jnp.asarray([0.0, 1.0, 0.0]) - P
    return a - f


def reel_in_residual(qdd, q, qd, eta_p, eta_pp, nu, omega_c2, modes: ModeCounts):
    """Equations of motion at variable unstretched length (reel-in at the shuttle).

    Treatment (module docstring; Eqs. 1-2 of the paper, the reel as in the notes'
    sec. 0): the mode shapes are functions of the spatial coordinate xi = y / L(theta)
    on the current length, r = L [U i + (xi + V) j + W k]; the tether is reeled in at
    the shuttle end, where material leaves the system, and every material point moves
    along the tether with dy/dt = dL/dt, i.e. xi' = eta' (1 - xi), eta = ln(L / L_i).
    The subsatellite (xi = 1) is a fixed material point.  Lagrange's equations do not
    apply to this open (variable-mass) system; the equations are the Galerkin
    projection of Newton's law on the virtual displacements at fixed xi,

        sum int dr/dq_j . (a - f) dm + dV_el/dq_j = 0,

    with a the material acceleration (`jax.jvp` along (q, xi) with the tangents
    (q', eta'(1 - xi)) and (q'', (eta'' - eta'^2)(1 - xi))), f the tidal force, and
    V_el the strain energy, divided by m_s L^2 thetadot^2 at the current L (so nu and
    omega_c^2 are the current values, as in A1-A8).  At eta' = eta'' = 0 it is the
    Euler-Lagrange residual (`euler_lagrange_residual`), to rounding.

    Scope: circular orbit (F = 0, G = 1), no external forces.

    Args:
        qdd: q'' (modes.size,).
        q: coordinates.
        qd: rates.
        eta_p: eta' = L' / L.
        eta_pp: eta''.
        nu: mass ratio at the current length.
        omega_c2: omega_c^2 at the current length.
        modes: the mode counts.

    Returns:
        (size,) residual in units of m_s L^2 thetadot^2 (unscaled rows).
    """
    xi, wq = quadrature(modes)
    xi, wq = jnp.asarray(xi), jnp.asarray(wq)

    def P(x, s):
        return _point(x, s, modes)

    def node(s):
        sp = eta_p * (1.0 - s)
        spp = (eta_pp - eta_p**2) * (1.0 - s)
        p0, pd = jax.jvp(P, (q, s), (qd, sp))
        pdd = jax.jvp(lambda x, t: jax.jvp(P, (x, t), (qd, sp))[1], (q, s), (qd, sp))[1]
        pdd = pdd + jax.jvp(P, (q, s), (qdd, spp))[1]
        J = jax.jacfwd(P)(q, s)  # (3, size): virtual displacements at fixed xi
        return J.T @ _inertial_minus_gravity(p0, pd, pdd, eta_p, eta_pp)

    tether = nu * jnp.sum(wq[:, None] * jax.vmap(node)(xi), axis=0)

    def P_s(x):
        return (1.0 + jnp.sum(split(x, modes).C)) * frame(x[0], x[1])[1]

    ps, psd = jax.jvp(P_s, (q,), (qd,))
    psdd = jax.jvp(lambda x: jax.jvp(P_s, (x,), (qd,))[1], (q,), (qd,))[1]
    psdd = psdd + jax.jvp(P_s, (q,), (qdd,))[1]
    sub = jax.jacfwd(P_s)(q).T @ _inertial_minus_gravity(ps, psd, psdd, eta_p, eta_pp)
    return tether + sub + jax.grad(strain_energy)(q, omega_c2, modes)


def reel_in_accelerations(q, qd, eta_p, eta_pp, nu, omega_c2, modes: ModeCounts):
    """q'' at variable length for prescribed eta', eta'' (`reel_in_residual` = 0).

    The residual is affine in q'' with the fixed-length mass matrix M(q).

    Args:
        q: coordinates (modes.size,).
        qd: rates.
        eta_p: eta'.
        eta_pp: eta''.
        nu: mass ratio at the current length.
        omega_c2: omega_c^2 at the current length.
        modes: the mode counts.

    Returns:
        q'' (modes.size,).
    """
    zero = jnp.zeros_like(q)
    r0 = reel_in_residual(zero, q, qd, eta_p, eta_pp, nu, omega_c2, modes)
    return jnp.linalg.solve(mass_matrix(q, nu, modes), -r0)


def vector_field(theta, y, args):
    """First-order form y' = (q', q'') for diffrax (`diffrax.ODETerm`).

    Args:
        theta: true anomaly (unused: the fixed-length system is autonomous).
        y: (q, q') stacked, shape (2 size,).
        args: (nu, omega_c2, modes).

    Returns:
        y' (2 size,).
    """
    nu, omega_c2, modes = args
    q, qd = y[: modes.size], y[modes.size :]
    return jnp.concatenate([qd, accelerations(q, qd, nu, omega_c2, modes)])


def jacobi_integral(q, qd, nu, omega_c2, modes: ModeCounts):
    """Jacobi integral h = q' . dL/dq' - L = T2 - T0 + V (conserved at fixed length).

    The orbital frame rotates at the constant rate 1, so L does not depend on theta and
    h is a constant of the free, undamped motion.

    Args:
        q: coordinates (modes.size,).
        qd: rates (modes.size,).
        nu: mass ratio.
        omega_c2: omega_c^2.
        modes: the mode counts.

    Returns:
        h in units of m_s L^2 thetadot^2.
    """
    p = jax.grad(lagrangian, argnums=1)(q, qd, nu, omega_c2, modes)
    return jnp.dot(qd, p) - lagrangian(q, qd, nu, omega_c2, modes)


def _hessian(f):
    """Forward-over-forward Hessian (compiles faster than jax.hessian here)."""
    return jax.jacfwd(jax.jacfwd(f))


def effective_potential(q, nu, omega_c2, modes: ModeCounts):
    """V - T0: potential plus the centrifugal part T0 = T(q, 0) of the kinetic energy.

    Its gradient is the static generalized force in the rotating frame, its Hessian the
    stiffness of the linearization.

    Args:
        q: coordinates (modes.size,).
        nu: mass ratio.
        omega_c2: omega_c^2.
        modes: the mode counts.

    Returns:
        V - T0 in units of m_s L^2 thetadot^2.
    """
    t0 = kinetic_energy(q, jnp.zeros_like(q), nu, modes)
    return potential_energy(q, nu, omega_c2, modes) - t0


@functools.partial(jax.jit, static_argnums=2)
def equilibrium(nu, omega_c2, modes: ModeCounts):
    """Radial (local-vertical) equilibrium: alpha = pi, gamma = A = B = 0, C solved.

    At that attitude the static generalized force d(V - T0)/dC is affine in C (the strain
    and the positions are linear in C there), so two Newton steps from C = 0 reach it to
    round-off; the other components of the force vanish there by symmetry.  Unlike
    A1-A8's closed form (`tether_jax.model.linear.equilibrium`) the tidal and
    centrifugal load acts on the stretched position, so C is larger by a relative
    ~ (3 + nu) / omega_c^2.

    Args:
        nu: mass ratio.
        omega_c2: omega_c^2.
        modes: the mode counts.

    Returns:
        q_eq (modes.size,).
    """
    sl = slice(2 + 2 * modes.n, modes.size)
    q0 = jnp.zeros(modes.size).at[0].set(math.pi)

    def veff(c):
        return effective_potential(q0.at[sl].set(c), nu, omega_c2, modes)

    c = jnp.zeros(modes.p)
    Kc = _hessian(veff)(c)  # constant: the force is affine in C
    for _ in range(2):  # the second step removes the round-off of the first
        c = c - jnp.linalg.solve(Kc, jax.grad(veff)(c))
    return q0.at[sl].set(c)


class Linearization(NamedTuple):
    """M x'' + G x' + K x = 0 about the equilibrium (x = q - q_eq), and its first-order form.

    Attributes:
        q_eq: the equilibrium (size,).
        M: mass matrix at q_eq (symmetric positive definite).
        G: gyroscopic matrix (skew), J - J^T with J = d/dq (dT/dq' at q' = 0).
        K: stiffness, the Hessian of V - T0 at q_eq (symmetric).
        A: (2 size, 2 size) matrix of y' = A y, y = (x, x').
    """

    q_eq: jax.Array
    M: jax.Array
    G: jax.Array
    K: jax.Array
    A: jax.Array


@functools.partial(jax.jit, static_argnums=2)
def linearize(nu, omega_c2, modes: ModeCounts) -> Linearization:
    """Linearization of Euler-Lagrange about the radial equilibrium.

    With L = T2 + T1 + T0 - V, T1 = a(q) . q', the equations linearized at (q_eq, 0)
    are M x'' + (J - J^T) x' + Hess(V - T0) x = 0, J = da/dq (the M' q' and quadratic
    velocity terms vanish at q' = 0).  tests/test_assumed_modes.py checks A against the
    Jacobian of `vector_field`.

    Args:
        nu: mass ratio.
        omega_c2: omega_c^2.
        modes: the mode counts.

    Returns:
        The `Linearization`.
    """
    qe = equilibrium(nu, omega_c2, modes)
    zero = jnp.zeros_like(qe)
    M = mass_matrix(qe, nu, modes)
    J = jax.jacfwd(lambda x: jax.grad(kinetic_energy, argnums=1)(x, zero, nu, modes))(qe)
    G = J - J.T
    K = _hessian(effective_potential)(qe, nu, omega_c2, modes)
    Minv = jnp.linalg.inv(M)
    s = modes.size
    A = jnp.block([[jnp.zeros((s, s)), jnp.eye(s)], [-Minv @ K, -Minv @ G]])
    return Linearization(qe, M, G, K, A)


def natural_frequencies(nu, omega_c2, modes: ModeCounts) -> dict:
    """Natural frequencies of the linearization about the radial equilibrium.

    Out of plane (gamma, A) and in plane (alpha, B, C) decouple exactly at alpha = pi,
    gamma = 0.  In plane, each mode (Im lambda > 0) is longitudinal when most of its
    kinetic energy is in C (M is block diagonal between (alpha, B), motion along k, and
    C, motion along j, at the equilibrium), transverse otherwise.  Not jit-able (NumPy
    eigenvalues).

    Args:
        nu: mass ratio.
        omega_c2: omega_c^2.
        modes: the mode counts.

    Returns:
        dict with "pitch", "roll" (floats), "in_plane" (n,), "out_of_plane" (n,) and
        "longitudinal" (p,) (NumPy arrays, ascending), per radian of theta (divide by
        2 pi and multiply by the orbital rate for Hz).
    """
    lin = linearize(nu, omega_c2, modes)
    A, M = np.asarray(lin.A), np.asarray(lin.M)
    s, n = modes.size, modes.n
    out_i = np.array([1, *range(2, 2 + n)])
    in_i = np.array([0, *range(2 + n, s)])
    c_i = np.arange(2 + 2 * n, s)
    res = {}
    for name, idx in (("out", out_i), ("in", in_i)):
        both = np.concatenate([idx, idx + s])
        lam, vec = np.linalg.eig(A[np.ix_(both, both)])
        keep = lam.imag > 0
        lam, vec = lam[keep], vec[: len(idx), keep]
        order = np.argsort(lam.imag)
        lam, vec = lam[order].imag, vec[:, order]
        Mb = M[np.ix_(idx, idx)]
        total = np.real(np.einsum("im,ij,jm->m", vec.conj(), Mb, vec))
        isc = np.isin(idx, c_i)
        axial = np.real(np.einsum("im,ij,jm->m", vec[isc].conj(), Mb[np.ix_(isc, isc)], vec[isc]))
        longitudinal = axial > 0.5 * total
        transverse = lam[~longitudinal]
        if name == "out":
            res["roll"], res["out_of_plane"] = float(transverse[0]), transverse[1:]
        else:
            res["pitch"], res["in_plane"] = float(transverse[0]), transverse[1:]
            res["longitudinal"] = lam[longitudinal]
    if len(res["in_plane"]) != n or len(res["longitudinal"]) != modes.p:
        raise ValueError(f"mode identification failed: {res}")
    return res


def groups(params: Params, L) -> tuple:
    """The two groups of this module from SI parameters, on the circular orbit.

    Args:
        params: the `Params` (rho_t, EA, m_s, orbit_rate are used).
        L: unstretched tether length [m].

    Returns:
        (nu, omega_c2): rho_t L / m_s and EA / (m_s L omega^2), omega = params.orbit_rate.
    """
    g = nd_groups(params, L, params.orbit_rate)
    return g.nu, g.omega_c2


def natural_frequencies_si(params: Params, L, modes: ModeCounts) -> dict:
    """`natural_frequencies` for SI inputs, in rad/s (circular orbit at params.orbit_rate).

    Args:
        params: the `Params`.
        L: unstretched tether length [m].
        modes: the mode counts.

    Returns:
        The dict of `natural_frequencies`, every entry multiplied by the orbital rate
        [rad/s].
    """
    nu, omega_c2 = groups(params, L)
    f = natural_frequencies(nu, omega_c2, modes)
    w = float(params.orbit_rate)
    return {key: v * w for key, v in f.items()}
