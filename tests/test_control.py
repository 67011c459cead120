"""Thrust laws: the paper's gain values, Eq. 18 as a special case, saturation, signs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tether_jax as tj
from tether_jax.model import K_CONST, ThrustLimit, control_forces, nondimensional_thrusts


def test_fig2_gain_values():
    g = tj.fig2_gains()
    nu, eta, gam = 0.3855, -0.36, 0.0
    # notes sec. 7 table at 100 km
    assert float(g.K_gamma(nu, eta, gam)) == pytest.approx(2 + nu + 2 / 0.36)  # 7.94
    assert float(g.K_A1(nu, eta, gam)) == pytest.approx(27.78, abs=5e-3)
    assert float(g.K_A2(nu, eta, gam)) == pytest.approx(55.56, abs=5e-3)
    assert float(g.K_0(nu, eta, 0.1)) == pytest.approx(np.cos(0.1) ** 2 * (2 + nu))
    assert float(g.K_alpha(nu, eta, 0.1)) == pytest.approx(np.cos(0.1) ** 2 * (2 + nu) + 2 / 0.36)


def test_fig4_gain_values_use_instantaneous_eta():
    g = tj.fig4_gains()
    # 2 + 2/(-eta'): 7.556 at -0.36, 2.139 at -14.4; 3/k + 10/(-eta'): 34.44 -> 7.36
    assert float(g.K_gamma(0.0, -0.36, 0.0)) == pytest.approx(7.556, abs=1e-3)
    assert float(g.K_gamma(0.0, -14.4, 0.0)) == pytest.approx(2.139, abs=1e-3)
    assert float(g.K_A1(0.0, -0.36, 0.0)) == pytest.approx(3 / K_CONST + 10 / 0.36)
    assert float(g.K_A2(0.0, -14.4, 0.0)) == pytest.approx(2 * (3 / K_CONST + 10 / 14.4))


def test_eq18_is_the_special_case_of_eqs_13_15_16():
    rng = np.random.default_rng(0)
    qd = jnp.asarray(rng.normal(size=8) * 1e-2)
    q = jnp.zeros(8).at[0].set(jnp.pi)
    eta, wc, L = -0.5, 100.0, 2000.0
    T = nondimensional_thrusts(tj.eq18_gains(), q, qd, eta, 0.01, wc, L)
    da, dg = float(qd[0]), float(qd[1])
    # Eq. 18a-c
    assert float(T[0]) == pytest.approx(2 * eta * (1 + da) - 2 * da, rel=1e-12)
    assert float(T[1]) == pytest.approx(-2 * eta * dg + 2 * dg, rel=1e-12)
    floor = 3 * (3000.0 - L) / L
    assert float(T[2]) == pytest.approx(-5 * wc * float(qd[6] + qd[7]) + floor, rel=1e-12)


def test_laws_are_finite_at_zero_length_rate():
    # K = c + d/(-eta') is singular at eta' = 0 but every law uses K eta' (finite)
    T = nondimensional_thrusts(
        tj.fig4_gains(), jnp.zeros(8), jnp.ones(8) * 1e-3, 0.0, 0.0, 10.0, 5e3
    )
    assert np.all(np.isfinite(np.asarray(T)))


def test_tension_floor_only_below_LT():
    g = tj.fig2_gains()
    qd = jnp.zeros(8)
    above = nondimensional_thrusts(g, jnp.zeros(8), qd, -0.36, 0.0, 10.0, 3500.0)
    below = nondimensional_thrusts(g, jnp.zeros(8), qd, -0.36, 0.0, 10.0, 1000.0)
    assert float(above[2]) == 0.0
    assert float(below[2]) == pytest.approx(3 * 2000.0 / 1000.0)


def test_hard_and_smooth_saturation():
    T = jnp.linspace(-20, 20, 81)
    hard = ThrustLimit()(T, 5.0)
    assert float(jnp.abs(hard).max()) == 5.0
    smooth = ThrustLimit(sharpness=50.0)(T, 5.0)
    assert float(jnp.abs(smooth).max()) <= 5.0 + 1e-12
    # close to the hard clip away from the knee, with a non-zero gradient everywhere
    np.testing.assert_allclose(smooth[jnp.abs(T) > 7], hard[jnp.abs(T) > 7], atol=1e-6)
    np.testing.assert_allclose(smooth[jnp.abs(T) < 3], T[jnp.abs(T) < 3], atol=1e-6)
    g = jax.vmap(jax.grad(lambda x: ThrustLimit(sharpness=50.0)(x, 5.0)))(T)
    assert np.all(np.asarray(g) >= -1e-12) and float(g[40]) == pytest.approx(1.0, abs=1e-9)


def test_generalized_forces_exact_eq8():
    q = jnp.zeros(8).at[1].set(0.2).at[6].set(1e-3).at[7].set(-2e-4)
    T = jnp.array([1.0, 2.0, 3.0])
    S = control_forces(T, q, 4.0)
    cs = 1 + 1e-3 - 2e-4
    np.testing.assert_allclose(S[0], cs * 0.25 * np.cos(0.2))  # S_alpha = (1+C) T~ c(g)
    np.testing.assert_allclose(S[1], -cs * 0.5)  # S_gamma = -(1+C) T~_gamma
    np.testing.assert_allclose(S[6], 0.75)  # S_c1 = T~_c
    np.testing.assert_array_equal(np.asarray(S)[[2, 3, 4, 5, 7]], 0.0)
