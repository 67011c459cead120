"""Atmosphere and aerodynamic generalized forces."""

import jax.numpy as jnp
import numpy as np
import pytest

import tether_jax as tj
from tether_jax.model import _environment as env
from tether_jax.model import orbit_at


@pytest.mark.parametrize(
    "h_km, rho",
    # Vallado, Fundamentals of Astrodynamics, Table 8-4 (base altitudes: exact nodes)
    [(0, 1.225), (100, 5.297e-7), (400, 3.725e-12), (450, 1.585e-12), (500, 6.967e-13)],
)
def test_density_at_table_nodes(h_km, rho):
    assert float(env.atmospheric_density(h_km * 1e3)) == pytest.approx(rho, rel=1e-12)


def test_density_between_nodes_is_exponential():
    # 428 km: 3.725e-12 exp(-28/58.515); US76 gives 1.83e-12 (same order: notes sec. 4)
    assert float(env.atmospheric_density(428e3)) == pytest.approx(
        3.725e-12 * np.exp(-28 / 58.515), rel=1e-12
    )


def test_tether_frame_is_orthonormal_and_right_handed():
    i, j, k = env.tether_frame(jnp.pi + 0.3, 0.2)
    M = np.stack([i, j, k])
    np.testing.assert_allclose(M @ M.T, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(np.cross(i, j), k, atol=1e-15)
    # nominal state: j = -y0 (subsatellite below the shuttle)
    _, j0, _ = env.tether_frame(jnp.pi, 0.0)
    np.testing.assert_allclose(j0, [0, -1, 0], atol=1e-15)


def _nominal(paper, L=100e3):
    q = jnp.zeros(8).at[0].set(jnp.pi)
    return orbit_at(paper, 0.0), q, jnp.zeros(8), L


def test_subsatellite_drag_magnitude_and_direction(paper):
    orbit, q, qd, L = _nominal(paper)
    P = env.aerodynamic_forces(paper, orbit, 0.0, q, qd, 0.0, L, tj.ModelOptions())
    scale = float(paper.m_s * L * orbit.thetadot**2)
    # at alpha = pi the subsatellite moves along +z0 = -k at r*omega, so drag is along +k:
    # P_alpha = (1+C) c(gamma) F_k > 0.  Magnitude 1/2 rho C_D S v^2 with v = (R - L) w
    # minus the wind (normal to the plane for a polar orbit at theta = 0, ~7 % of v^2)
    v = float((paper.semi_major_axis - L) * paper.orbit_rate)  # compare Python floats
    rho = float(env.atmospheric_density(paper.semi_major_axis - L - paper.earth_radius))
    drag = 0.5 * rho * 2.2 * 1.0 * v**2
    assert float(P[0]) * scale == pytest.approx(drag, rel=0.02)
    assert 5e-5 < drag < 5e-4  # ~1e-4 N: dynamically negligible (notes sec. 4)
    # sphere drag never produces transverse or C2 generalized forces
    np.testing.assert_array_equal(np.asarray(P[2:6]), 0.0)
    assert float(P[7]) == 0.0


def test_corotating_wind_gives_out_of_plane_force_at_equator(paper):
    orbit, q, qd, L = _nominal(paper)
    P_equator = env.aerodynamic_forces(paper, orbit, 0.0, q, qd, 0.0, L, tj.ModelOptions())
    orbit_pole = orbit_at(paper, jnp.pi / 2)
    P_pole = env.aerodynamic_forces(paper, orbit_pole, jnp.pi / 2, q, qd, 0.0, L, tj.ModelOptions())
    # polar orbit: the wind (omega_E x r) is normal to the plane, largest at the equator
    assert abs(float(P_equator[1])) > 10 * abs(float(P_pole[1]))


def test_tether_drag_option_adds_transverse_forces(paper):
    orbit, q, qd, L = _nominal(paper)
    P = env.aerodynamic_forces(paper, orbit, 0.0, q, qd, 0.0, L, tj.ModelOptions(tether_drag=True))
    assert float(P[4]) != 0.0  # in-plane B1 from the along-track flow
    assert np.all(np.isfinite(np.asarray(P)))
