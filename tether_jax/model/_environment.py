"""Atmosphere and aerodynamic generalized forces (the P_i of A1-A8).

Density: the exponential atmosphere of Vallado, *Fundamentals of Astrodynamics and
Applications* (4th ed., Table 8-4), a piecewise-exponential fit to the U.S. Standard
Atmosphere 1976 / CIRA-72, written here in JAX (jit/vmap/grad-safe).

Drag: free-molecular sphere, F = -1/2 rho C_D S |V_r| V_r, with V_r the subsatellite
velocity relative to an atmosphere co-rotating with the Earth.  Generalized forces by
virtual work (Eq. 6): P_alpha = (1+C1+C2) c(gamma) F_k, P_gamma = -(1+C1+C2) F_i,
P_c1 = F_j, (P_c2)_mod = 0, P_A = P_B = 0, with F in units of m_s L thetadot^2.
Optional tether drag (cylinder of diameter d, normal-flow component) adds P_A, P_B
and rotational terms by Gauss-Legendre quadrature along the chord.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ._options import ModelOptions
from ._params import Orbit, Params

# a table: the three columns of Vallado's Table 8-4, row for row
# fmt: off
# Vallado Table 8-4: base altitude [km], nominal density [kg/m^3], scale height [km]
_H0_KM = np.array([0, 25, 30, 40, 50, 60, 70, 80, 90, 100, 110, 120, 130, 140, 150, 180,
                   200, 250, 300, 350, 400, 450, 500, 600, 700, 800, 900, 1000], float)
_RHO0 = np.array([1.225, 3.899e-2, 1.774e-2, 3.972e-3, 1.057e-3, 3.206e-4, 8.770e-5,
                  1.905e-5, 3.396e-6, 5.297e-7, 9.661e-8, 2.438e-8, 8.484e-9, 3.845e-9,
                  2.070e-9, 5.464e-10, 2.789e-10, 7.248e-11, 2.418e-11, 9.518e-12,
                  3.725e-12, 1.585e-12, 6.967e-13, 1.454e-13, 3.614e-14, 1.170e-14,
                  5.245e-15, 3.019e-15])
_SCALE_KM = np.array([7.249, 6.349, 6.682, 7.554, 8.382, 7.714, 6.549, 5.799, 5.382, 5.877,
                      7.263, 9.473, 12.636, 16.149, 22.523, 29.740, 37.105, 45.546, 53.628,
                      53.298, 58.515, 60.828, 63.822, 71.835, 88.667, 124.64, 181.05,
                      268.00])

# fmt: on
# (base altitude [km], nominal density [kg/m^3], scale height [km]) per row of the table
DENSITY_TABLE = (_H0_KM, _RHO0, _SCALE_KM)

_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(8)
_XI = 0.5 * (_GL_NODES + 1.0)  # quadrature on [0, 1]
_W = 0.5 * _GL_WEIGHTS


def atmospheric_density(altitude_m):
    """The atmospheric density of Vallado's exponential model (`DENSITY_TABLE`).

    Args:
        altitude_m: geometric altitude [m] (scalar or array; below the first and above
            the last base altitude, that row's exponential is extrapolated).

    Returns:
        The density [kg/m^3], the shape of `altitude_m`.
    """
    h_km = jnp.asarray(altitude_m) / 1e3
    # compare_all: one vectorized comparison with the 28 nodes, not a sequential search
    nodes = jnp.asarray(_H0_KM)
    idx = jnp.searchsorted(nodes, h_km, side="right", method="compare_all")
    idx = jnp.clip(idx - 1, 0, None)
    h0 = jnp.asarray(_H0_KM)[idx]
    return jnp.asarray(_RHO0)[idx] * jnp.exp(-(h_km - h0) / jnp.asarray(_SCALE_KM)[idx])


def tether_frame(alpha, gamma):
    """The unit vectors of the tether frame in orbital-frame components (x0, y0, z0).

    Rotation by alpha about x0 (pitch), then gamma about the new z (roll):
    j = c(g)(c(a) y0 + s(a) z0) - s(g) x0, i = c(g) x0 + s(g)(c(a) y0 + s(a) z0),
    k = -s(a) y0 + c(a) z0, so that dj/dalpha = c(g) k and dj/dgamma = -i (Eq. 5).

    Args:
        alpha: pitch [rad].
        gamma: roll [rad].

    Returns:
        (i, j, k), each (3,).
    """
    sa, ca, sg, cg = jnp.sin(alpha), jnp.cos(alpha), jnp.sin(gamma), jnp.cos(gamma)
    i = jnp.stack([cg, sg * ca, sg * sa])
    j = jnp.stack([-sg, cg * ca, cg * sa])
    k = jnp.stack([jnp.zeros_like(sa), -sa, ca])
    return i, j, k


def _cross_x0(v):
    """x0 x v for v in (x0, y0, z0) components."""
    return jnp.stack([jnp.zeros_like(v[0]), -v[2], v[1]])


def _kinematics(p: Params, orbit: Orbit, theta, q, qd, eta_p, L):
    """Shared positions/velocities (orbital-frame components) for the drag model."""
    i, j, k = tether_frame(q[0], q[1])
    thetadot = orbit.thetadot
    cs = 1.0 + q[6] + q[7]
    ell = L * cs  # subsatellite range
    ell_dot = L * thetadot * (eta_p * cs + qd[6] + qd[7])
    dj_dt = thetadot * (qd[0] * jnp.cos(q[1]) * k - qd[1] * i)
    r0 = orbit.radius
    y0 = jnp.array([0.0, 1.0, 0.0])
    # shuttle velocity: radial r0 F/2 thetadot, along-track r0 thetadot (z0 = x0 x y0)
    v0 = jnp.stack([jnp.zeros_like(r0), 0.5 * r0 * orbit.F * thetadot, r0 * thetadot])
    # Earth's spin axis in the orbital frame; argument of latitude u = theta
    inc = jnp.asarray(p.inclination)
    su, cu = jnp.sin(theta), jnp.cos(theta)
    z_axis = jnp.stack([jnp.cos(inc), jnp.sin(inc) * su, jnp.sin(inc) * cu])
    return dict(
        i=i,
        j=j,
        k=k,
        cs=cs,
        ell=ell,
        ell_dot=ell_dot,
        dj_dt=dj_dt,
        r0=r0,
        y0=y0,
        v0=v0,
        z_axis=z_axis,
        thetadot=thetadot,
    )


def _relative_velocity(p: Params, kin, r_rel, v_rel_inertial):
    """Velocity relative to the co-rotating atmosphere, and geometric altitude."""
    r = kin["r0"] * kin["y0"] + r_rel
    v = kin["v0"] + v_rel_inertial
    wind = p.earth_rotation_rate * jnp.cross(kin["z_axis"], r)
    altitude = jnp.sqrt(jnp.sum(r**2)) - p.earth_radius
    return v - wind, altitude


def aerodynamic_forces(p: Params, orbit: Orbit, theta, q, qd, eta_p, L, opt: ModelOptions):
    """The nondimensional generalized aerodynamic forces P of A1-A8.

    Args:
        p: the physical parameters.
        orbit: the shuttle's orbit at theta.
        theta: true anomaly [rad] (the argument of latitude).
        q: the coordinates (8,).
        qd: q' (8,).
        eta_p: eta'.
        L: the unstretched length [m].
        opt: `ModelOptions` (`tether_drag` adds the tether's drag).

    Returns:
        P (8,), each entry in its row's scaling.
    """
    kin = _kinematics(p, orbit, theta, q, qd, eta_p, L)
    i, j, k = kin["i"], kin["j"], kin["k"]
    thetadot = kin["thetadot"]
    force = _subsatellite_drag(p, kin)
    scale = p.m_s * L * thetadot**2  # Eq. 9
    Fi, Fj, Fk = (jnp.dot(force, e) / scale for e in (i, j, k))
    cs, cg = kin["cs"], jnp.cos(q[1])
    zero = jnp.zeros_like(Fi)
    P = jnp.stack([cs * cg * Fk, -cs * Fi, zero, zero, zero, zero, Fj, zero])
    if opt.tether_drag:
        P = P + _tether_drag_forces(p, kin, q, L)
    return P


def _subsatellite_drag(p: Params, kin):
    ell, thetadot, j = kin["ell"], kin["thetadot"], kin["j"]
    # subsatellite: r = ell j; inertial velocity seen in the rotating orbital frame
    v_s = kin["ell_dot"] * j + ell * kin["dj_dt"] + thetadot * _cross_x0(ell * j)
    v_r, h = _relative_velocity(p, kin, ell * j, v_s)
    speed = jnp.sqrt(jnp.sum(v_r**2) + 1e-30)
    return -0.5 * atmospheric_density(h) * p.drag_coefficient * p.projected_area * speed * v_r


def subsatellite_drag(p: Params, orbit: Orbit, theta, q, qd, eta_p, L):
    """The drag force on the subsatellite [N], orbital-frame components (x0, y0, z0).

    The force whose generalized components are the subsatellite terms of
    `aerodynamic_forces`; it depends on the subsatellite's position and velocity only
    (alpha, gamma, C1 + C2 and their rates, eta', L).

    Args:
        p: the physical parameters.
        orbit: the shuttle's orbit at theta.
        theta: true anomaly [rad].
        q: the coordinates (8,).
        qd: q' (8,).
        eta_p: eta'.
        L: the unstretched length [m].

    Returns:
        The force (3,) [N].
    """
    return _subsatellite_drag(p, _kinematics(p, orbit, theta, q, qd, eta_p, L))


def _line_drag(p: Params, kin, L):
    """The drag per unit length [N/m] on the rigid chord (elastic velocities neglected)
    at the quadrature nodes `_XI`: (nodes, 3), orbital-frame components."""
    j = kin["j"]
    thetadot = kin["thetadot"]
    L_dot = kin["ell_dot"] / kin["cs"]  # reel-in speed of every material point (approx.)

    def line_force(x):
        r_rel = x * L * j
        v_rel = L_dot * j + x * L * (kin["dj_dt"] + thetadot * _cross_x0(j))
        v_r, h = _relative_velocity(p, kin, r_rel, v_rel)
        v_n = v_r - jnp.dot(v_r, j) * j
        speed = jnp.sqrt(jnp.sum(v_n**2) + 1e-30)
        f = -0.5 * atmospheric_density(h) * p.tether_drag_coefficient * p.tether_diameter
        return f * speed * v_n  # [N/m]

    return jnp.stack([line_force(x) for x in _XI])


def tether_line_drag(p: Params, orbit: Orbit, theta, q, qd, eta_p, L):
    """The tether's drag per unit length, as `aerodynamic_forces` applies it with
    `ModelOptions.tether_drag`: on the rigid chord, elastic velocities neglected, at
    8 Gauss-Legendre nodes along the tether.

    Args:
        p: the physical parameters.
        orbit: the shuttle's orbit at theta.
        theta: true anomaly [rad].
        q: the coordinates (8,) (the chord: alpha, gamma, C1 + C2).
        qd: q' (8,).
        eta_p: eta'.
        L: the unstretched length [m].

    Returns:
        (xi (nodes,), weights (nodes,) on [0, 1], force per unit length (nodes, 3) [N/m]
        in orbital-frame components).
    """
    kin = _kinematics(p, orbit, theta, q, qd, eta_p, L)
    return jnp.asarray(_XI), jnp.asarray(_W), _line_drag(p, kin, L)


def _tether_drag_forces(p: Params, kin, q, L):
    """Distributed drag on the rigid chord (elastic velocities neglected)."""
    i, k = kin["i"], kin["k"]
    thetadot = kin["thetadot"]
    xi = jnp.asarray(_XI)
    w = jnp.asarray(_W)
    sqrt2 = jnp.sqrt(2.0)
    f = _line_drag(p, kin, L)  # (8 nodes, 3)
    fi, fk = f @ i, f @ k
    phi1 = sqrt2 * jnp.sin(jnp.pi * xi)
    phi2 = sqrt2 * jnp.sin(2.0 * jnp.pi * xi)
    # Q = int f . dr/dq L dxi, dr/dalpha = xi L c(g) k, dr/dgamma = -xi L i, dr/dA = L phi i
    Q_al = L**2 * jnp.cos(q[1]) * jnp.sum(w * xi * fk)
    Q_ga = -(L**2) * jnp.sum(w * xi * fi)
    QA = L**2 * jnp.stack([jnp.sum(w * phi1 * fi), jnp.sum(w * phi2 * fi)])
    QB = L**2 * jnp.stack([jnp.sum(w * phi1 * fk), jnp.sum(w * phi2 * fk)])
    rot = p.m_s * L**2 * thetadot**2
    el = p.rho_t * L**3 * thetadot**2
    zero = jnp.zeros_like(Q_al)
    return jnp.stack(
        [Q_al / rot, Q_ga / rot, QA[0] / el, QA[1] / el, QB[0] / el, QB[1] / el, zero, zero]
    )
