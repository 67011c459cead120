"""Vector field: jit / vmap / Python-loop agreement, gradients vs finite differences,
the unrolled elimination, and the printed-vs-corrected switches."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tether_jax as tj
from tether_jax import model
from tether_jax.model import System, initial_state, nd_groups, vector_field


def _system(paper, options=None):
    sc = tj.get_scenario("fig2", options=options)
    return System(paper, sc.control, sc.schedule, sc.options), sc


def _random_states(sc, n, seed=0, scale=1.0):
    rng = np.random.default_rng(seed)
    y0 = np.asarray(initial_state(sc.q0))
    ys = np.repeat(y0[None], n, axis=0)
    ys[:, :8] += scale * rng.normal(size=(n, 8)) * np.array([0.1, 0.05] + [1e-4] * 4 + [1e-4] * 2)
    ys[:, 8:16] = scale * rng.normal(size=(n, 8)) * np.array([0.1, 0.05] + [1e-3] * 4 + [1e-3] * 2)
    ys[:, 16] = rng.uniform(np.log(0.0025), 0.0, size=n)  # eta over the whole retrieval
    return jnp.asarray(ys), jnp.asarray(rng.uniform(0, 20, size=n))


@pytest.fixture(scope="module")
def setup(paper):
    sys_, sc = _system(paper)
    ys, thetas = _random_states(sc, 16)
    return sys_, sc, ys, thetas


def test_jit_vmap_match_python_loop(setup):
    sys_, _, ys, thetas = setup
    loop = np.stack([np.asarray(vector_field(t, y, sys_)) for t, y in zip(thetas, ys, strict=True)])
    jitted = jax.jit(vector_field)
    jit_loop = np.stack([np.asarray(jitted(t, y, sys_)) for t, y in zip(thetas, ys, strict=True)])
    batched = np.asarray(jax.jit(jax.vmap(vector_field, in_axes=(0, 0, None)))(thetas, ys, sys_))
    # identical operations; XLA fusion may reorder float ops: a few ulp of the largest entry
    np.testing.assert_allclose(jit_loop, loop, rtol=1e-12, atol=1e-12 * np.abs(loop).max())
    np.testing.assert_allclose(batched, loop, rtol=1e-12, atol=1e-12 * np.abs(loop).max())


def test_unrolled_solve_matches_lapack(setup, paper):
    sys_, sc, ys, thetas = setup
    q, qd = ys[0, :8], ys[0, 8:16]
    nd = nd_groups(paper, 3000.0, paper.orbit_rate)

    def r(qdd):
        return model.residual(qdd, 0.0, q, qd, -0.36, nd, jnp.zeros(8), sc.options)

    M, r0 = model.mass_and_bias(r)
    x = model.solve_unrolled(M, -r0)
    np.testing.assert_allclose(x, np.linalg.solve(np.asarray(M), -np.asarray(r0)), rtol=1e-10)
    # and the solution really zeroes the (affine) residual
    np.testing.assert_allclose(r(x), 0.0, atol=1e-9 * float(jnp.abs(r0).max()))


def test_residual_is_affine_in_accelerations(setup, paper):
    _, sc, ys, _ = setup
    q, qd = ys[1, :8], ys[1, 8:16]
    nd = nd_groups(paper, 20e3, paper.orbit_rate)
    rng = np.random.default_rng(1)
    a, b = jnp.asarray(rng.normal(size=8)), jnp.asarray(rng.normal(size=8))

    def r(x):
        return model.residual(x, 0.3, q, qd, -0.36, nd, jnp.zeros(8), sc.options)

    # r(a + b) - r(a) - r(b) + r(0) = 0 for an affine map
    np.testing.assert_allclose(r(a + b) - r(a) - r(b) + r(jnp.zeros(8)), 0.0, atol=1e-9)


def test_grad_of_vector_field_matches_central_differences(setup):
    sys_, _, ys, thetas = setup
    y, th = ys[2], thetas[2]
    w = jnp.asarray(np.random.default_rng(2).normal(size=y.shape[0]))

    def scalar(x):
        return jnp.dot(w, vector_field(th, x, sys_))

    g = jax.grad(scalar)(y)
    # central differences, step scaled to each component (the state spans 1e-4 .. 3)
    h = 1e-6 * np.maximum(np.abs(np.asarray(y)), 1e-4)
    fd = np.array(
        [
            (scalar(y.at[i].add(h[i])) - scalar(y.at[i].add(-h[i]))) / (2 * h[i])
            for i in range(8 + 8 + 1)
        ]
    )
    # O(h^2) truncation + cancellation: 1e-5 relative to the gradient's scale
    np.testing.assert_allclose(np.asarray(g[:17]), fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())


def test_printed_equations_differ_only_through_the_errata(setup, paper):
    _, sc, ys, _ = setup
    nd = nd_groups(paper, 20e3, paper.orbit_rate)
    rng = np.random.default_rng(4)
    qdd = jnp.asarray(rng.normal(size=8))
    q, qd = ys[3, :8], ys[3, 8:16]

    def rows(opt, eta_pp):
        return np.asarray(model.residual(qdd, eta_pp, q, qd, -0.36, nd, jnp.zeros(8), opt))

    corrected, printed = tj.ModelOptions(), tj.ModelOptions.printed()
    r_c, r_p = rows(corrected, 0.1), rows(printed, 0.1)
    # A1 (alpha), A2 (gamma) and A7 (C1) carry no errata: bit-identical
    np.testing.assert_array_equal(r_c[[0, 1, 6]], r_p[[0, 1, 6]])
    # A3-A6 differ (8/3 coupling, C2 cross stiffness, ...), A8 through its 1/4 vs 1/2
    assert np.all(np.abs(r_c[2:6] - r_p[2:6]) > 1e-12)
    # the A8 difference is exactly (1/2 - 1/4)(eta'' + eta'^2 - F eta') with F = 0 here
    assert r_p[7] - r_c[7] == pytest.approx(0.25 * (0.1 + 0.36**2), rel=1e-10)


def test_end_strains_match_strain_field():
    # eps(xi) = C1 + 3 C2 xi^2 + (U_xi^2 + W_xi^2)/2 evaluated directly
    rng = np.random.default_rng(3)
    q = rng.normal(size=8) * 1e-3
    eps0, eps1 = model.end_strains(jnp.asarray(q))
    a1, a2, b1, b2, c1, c2 = q[2:]

    def eps(xi):
        ux = np.sqrt(2) * np.pi * (a1 * np.cos(np.pi * xi) + 2 * a2 * np.cos(2 * np.pi * xi))
        wx = np.sqrt(2) * np.pi * (b1 * np.cos(np.pi * xi) + 2 * b2 * np.cos(2 * np.pi * xi))
        return c1 + 3 * c2 * xi**2 + 0.5 * (ux**2 + wx**2)

    assert float(eps0) == pytest.approx(eps(0.0), rel=1e-12)
    assert float(eps1) == pytest.approx(eps(1.0), rel=1e-12)


# ---- the structured acceleration solve ------------------------------------------------


def _arrow_states(name, options, n, rng):
    p = tj.paper_params()
    sc = tj.get_scenario(name, options=options)
    sys_ = model.System(p, sc.control, sc.schedule, sc.options)
    for _ in range(n):
        y = np.array(model.initial_state(sc.q0, sc.qd0))
        y[:8] += rng.normal(0, [0.3, 0.1, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-4])
        y[8:16] = rng.normal(0, 0.1, 8)
        y[16] = rng.uniform(np.log(250 / 1e5), np.log(0.9))
        yield sys_, float(rng.uniform(0, 10)), jnp.asarray(y)


@pytest.mark.parametrize(
    "name, options",
    [
        ("fig4", tj.ModelOptions()),
        ("fig4", tj.ModelOptions.printed()),
        ("fig2", tj.ModelOptions(kelvin_voigt=True)),
        ("fig3", tj.ModelOptions(tether_drag=True)),
    ],
)
def test_mass_matrix_is_an_arrow_and_its_solve_is_exact(name, options):
    """The mass matrix of A1-A8 has exactly the arrow structure `ARROW_ROWS` (rigid
    columns dense, unit transverse diagonal, a 2x2 longitudinal block, alpha <-> B and
    gamma <-> A couplings), also with a state-dependent schedule (eta'' through alpha''
    and gamma''); the 4-tangent assembly equals the 8-tangent one, the closed form the
    model solves with (`mass_matrix` plus the schedule's e g^T: `acceleration_system`)
    equals both to rounding, and the Schur solve the dense LAPACK one."""
    from tether_jax.model import _linalg as la

    rng = np.random.default_rng(3)
    mask = np.zeros((8, 8), bool)
    for c, rows in enumerate(la.ARROW_ROWS):
        mask[list(rows), c] = True
    for sys_, th, y in _arrow_states(name, options, 8, rng):
        q, qd, eta = model.unpack(y)
        ctx = model.context(sys_, th, q, qd, eta)
        forces = jnp.asarray(rng.normal(0, 1e-3, 8))
        r = model.acceleration_residual(sys_, th, q, qd, eta, ctx, forces)
        M, r0 = la.mass_and_bias(r)
        Ma, r0a = la.mass_and_bias_arrow(r)
        M = np.asarray(M)
        assert np.all(M[~mask] == 0.0)
        np.testing.assert_array_equal(np.asarray(Ma), M)
        np.testing.assert_array_equal(np.asarray(r0a), np.asarray(r0))
        entries, r0c = model.acceleration_system(sys_, th, q, qd, eta, ctx, forces)
        Mc = model.acceleration_matrix(sys_, th, q, qd, eta, ctx)
        zeros = np.array([[isinstance(x, float) and x == 0.0 for x in row] for row in entries])
        assert np.all(zeros[~mask])  # structural zeros outside the arrow: skipped by the solve
        assert np.all(np.asarray(Mc)[~mask] == 0.0)
        np.testing.assert_allclose(np.asarray(Mc), M, rtol=1e-14, atol=1e-15 * np.max(np.abs(M)))
        np.testing.assert_allclose(np.asarray(r0c), np.asarray(r0), rtol=1e-15, atol=0.0)
        x_ref = np.linalg.solve(M, -np.asarray(r0))
        x = np.asarray(la.solve_arrow(Ma, -r0a))
        np.testing.assert_allclose(x, x_ref, rtol=1e-11, atol=1e-12 * np.max(np.abs(x_ref)))
        xc = np.asarray(la.solve_arrow_entries(entries, -r0c))
        np.testing.assert_allclose(xc, x_ref, rtol=1e-11, atol=1e-12 * np.max(np.abs(x_ref)))
        xl = np.asarray(la.lu_solve_unrolled(la.lu_unrolled(entries), -r0c))  # zeros skipped
        np.testing.assert_allclose(xl, x_ref, rtol=1e-11, atol=1e-12 * np.max(np.abs(x_ref)))
