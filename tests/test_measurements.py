"""Measurements of the vibration states (Eqs. 19-20), the estimator, and sensor noise."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tether_jax  # noqa: F401  (float64)
from tether_jax import measurements as ms
from tether_jax.model import fig4_gains, nondimensional_thrusts

S2PI = math.sqrt(2.0) * math.pi


def random_states(n, seed=0, amp=0.1):
    """Random (q, q', L, eta') with not-so-small bowing (|delta| up to ~0.9 rad)."""
    rng = np.random.default_rng(seed)
    q = np.empty((n, 8))
    q[:, 0] = math.pi + rng.uniform(-0.5, 0.5, n)
    q[:, 1] = rng.uniform(-0.5, 0.5, n)
    q[:, 2:6] = rng.uniform(-amp, amp, (n, 4))
    q[:, 6] = rng.uniform(1e-3, 1e-2, n)
    q[:, 7] = rng.uniform(-1e-3, 1e-3, n)
    qd = np.empty((n, 8))
    qd[:, :2] = rng.uniform(-0.3, 0.3, (n, 2))
    qd[:, 2:6] = rng.uniform(-amp, amp, (n, 4))
    qd[:, 6:] = rng.uniform(-1e-2, 1e-2, (n, 2))
    L = rng.uniform(250.0, 1e5, n)
    eta_p = rng.uniform(-14.4, -0.1, n)
    return jnp.asarray(q), jnp.asarray(qd), jnp.asarray(L), jnp.asarray(eta_p)


def observable(q):
    """What the sensors can determine: q with C1 <- C1 + C2 and C2 <- 0."""
    return q.at[..., 6].set(q[..., 6] + q[..., 7]).at[..., 7].set(0.0)


def u_of_y(y, x1, x2, L):
    """u = L sum x_i sqrt2 sin(i pi y / L), built from the mode shapes (Eqs. 1a, 2a)."""
    xi = y / L
    return L * math.sqrt(2.0) * (x1 * np.sin(np.pi * xi) + x2 * np.sin(2.0 * np.pi * xi))


def test_layout():
    assert ms.N_CHANNELS == len(ms.CHANNELS) == 14
    assert ms.CHANNELS[ms.RANGE] == "R_s" and ms.CHANNELS[ms.RANGE_P] == "R_s_p"
    for i in range(ms.N_VALUES):  # each rate sits N_VALUES after its value
        assert ms.CHANNELS[i + ms.N_VALUES] == ms.CHANNELS[i] + "_p" or i == ms.PITCH


def test_end_slopes_match_finite_differences_of_mode_shapes():
    rng = np.random.default_rng(1)
    L = 3000.0
    h = 1e-3 * L
    c = np.array([-25.0, 48.0, -36.0, 16.0, -3.0]) / 12.0  # 4th-order one-sided stencil
    for _ in range(10):
        x1, x2 = rng.uniform(-0.2, 0.2, 2)
        fwd = np.dot(c, u_of_y(np.arange(5) * h, x1, x2, L)) / h  # inside [0, L]
        bwd = -np.dot(c, u_of_y(L - np.arange(5) * h, x1, x2, L)) / h
        s0, sL = ms.end_slopes(x1, x2)
        scale = abs(x1) + abs(x2)
        np.testing.assert_allclose(float(s0), fwd, rtol=0, atol=1e-8 * scale)
        np.testing.assert_allclose(float(sL), bwd, rtol=0, atol=1e-8 * scale)
        np.testing.assert_allclose(float(s0), S2PI * (x1 + 2 * x2), rtol=1e-15)
        np.testing.assert_allclose(float(sL), S2PI * (-x1 + 2 * x2), rtol=1e-15)
        # Eq. 19: tan d1 = u_,y(0), tan(pi - d2) = u_,y(L)
        d1, d2 = ms.bowing_angles(x1, x2)
        np.testing.assert_allclose(np.tan(float(d1)), fwd, atol=1e-8 * scale)
        np.testing.assert_allclose(np.tan(np.pi - float(d2)), bwd, atol=1e-8 * scale)
    # symmetric bow -> two equal positive angles; antisymmetric -> opposite angles
    d1, d2 = ms.bowing_angles(0.05, 0.0)
    assert float(d1) > 0 and float(d1) == pytest.approx(float(d2), rel=1e-15)
    d1, d2 = ms.bowing_angles(0.0, 0.05)
    assert float(d1) > 0 and float(d1) == pytest.approx(-float(d2), rel=1e-15)


def test_round_trip_recovers_observables_at_large_angles():
    q, qd, L, eta_p = random_states(64)
    s = jax.vmap(ms.sensor_values)(q, qd, L, eta_p)
    d = np.asarray(s[:, :4])
    assert np.max(np.abs(d)) > 0.7  # genuinely beyond the small-angle regime
    q_hat, qd_hat = jax.vmap(ms.estimate)(s, L, eta_p)
    q_obs, qd_obs = observable(q), observable(qd)
    # elastic amplitudes and C1 + C2: relative 1e-12 (tiny atol for sums that cancel)
    np.testing.assert_allclose(q_hat[:, 2:7], q_obs[:, 2:7], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(q_hat[:, :2], q_obs[:, :2], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(qd_hat[:, :6], qd_obs[:, :6], rtol=1e-12, atol=1e-15)
    # (C1+C2)' = R_s'/L - eta' R_s/L cancels the O(eta') reel term: atol 1e-14 * |eta'|
    np.testing.assert_allclose(qd_hat[:, 6], qd_obs[:, 6], rtol=1e-12, atol=1e-14 * 15)
    assert np.all(q_hat[:, 7] == 0.0) and np.all(qd_hat[:, 7] == 0.0)
    # channels themselves: range and range rate
    cs, dcs = q[:, 6] + q[:, 7], qd[:, 6] + qd[:, 7]
    np.testing.assert_allclose(s[:, ms.RANGE], L * (1 + cs), rtol=1e-15)
    np.testing.assert_allclose(s[:, ms.RANGE_P], L * (eta_p * (1 + cs) + dcs), rtol=1e-14)
    np.testing.assert_allclose(s[:, ms.PITCH], q[:, 0] - np.pi, atol=1e-15)


def test_angle_rates_are_theta_derivatives_of_angles():
    q, qd, L, eta_p = random_states(4, seed=3)

    def values(th, q0, qd0, L0, ep):
        # value channels along q(theta) = q0 + theta q0', L(theta) = L0 exp(eta' theta)
        return ms.sensor_values(q0 + th * qd0, qd0, L0 * jnp.exp(ep * th), ep)[: ms.N_VALUES]

    rates = jax.jit(jax.vmap(jax.jacfwd(values), in_axes=(None, 0, 0, 0, 0)))(0.0, q, qd, L, eta_p)
    s = jax.vmap(ms.sensor_values)(q, qd, L, eta_p)
    np.testing.assert_allclose(s[:, ms.N_VALUES :], rates, rtol=1e-12, atol=1e-12)


def test_noise_free_estimate_jacobian_is_the_observability_projection():
    q, qd, L, eta_p = random_states(3, seed=4)
    P = np.eye(8)
    P[6, 7], P[7, 7] = 1.0, 0.0  # C1_hat = C1 + C2, C2_hat = 0
    f = lambda a, b, ll, ep: ms.measured_state(a, b, ll, ep, 0.0)  # noqa: E731
    jac = jax.jit(jax.jacfwd(f, argnums=(0, 1)))
    for i in range(3):
        (dq_q, dq_qd), (dqd_q, dqd_qd) = jac(q[i], qd[i], L[i], eta_p[i])
        np.testing.assert_allclose(dq_q, P, atol=1e-12)
        np.testing.assert_allclose(dqd_qd, P, atol=1e-12)
        np.testing.assert_allclose(dq_qd, 0.0, atol=1e-12)
        np.testing.assert_allclose(dqd_q, 0.0, atol=1e-12)


def test_eq20_small_angle_form_error_is_cubic():
    rng = np.random.default_rng(5)
    x0 = rng.uniform(-0.1, 0.1, 2)
    eps = np.logspace(-3, -1, 9)
    err, pred = [], []
    for e in eps:
        x1, x2 = e * x0
        d1, d2 = ms.bowing_angles(x1, x2)
        y1, y2 = ms.amplitudes_small_angle(d1, d2)
        z1, z2 = ms.amplitudes_from_angles(d1, d2)
        assert abs(float(z1) - x1) < 1e-15 and abs(float(z2) - x2) < 1e-15
        err.append(abs(float(y1) - x1))
        # leading term: x1 - y1 = [(tan d1 - d1) + (tan d2 - d2)] / (2 sqrt2 pi), tan d - d ~ d^3/3
        pred.append(abs(float(d1) ** 3 + float(d2) ** 3) / (3 * 2 * S2PI))
    err, pred = np.array(err), np.array(pred)
    slope = np.polyfit(np.log(eps), np.log(err), 1)[0]
    assert slope == pytest.approx(3.0, abs=0.02)  # O(d^3) absolute, O(d^2) relative
    rel_slope = np.polyfit(np.log(eps), np.log(err / (eps * np.abs(x0[0]))), 1)[0]
    assert rel_slope == pytest.approx(2.0, abs=0.02)
    np.testing.assert_allclose(err[:3], pred[:3], rtol=1e-3)


def _noise_model(seed=7):
    std = np.logspace(-5, 1, ms.N_CHANNELS)
    bias = np.linspace(-1.0, 1.0, ms.N_CHANNELS) * std
    return ms.SensorNoise(std, bias, seed=seed, bandwidth=20.0, n_modes=32), std, bias


def test_noise_mean_and_std_over_long_window():
    noise, std, bias = _noise_model()
    theta_max = 1000.0
    theta = jnp.arange(0.0, theta_max, 0.05)  # 0.05 << pi / bandwidth = 0.157
    n = np.asarray(jax.vmap(noise.noise)(theta))
    # independent samples in the window: theta_max * (band width) / pi
    n_eff = theta_max * (20.0 - 2.0) / math.pi
    mean_err = np.abs(n.mean(axis=0) - bias) / std
    assert np.all(mean_err < 5 / math.sqrt(n_eff)), mean_err
    np.testing.assert_allclose(n.std(axis=0), std, rtol=5 / math.sqrt(2 * n_eff))
    # the multisine's variance is exact for long windows, much tighter than the bound above
    np.testing.assert_allclose(n.std(axis=0), std, rtol=1e-2)
    assert np.all(noise.omega >= 2.0) and np.all(noise.omega <= 20.0)


def test_noise_is_reproducible_and_seed_dependent():
    a, std, _ = _noise_model(seed=7)
    b, _, _ = _noise_model(seed=7)
    c, _, _ = _noise_model(seed=8)
    theta = jnp.linspace(0.0, 50.0, 501)
    na, nb, nc = (np.asarray(jax.vmap(m.noise)(theta)) for m in (a, b, c))
    np.testing.assert_array_equal(na, nb)
    assert np.all(np.max(np.abs(na - nc), axis=0) > 0.5 * std)
    # a PRNG key works as the seed, and equals the int seed it came from
    k = ms.SensorNoise(std, seed=jax.random.PRNGKey(7), bandwidth=20.0)
    np.testing.assert_array_equal(k.phase, a.phase)
    kt = ms.SensorNoise(std, seed=jax.random.key(7), bandwidth=20.0)
    np.testing.assert_array_equal(kt.phase, a.phase)


def test_noise_is_smooth():
    noise, std, _ = _noise_model()
    dn = jax.vmap(jax.jacfwd(noise.noise))(jnp.linspace(0.0, 10.0, 101))
    # |d noise/d theta| <= std sqrt(2 M) * bandwidth (each cosine's slope <= omega)
    assert np.all(np.isfinite(dn))
    assert np.all(np.abs(dn) <= std * math.sqrt(2 * 32) * 20.0 + 1e-300)


def test_jit_vmap_match_loop_and_grad_is_finite():
    q, qd, L, eta_p = random_states(4, seed=9)
    noise, _, _ = _noise_model()
    theta = jnp.linspace(0.0, 3.0, 4)
    f = jax.jit(ms.measured_state)
    batched = jax.jit(jax.vmap(ms.measured_state, in_axes=(0, 0, 0, 0, 0, None)))
    qb, qdb = batched(q, qd, L, eta_p, theta, noise)
    for i in range(4):
        qi, qdi = ms.measured_state(q[i], qd[i], L[i], eta_p[i], theta[i], noise)
        qj, qdj = f(q[i], qd[i], L[i], eta_p[i], theta[i], noise)
        # compiled vs eager may round differently; (C1+C2)' cancels an O(eta') term
        np.testing.assert_allclose(qb[i], qi, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(qdb[i], qdi, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(qj, qi, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(qdj, qdi, rtol=1e-13, atol=1e-14)
    s = jax.jit(jax.vmap(ms.sensor_values))(q, qd, L, eta_p)
    np.testing.assert_allclose(s[2], ms.sensor_values(q[2], qd[2], L[2], eta_p[2]), rtol=1e-15)

    # a batch of seeds, built under jit + vmap (every leaf is an array)
    seeds = jnp.arange(3)
    models = jax.jit(jax.vmap(lambda k: ms.SensorNoise(1.0, seed=k, bandwidth=20.0)))(seeds)
    nb = jax.vmap(lambda m: m.noise(1.234))(models)
    for j in range(3):
        one = ms.SensorNoise(1.0, seed=j, bandwidth=20.0).noise(1.234)
        np.testing.assert_allclose(nb[j], one, rtol=0, atol=1e-13)  # sigma = 1

    def loss(qq):
        a, b = ms.measured_state(qq, qd[0], L[0], eta_p[0], 0.7, noise)
        return jnp.sum(a**2) + jnp.sum(b**2)

    g = jax.jit(jax.grad(loss))(q[0])
    assert g.shape == (8,) and np.all(np.isfinite(g)) and np.any(g != 0.0)


def test_estimate_feeds_the_control_laws():
    """Noise-free estimates give the same thrusts as the true state (Eqs. 13, 15, 16)."""
    q, qd, L, eta_p = random_states(5, seed=11, amp=0.02)
    gains = fig4_gains()
    for i in range(5):
        qh, qdh = ms.measured_state(q[i], qd[i], L[i], eta_p[i], 0.0)
        args = (eta_p[i], 0.1, 20.0, L[i])
        np.testing.assert_allclose(
            nondimensional_thrusts(gains, qh, qdh, *args),
            nondimensional_thrusts(gains, q[i], qd[i], *args),
            rtol=1e-12,
            atol=1e-13,
        )
