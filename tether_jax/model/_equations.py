"""Equations of motion A1-A8 for one instance, and their solution for the accelerations.

Generalized coordinates (paper's order):
    q = (alpha, gamma, A1, A2, B1, B2, C1, C2)
with primes denoting d/dtheta (theta = true anomaly).  The eight equations are
linear in q'' (and in eta''); `residual` evaluates LHS - RHS for given q'' and eta'',
`mass_entries` gives the coefficients of q'' and eta'' in closed form (the arrow
structure of `_linalg.ARROW_ROWS`), and `solve_accelerations` solves the affine system
by its Schur complement.

Row scalings are the paper's: A1, A2, A7 divided by m_s L^2 thetadot^2, A3-A6 by
rho_t L^3 thetadot^2, and A8 = (C1-equation - C2-equation) / nu.  See docs/model.md
for every reading of the OCR copy and the `ModelOptions` switches.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from ._linalg import solve_arrow_entries, stack_entries
from ._options import ModelOptions
from ._params import K_CONST, NDGroups
from ._state import A1, A2, B1, B2, C1, C2

_PI2 = math.pi**2


def residual(qdd, eta_pp, q, qd, eta_p, nd: NDGroups, forces, opt: ModelOptions):
    """LHS - RHS of Eqs. (A1)-(A8).

    Args:
        qdd: q'' (8,).
        eta_pp: eta''.
        q: the coordinates (8,).
        qd: q' (8,).
        eta_p: eta'.
        nd: nondimensional groups (nu, omega_c^2, Omega^2, F, G).
        forces: P_i + S_i (8,), nondimensional generalized forces on the right-hand
            sides, in each row's own scaling (entry 7 is (P_c2 + S_c2)_mod).
        opt: structural options (printed vs corrected coefficients).

    Returns:
        (8,) residual; zero when (qdd, eta_pp) satisfy the equations of motion.
    """
    k = K_CONST
    nu, wc2, W2, F, G = nd.nu, nd.omega_c2, nd.Omega2, nd.F, nd.G
    al, ga, a1, a2, b1, b2, c1, c2 = (q[i] for i in range(8))
    dal, dga, da1, da2, db1, db2, dc1, dc2 = (qd[i] for i in range(8))
    ddal, ddga, dda1, dda2, ddb1, ddb2, ddc1, ddc2 = (qdd[i] for i in range(8))
    ep, epp = eta_p, eta_pp

    # each transcendental once
    sa, ca = jnp.sin(al), jnp.cos(al)
    sg, cg = jnp.sin(ga), jnp.cos(ga)
    tg = sg / cg
    s2g, c2g = 2.0 * sg * cg, cg * cg - sg * sg
    cg2, ca2 = cg * cg, ca * ca

    ap = 1.0 + dal  # (1 + alpha')
    Lam = epp - F * ep + 3.0 * ep**2  # Lambda = eta'' - F eta' + 3 eta'^2
    EL = epp + ep**2 - F * ep  # L''/L - F eta' = eta'' + eta'^2 - F eta'
    nu3, nu5 = 1.0 + nu / 3.0, 1.0 + nu / 5.0
    damp_rigid = 2.0 * ep * (1.0 + nu / 2.0) / nu3
    Aa, dAa, ddAa = a1 - 0.5 * a2, da1 - 0.5 * da2, dda1 - 0.5 * dda2  # A1 - A2/2
    Bb, dBb, ddBb = b1 - 0.5 * b2, db1 - 0.5 * db2, ddb1 - 0.5 * ddb2  # B1 - B2/2
    Cs, dCs = c1 + c2, dc1 + dc2
    Cn, dCn = c1 / 3.0 + c2 / 5.0, dc1 / 3.0 + dc2 / 5.0  # (C1/3 + C2/5)
    stiff_rigid_g = ap**2 + 3.0 * G * ca2  # (1+alpha')^2 + 3 G c^2 alpha
    dG = 1.0 if opt.a2_gravity_elastic else 0.0
    stiff_g_elastic = ap**2 + dG * 3.0 * G * ca2
    e83 = ep if opt.coupling_83_times_eta else 1.0  # errata: 8/3 -> (8/3) eta'
    if opt.energy_consistent_c2_stiffness:
        x1, x2 = 40.0 / (3.0 * _PI2), 10.0 / (3.0 * _PI2)
    else:
        x1, x2 = 20.0 / (9.0 * _PI2), 5.0 / (9.0 * _PI2)
    n46 = float(opt.a4_a6_eta_coefficient)
    cub5 = 6.0 if opt.a5_cubic_b1b2sq else 0.0

    # the A1-A8 transcription keeps the layout of the paper's rows (read against the paper)
    # fmt: off
    # (A1) pitch alpha
    r_al = (
        (ddal + ap * (-F - 2.0 * dga * tg + damp_rigid) + 3.0 * G * sa * ca) * cg2 * nu3
        + k * nu * ((ddal * s2g + ap * (-F * s2g + 3.0 * ep * s2g + 2.0 * dga * c2g)) * Aa
                    + ap * s2g * dAa)
        - 4.0 * k * nu * cg * ((epp - F * ep + 3.0 * ep**2 - ep * dga * tg) * b1 + ep * db1)
        + k * nu * cg * (ddBb + (6.0 * ep - F) * dBb
                         + (3.0 * Lam + dga**2 + (ddga - F * dga) * tg) * Bb)
        + 2.0 * ap * cg2 * (dCs + ep * Cs)
        + 2.0 * nu * cg2 * (ap * dCn + (ddal + ap * (-F - 2.0 * dga * tg + 3.0 * ep)) * Cn)
    )

    # (A2) roll gamma -- reconstructed (docs/model.md, "A2")
    r_ga = (
        (ddga + dga * (-F + damp_rigid) + stiff_rigid_g * sg * cg) * nu3
        + 4.0 * k * nu * (Lam * a1 + ep * da1)
        - k * nu * (ddAa + (6.0 * ep - F) * dAa + (3.0 * Lam + stiff_g_elastic * c2g) * Aa)
        - 4.0 * k * nu * ap * ep * sg * b1
        + k * nu * sg * (2.0 * ap * dBb
                         + (ddal + ap * (6.0 * ep - F) - dG * 3.0 * G * sa * ca) * Bb)
        + 2.0 * dga * (dCs + ep * Cs)
        + 2.0 * nu * (dga * dCn + (ddga + dga * (-F + 3.0 * ep) + stiff_g_elastic * sg * cg) * Cn)
    )

    # common transverse pieces
    roll_drive = stiff_rigid_g * sg * cg  # [(1+a')^2 + 3G c^2 a] s g c g
    pitch_drive = 3.0 * G * sa * ca
    lin1 = (
        1.5 * (epp - F * ep) + (2.0 - _PI2 / 3.0) * ep**2
    )  # [3/2(eta''-F eta') + (2-pi^2/3)eta'^2]
    lin12 = 4.0 / 3.0 * (epp - F * ep) + 76.0 / 9.0 * ep**2
    lin21 = 4.0 / 3.0 * (epp - F * ep) - 4.0 / 9.0 * ep**2
    lin2 = 1.5 * (epp - F * ep) + (2.0 - 4.0 * _PI2 / 3.0) * ep**2
    cor1 = dc1 + (1.0 - 6.0 / _PI2) * (dc2 - 2.0 * ep * c2)
    cor2 = dc1 + (1.0 - 1.5 / _PI2) * (dc2 - 2.0 * ep * c2)
    k1 = c1 + (1.0 + 1.5 / _PI2) * c2  # [C1 + (1 + 3/(2 pi^2)) C2]
    k2 = c1 + (1.0 + 3.0 / (8.0 * _PI2)) * c2
    euler_g = ddal * sg + ap * (dga * cg - F * sg + 3.0 * ep * sg)
    euler_g46 = ddal * sg + ap * (dga * cg - F * sg + n46 * ep * sg)
    e83sg = 8.0 / 3.0 * ap * ep * sg

    # (A3) A1
    r_a1 = (
        dda1 + (3.0 * ep - F) * da1 - 8.0 / 3.0 * e83 * da2 + lin1 * a1 - lin12 * a2
        - k * (ddga + dga * (-F + 4.0 * ep) + roll_drive)
        - 2.0 * k * dga * cor1
        + _PI2 * W2 * (k1 * a1 - x1 * c2 * a2
                       + _PI2 * (0.75 * a1**3 + 0.75 * a1 * b1**2 + 6.0 * a1 * a2**2
                                 + 4.0 * a2 * b1 * b2 + 2.0 * a1 * b2**2))
        - (2.0 * ap * sg * db1 + euler_g * b1) + e83sg * b2
    )

    # (A4) A2
    r_a2 = (
        dda2 + (3.0 * ep - F) * da2 + 8.0 / 3.0 * e83 * da1 + lin21 * a1 + lin2 * a2
        + 0.5 * k * (ddga - F * dga + roll_drive)
        + k * dga * cor2
        + 4.0 * _PI2 * W2 * (k2 * a2 - x2 * c2 * a1
                             + 0.5 * _PI2 * (3.0 * a1**2 * a2 + 6.0 * a2**3 + 2.0 * a1 * b1 * b2
                                             + a2 * b1**2 + 6.0 * a2 * b2**2))
        - (2.0 * ap * sg * db2 + euler_g46 * b2) - e83sg * b1
    )

    # (A5) B1
    r_b1 = (
        ddb1 + (3.0 * ep - F) * db1 - 8.0 / 3.0 * e83 * db2 + lin1 * b1 - lin12 * b2
        + k * cg * (ddal + ap * (-F + 4.0 * ep - 2.0 * dga * tg) + pitch_drive)
        + 2.0 * k * ap * cg * cor1
        + _PI2 * W2 * (k1 * b1 - x1 * c2 * b2
                       + _PI2 * (0.75 * b1**3 + 0.75 * b1 * a1**2 + 4.0 * b2 * a1 * a2
                                 + 2.0 * b1 * a2**2 + cub5 * b1 * b2**2))
        + (2.0 * ap * sg * da1 + euler_g * a1) - e83sg * a2
    )

    # (A6) B2
    r_b2 = (
        ddb2 + (3.0 * ep - F) * db2 + 8.0 / 3.0 * e83 * db1 + lin21 * b1 + lin2 * b2
        - 0.5 * k * cg * (ddal + ap * (-F - 2.0 * dga * tg) + pitch_drive)
        - k * ap * cg * cor2
        + 4.0 * _PI2 * W2 * (k2 * b2 - x2 * c2 * b1
                             + 0.5 * _PI2 * (3.0 * b1**2 * b2 + 6.0 * b2**3 + 2.0 * b1 * a1 * a2
                                             + a1**2 * b2 + 6.0 * a2**2 * b2))
        + (2.0 * ap * sg * da2 + euler_g46 * a2) + e83sg * a1
    )

    centrifugal = ap**2 * cg2 + dga**2 + (3.0 * ca2 * cg2 - 1.0) * G
    transverse_sq = a1**2 + 4.0 * a2**2 + b1**2 + 4.0 * b2**2

    # (A7) C1
    r_c1 = (
        nu3 * (ddc1 - F * dc1) + nu5 * (ddc2 - F * dc2)
        + (2.0 + nu) * ep * dc1 + (2.0 + 0.7 * nu) * ep * dc2
        + (1.0 + 0.5 * nu + Cs) * EL
        - nu3 * centrifugal
        + wc2 * (Cs + 0.5 * _PI2 * transverse_sq)
        + 2.0 * k * nu * (dga * dAa + (ddga + dga * (-F + 3.0 * ep)) * Aa)
        - 2.0 * k * nu * cg * (ap * dBb + (ddal + ap * (-F + 3.0 * ep - dga * tg)) * Bb)
    )

    # (A8) modified C2 = (C1-eq - C2-eq)/nu
    A8, dA8 = a1 - 0.125 * a2, da1 - 0.125 * da2
    B8, dB8 = b1 - 0.125 * b2, db1 - 0.125 * db2
    r_c2 = (
        2.0 / 15.0 * (ddc1 - F * dc1) + 2.0 / 35.0 * (ddc2 - F * dc2)
        + 0.5 * ep * dc1 + 19.0 / 70.0 * ep * dc2
        + opt.a8_length_constant * EL
        - 2.0 / 15.0 * centrifugal
        + W2 * (-0.8 * c2 - 0.75 * (a1**2 + a2**2 + b1**2 + b2**2)
                + 40.0 / 3.0 * (a1 * a2 + b1 * b2))
        + 12.0 / _PI2 * k * (dga * dA8 + (ddga + dga * (-F + 3.0 * ep)) * A8)
        - 12.0 / _PI2 * k * cg * (ap * dB8 + (ddal + ap * (-F - dga * tg + 3.0 * ep)) * B8)
        + 4.0 * k * ep * (1.0 - 6.0 / _PI2) * (ap * cg * b1 - dga * a1)
        - 2.0 * k * ep * (1.0 - 1.5 / _PI2) * (ap * cg * b2 - dga * a2)
    )

    # fmt: on
    lhs = jnp.stack([r_al, r_ga, r_a1, r_a2, r_b1, r_b2, r_c1, r_c2])
    return lhs - forces


def mass_entries(q, nd: NDGroups, opt: ModelOptions):
    """The coefficients of q'' and eta'' in `residual`, written out, as scalars.

    A1-A8 are affine in (q'', eta''): residual = M q'' + e eta'' + (the rest).  These are
    the q'' and eta'' terms of the rows of `residual`, collected by hand (the tests check
    them against its forward-mode derivatives for every `ModelOptions` switch).  M has
    the arrow structure of `_linalg.ARROW_ROWS`; as nested lists of scalars (zeros as
    Python 0.0) the solve reads them without an (8, 8) array between (`mass_matrix`
    stacks them): docs/performance.md, "The mass matrix in closed form".

    Args:
        q: the coordinates (8,).
        nd: nondimensional groups.
        opt: structural options (only `a8_length_constant` enters).

    Returns:
        (M, e): M as 8 rows of 8 scalars, d residual / d q''; e as 8 scalars,
        d residual / d eta''.
    """
    k, nu = K_CONST, nd.nu
    a1, a2, b1, b2, c1, c2 = (q[i] for i in range(2, 8))
    sg, cg = jnp.sin(q[1]), jnp.cos(q[1])
    cg2 = cg * cg
    knu = k * nu
    nu3, nu5 = 1.0 + nu / 3.0, 1.0 + nu / 5.0
    Aa, Bb = a1 - 0.5 * a2, b1 - 0.5 * b2  # A1 - A2/2, B1 - B2/2
    A8, B8 = a1 - 0.125 * a2, b1 - 0.125 * b2
    Cs, Cn = c1 + c2, c1 / 3.0 + c2 / 5.0
    k8 = 12.0 / _PI2 * k
    z = 0.0
    # (A1): alpha'' in the rigid, k nu and (C1/3 + C2/5) terms
    m00 = cg2 * nu3 + knu * 2.0 * sg * cg * Aa + 2.0 * nu * cg2 * Cn
    M = [
        # (A1) alpha; gamma'' and B'' in its k nu cg (B1 - B2/2) term
        [m00, knu * sg * Bb, z, z, knu * cg, -0.5 * knu * cg, z, z],
        # (A2) gamma
        [knu * sg * Bb, nu3 + 2.0 * nu * Cn, -knu, 0.5 * knu, z, z, z, z],
        # (A3)-(A6): unit diagonal; -k gamma'' and -(alpha'' sin gamma) B1 in A3, ...
        [-sg * b1, -k, 1.0, z, z, z, z, z],
        [-sg * b2, 0.5 * k, z, 1.0, z, z, z, z],
        [k * cg + sg * a1, z, z, z, 1.0, z, z, z],
        [-0.5 * k * cg + sg * a2, z, z, z, z, 1.0, z, z],
        # (A7) C1 and (A8) the modified C2 row
        [-2.0 * knu * cg * Bb, 2.0 * knu * Aa, z, z, z, z, nu3, nu5],
        [-k8 * cg * B8, k8 * A8, z, z, z, z, 2.0 / 15.0, 2.0 / 35.0],
    ]
    # eta'' through Lambda = eta'' - ..., EL = eta'' + ... and the transverse lin terms
    e = [
        knu * cg * (3.0 * Bb - 4.0 * b1),
        knu * (4.0 * a1 - 3.0 * Aa),
        1.5 * a1 - 4.0 / 3.0 * a2,
        4.0 / 3.0 * a1 + 1.5 * a2,
        1.5 * b1 - 4.0 / 3.0 * b2,
        4.0 / 3.0 * b1 + 1.5 * b2,
        1.0 + 0.5 * nu + Cs,
        opt.a8_length_constant,
    ]
    return M, e


def mass_matrix(q, nd: NDGroups, opt: ModelOptions):
    """`mass_entries` as arrays.

    Args:
        q: the coordinates (8,).
        nd: nondimensional groups.
        opt: structural options.

    Returns:
        (M, e): d residual / d q'' (8, 8) and d residual / d eta'' (8,).
    """
    M, e = mass_entries(q, nd, opt)
    return stack_entries(M, q.dtype), stack_entries(e, q.dtype)


def solve_accelerations(q, qd, eta_p, nd: NDGroups, forces, opt: ModelOptions, eta_pp=0.0):
    """q'' from A1-A8 for a prescribed eta'' (fixed-length or open-loop length law).

    Args:
        q: the coordinates (8,).
        qd: q' (8,).
        eta_p: eta'.
        nd: nondimensional groups.
        forces: P_i + S_i (8,), as in `residual`.
        opt: structural options.
        eta_pp: the prescribed eta''.

    Returns:
        q'' (8,).
    """

    M, _ = mass_entries(q, nd, opt)
    r0 = residual(jnp.zeros_like(q), eta_pp, q, qd, eta_p, nd, forces, opt)
    return solve_arrow_entries(M, -r0)


_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)


_KV_XI, _KV_W = 0.5 * (_GL_X + 1.0), 0.5 * _GL_W  # Gauss-Legendre on [0, 1]


def strain_field(q, xi):
    """Axial strain eps(xi) = C1 + 3 C2 xi^2 + (U_xi^2 + W_xi^2)/2 along the tether.

    Args:
        q: the coordinates (8,).
        xi: the position along the tether, 0 at the shuttle, 1 at the subsatellite
            (scalar or array).

    Returns:
        eps at `xi` [-], the shape of `xi`.
    """
    a1, a2, b1, b2, c1, c2 = q[A1], q[A2], q[B1], q[B2], q[C1], q[C2]
    s2 = math.sqrt(2.0) * math.pi
    c_1, c_2 = jnp.cos(math.pi * xi), jnp.cos(2.0 * math.pi * xi)
    U_xi = s2 * (a1 * c_1 + 2.0 * a2 * c_2)
    W_xi = s2 * (b1 * c_1 + 2.0 * b2 * c_2)
    return c1 + 3.0 * c2 * xi**2 + 0.5 * (U_xi**2 + W_xi**2)


def strain_forces(q, eps_like, nd: NDGroups):
    """Rows of A1-A8 of the generalized force int eps_like(xi) d eps/dq_j dxi (EA L units).

    With eps_like = eps it is the elastic force (the W2 / omega_c^2 terms of A3-A8);
    with eps_like = eps_dot it is the Kelvin-Voigt damping force (times tau).

    Args:
        q: the coordinates (8,).
        eps_like: a strain-like field at the Gauss-Legendre nodes in xi.
        nd: nondimensional groups.

    Returns:
        (8,) forces in the row scalings A3-A6 Omega^2, A7 omega_c^2, A8 = (C1-row -
        C2-row) / nu; rows A1, A2 are zero.
    """
    dq = jax.jacfwd(strain_field)(q, _KV_XI)  # (n_xi, 8)
    g = jnp.asarray(_KV_W * eps_like) @ dq  # int eps_like d eps/dq_j dxi
    W2, wc2 = nd.Omega2, nd.omega_c2
    zero = jnp.zeros_like(g[0])
    return jnp.stack(
        [
            zero,
            zero,
            W2 * g[A1],
            W2 * g[A2],
            W2 * g[B1],
            W2 * g[B2],
            wc2 * g[C1],
            W2 * (g[C1] - g[C2]),
        ]
    )


def kelvin_voigt_forces(q, qd, nd: NDGroups, tau_theta):
    """Kelvin-Voigt generalized forces, on the right-hand side like P and S.

    The dissipation function R = (tau / 2) EA L int eps_dot^2 dxi gives
    Q_j = -tau EA L int eps_dot d eps/dq_j dxi: the strain rate enters the longitudinal
    and (through the transverse strain) the transverse equations.  24-point
    Gauss-Legendre in xi is exact for these trigonometric polynomials to rounding.

    Args:
        q: the coordinates (8,).
        qd: q' (8,).
        nd: nondimensional groups.
        tau_theta: tau thetadot [rad], the retardation time in true anomaly (it
            converts d/dt to d/dtheta).

    Returns:
        The damping term of the generalized forces (8,), in the rows' scalings of
        `strain_forces` (times tau_theta); the caller subtracts it from P + S.
    """
    eps_dot = jax.jvp(lambda x: strain_field(x, _KV_XI), (q,), (qd,))[1]
    return tau_theta * strain_forces(q, eps_dot, nd)


def end_strains(q):
    """Strain at the shuttle (xi = 0) and subsatellite (xi = 1) ends (notes sec. 9 #23).

    eps(xi) = C1 + 3 C2 xi^2 + (U_xi^2 + W_xi^2)/2, with U = sum A_i sqrt2 sin(i pi xi).

    Args:
        q: the coordinates (8,).

    Returns:
        (eps0, eps1): the strains at the shuttle and subsatellite ends [-].
    """
    a1, a2, b1, b2, c1, c2 = q[A1], q[A2], q[B1], q[B2], q[C1], q[C2]
    eps0 = c1 + _PI2 * ((a1 + 2.0 * a2) ** 2 + (b1 + 2.0 * b2) ** 2)
    eps1 = c1 + 3.0 * c2 + _PI2 * ((a1 - 2.0 * a2) ** 2 + (b1 - 2.0 * b2) ** 2)
    return eps0, eps1
