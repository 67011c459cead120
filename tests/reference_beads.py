"""Independent reference: a lumped-mass (bead) tether at fixed length, for tests only.

Nothing here is taken from `tether_jax`; it is a different discretization of the same
physics as `tether_jax.model.assumed_modes` (and tests/reference_lagrangian.py):

* N beads at xi_k = k / N (k = 1..N) in the orbital frame (x0 orbit normal, y0 radial,
  z0 flight direction, rotating at rate 1 about x0); bead N is the subsatellite.  The
  shuttle end r_0 = 0 is fixed.
* Masses: each segment's mass nu / N is split between its two ends, so m_k = nu / N
  (k < N) and m_N = 1 + nu / (2 N) (the half at the shuttle is fixed and drops out).
* Springs: segment k, d_k = r_k - r_(k-1), unstretched length h = 1 / N, energy
  1/2 omega_c^2 h eps_k^2 with the paper's strain measure
  eps_k = d_k.j / h - 1 + 1/2 |d_k - (d_k.j) j|^2 / h^2, where j = r_N / |r_N| is the
  chord (in the assumed-modes model the subsatellite lies on the j axis, so j is the same
  axis there); ``strain="engineering"`` uses |d_k| / h - 1 instead (their linearized
  frequencies differ at O(static strain)).
* Tidal gravity per unit mass g(r) = -1/2 (3 (r.y0)^2 - |r|^2) and the rotating frame:
  m (r'' + 2 x0 x r') + grad(V - T0) = 0, with T0 = 1/2 m |x0 x r|^2 (centrifugal).

Units as in reference_lagrangian.py: m_s = 1, L = 1, thetadot = 1 (frequencies per
radian of theta, i.e. in units of the orbital rate).

The linearization about the radial equilibrium (the beads on -y0) splits exactly into
out of plane (x components; no Coriolis) and in plane (y, z with Coriolis).  A mode is
longitudinal when most of its kinetic energy is along y0 (the tether's axis).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)


def masses(N, nu):
    """Bead masses (N,)."""
    return jnp.full(N, nu / N).at[-1].set(1.0 + nu / (2 * N))


def strains(r, strain="paper"):
    """Segment strains (N,) of bead positions r (N, 3)."""
    N = r.shape[0]
    h = 1.0 / N
    d = jnp.diff(jnp.concatenate([jnp.zeros((1, 3)), r]), axis=0)
    if strain == "engineering":
        return jnp.sqrt(jnp.sum(d * d, axis=1)) / h - 1.0
    j = r[-1] / jnp.sqrt(jnp.sum(r[-1] ** 2))
    a = d @ j
    perp2 = jnp.sum(d * d, axis=1) - a**2
    return a / h - 1.0 + 0.5 * perp2 / h**2


def effective_potential(x, nu, omega_c2, N, strain="paper"):
    """V - T0 of the flattened positions x (3 N,)."""
    r = x.reshape(N, 3)
    m = masses(N, nu)
    g = -0.5 * (3.0 * r[:, 1] ** 2 - jnp.sum(r * r, axis=1))
    t0 = 0.5 * (r[:, 1] ** 2 + r[:, 2] ** 2)  # |x0 x r|^2 / 2
    eps = strains(r, strain)
    return jnp.sum(m * (g - t0)) + 0.5 * omega_c2 / N * jnp.sum(eps**2)


def _hessian(f):
    return jax.jacfwd(jax.jacfwd(f))


@functools.partial(jax.jit, static_argnums=(2, 3))
def equilibrium(nu, omega_c2, N, strain="paper"):
    """Radial equilibrium (3 N,): beads on -y0.  The force along y0 is affine in the bead
    heights there, so two Newton steps (the second for round-off) reach it."""
    iy = np.arange(N) * 3 + 1

    def veff_y(y):
        x = jnp.zeros(3 * N).at[iy].set(y)
        return effective_potential(x, nu, omega_c2, N, strain)

    y = -jnp.arange(1, N + 1) / N
    Ky = _hessian(veff_y)(y)
    for _ in range(2):
        y = y - jnp.linalg.solve(Ky, jax.grad(veff_y)(y))
    return jnp.zeros(3 * N).at[iy].set(y)


@functools.partial(jax.jit, static_argnums=(2, 3))
def stiffness(nu, omega_c2, N, strain="paper"):
    """Hessian of V - T0 at the radial equilibrium (3 N, 3 N)."""
    xe = equilibrium(nu, omega_c2, N, strain)
    return _hessian(lambda x: effective_potential(x, nu, omega_c2, N, strain))(xe)


def natural_frequencies(nu, omega_c2, N, strain="paper"):
    """Frequencies of the linearization about the radial equilibrium.

    Returns:
        dict with "roll", "pitch" (floats), "out_of_plane", "in_plane", "longitudinal"
        (ascending arrays, all the bead chain's modes of that kind), per radian of theta.
    """
    K = np.asarray(stiffness(nu, omega_c2, N, strain))
    m = np.asarray(masses(N, nu))
    ix, iy, iz = (np.arange(N) * 3 + c for c in range(3))
    coupling = np.abs(K[np.ix_(ix, np.concatenate([iy, iz]))]).max()
    assert coupling <= 1e-9 * np.abs(K).max(), coupling
    # out of plane: M x'' + K_xx x = 0
    s = 1.0 / np.sqrt(m)
    w2 = np.linalg.eigvalsh(s[:, None] * K[np.ix_(ix, ix)] * s[None, :])
    out = np.sqrt(np.sort(w2))
    # in plane, (y, z) with Coriolis: y'' = 2 z' - (K x / m)_y, z'' = -2 y' - (K x / m)_z
    iyz = np.concatenate([iy, iz])
    Kin = K[np.ix_(iyz, iyz)] / np.concatenate([m, m])[:, None]
    G = np.zeros((2 * N, 2 * N))
    G[:N, N:] = -2.0 * np.eye(N)  # y row: - (-2 z')
    G[N:, :N] = 2.0 * np.eye(N)  # z row: - (2 y')
    A = np.block([[np.zeros((2 * N, 2 * N)), np.eye(2 * N)], [-Kin, -G]])
    lam, vec = np.linalg.eig(A)
    keep = lam.imag > 0
    lam, vec = lam[keep].imag, vec[: 2 * N, keep]
    order = np.argsort(lam)
    lam, vec = lam[order], vec[:, order]
    ey = np.sum(m[:, None] * np.abs(vec[:N]) ** 2, axis=0)
    ez = np.sum(m[:, None] * np.abs(vec[N:]) ** 2, axis=0)
    axial = ey > ez
    transverse = lam[~axial]
    return {
        "roll": float(out[0]),
        "out_of_plane": out[1:],
        "pitch": float(transverse[0]),
        "in_plane": transverse[1:],
        "longitudinal": lam[axial],
    }
