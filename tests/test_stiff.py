"""The stiff longitudinal mode (issue 7): Kelvin-Voigt damping and the quasi-static C2 model.

Provenance of the reference values: the full model (tests/conftest.py session fixtures,
default solver) and the frozen-coefficient linearization of A1-A8 (`linear.linearize`).
The tolerances on the quasi-static model are its measured accuracy (benchmarks/stiff.py,
docs/performance.md), with a margin.
"""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tether_jax as tj
from tether_jax import linear, model
from tether_jax.model import NDGroups, _equations, nd_groups

P = tj.paper_params()
QS = tj.ModelOptions(longitudinal="quasi_static")


def _ctx(L, eta_p=0.0, F=0.0):
    nd = nd_groups(P, L, P.orbit_rate, F, 1.0)
    return model.Context(None, jnp.asarray(L), nd, jnp.asarray(eta_p), jnp.asarray(1.0))


# ---- Kelvin-Voigt -------------------------------------------------------------------------


@pytest.mark.parametrize("L", [100e3, 3e3, 250.0])
def test_strain_energy_forces_are_the_elastic_terms_of_A3_A8(L):
    """int eps d eps/dq (the form the damping uses) reproduces every W2 / omega_c^2 term of
    the residual to rounding: the damping is consistent with the elasticity."""
    nd = nd_groups(P, L, P.orbit_rate)
    nd0 = NDGroups(nd.nu, 0.0 * nd.omega_c2, 0.0 * nd.Omega2, nd.F, nd.G)
    rng = np.random.default_rng(int(L))
    z = jnp.zeros(8)
    for _ in range(3):
        q = jnp.asarray(rng.normal(size=8) * [1, 0.1, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-4])
        r = lambda g: model.residual(z, 0.0, q, z, 0.0, g, z, tj.ModelOptions())  # noqa: E731
        elastic = r(nd) - r(nd0)
        from_energy = model.strain_forces(q, model.strain_field(q, _equations._KV_XI), nd)
        np.testing.assert_allclose(from_energy, elastic, rtol=0, atol=1e-12 * np.abs(elastic).max())


def _modal_energy_decay(kelvin_voigt: bool, tau=0.5, L=100e3, n_rad=2.0):
    """Free, fixed-length, uncontrolled tether with its slow longitudinal mode excited:
    fitted d ln E / d theta of the (C1, C2) block energy, and tau thetadot omega_s^2."""
    p = tj.paper_params(L_initial=L, L_final=0.5 * L, kv_retardation_time=tau)
    sys_ = linear.fixed_length_system(p, tj.ModelOptions(kelvin_voigt=kelvin_voigt))
    nd = linear.circular_groups(p, L)
    q_eq = jnp.asarray(linear.nominal_state(*linear.equilibrium_from_groups(nd)))
    ctx = model.Context(None, jnp.asarray(L), nd, jnp.asarray(0.0), jnp.asarray(1.0))
    M, _, K, _ = model.longitudinal_block(ctx)
    M, K = np.asarray(M, float), np.asarray(K, float)
    w2, vecs = np.linalg.eig(np.linalg.solve(M, K))
    i = int(np.argmin(w2.real))
    phi = vecs[:, i].real / vecs[0, i].real
    y0 = model.initial_state(q_eq.at[6:8].add(1e-6 * jnp.asarray(phi)))
    ts = jnp.linspace(0.0, n_rad, 801)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(model.vector_field),
        diffrax.Dopri8(),
        0.0,
        n_rad,
        1e-3,
        y0,
        args=sys_,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-14),
        max_steps=100_000,
    )
    dc = np.asarray(sol.ys[:, 6:8]) - np.asarray(q_eq[6:8])
    dcd = np.asarray(sol.ys[:, 14:16])
    E = 0.5 * np.einsum("ni,ij,nj->n", dcd, M, dcd) + 0.5 * np.einsum("ni,ij,nj->n", dc, K, dc)
    slope = np.polyfit(np.asarray(ts), np.log(E), 1)[0]
    predicted = tau * P.orbit_rate * w2[i].real  # tau thetadot omega^2 per rad
    return slope, predicted, float(np.sqrt(w2[i].real))


def test_kelvin_voigt_energy_decays_at_the_loss_factor_rate():
    """Energy decays as exp(-tau omega_t^2 t), i.e. loses 2 pi eta per cycle with the loss
    factor eta = omega_t tau; without damping it is conserved."""
    slope, predicted, omega = _modal_energy_decay(True)
    assert predicted > 0.3  # a decay that is measurable over the window
    assert slope == pytest.approx(-predicted, rel=0.02)
    per_cycle = -slope * 2 * np.pi / omega  # relative energy loss per cycle
    eta = omega * P.orbit_rate * 0.5  # omega_t tau
    assert per_cycle == pytest.approx(2 * np.pi * eta, rel=0.02)
    slope0, _, _ = _modal_energy_decay(False)
    assert abs(slope0) < 0.01 * predicted


def test_kelvin_voigt_is_off_by_default_and_validated():
    assert not tj.ModelOptions().kelvin_voigt
    with pytest.raises(ValueError, match="kv_retardation_time"):
        tj.paper_params(kv_retardation_time=-1.0)
    assert model.retardation_time(1e-3, 1.0) == pytest.approx(P.kv_retardation_time)
    assert model.retardation_time(0.02, 5.0) == pytest.approx(0.02 / (10 * np.pi))


# ---- the fast mode ------------------------------------------------------------------------


@pytest.mark.parametrize("L", [100e3, 10e3, 250.0])
def test_longitudinal_block_matches_the_residual(L):
    """The hand-written (M, D, K) of the C block are the residual's derivatives, in the
    symmetric rows (A7, A7 - nu A8)."""
    ep, F = -0.36, 0.03
    nd = nd_groups(P, L, P.orbit_rate, F, 1.0)
    q = jnp.asarray(linear.nominal_state(*linear.equilibrium_from_groups(nd)))
    z = jnp.zeros(8)

    def rows(qdd, qd, qq):
        r = model.residual(qdd, 0.0, qq, qd, ep, nd, z, tj.ModelOptions())
        return jnp.stack([r[6], r[6] - nd.nu * r[7]])

    Mr, Dr, Kr = jax.jacfwd(rows, argnums=(0, 1, 2))(z, z, q)
    M, D, K, _ = model.longitudinal_block(_ctx(L, ep, F))
    for got, want in ((M, Mr), (D, Dr), (K, Kr)):
        want = np.asarray(want)[:, 6:8]
        np.testing.assert_allclose(np.asarray(got, float), want, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("L", [30e3, 3e3])
@pytest.mark.parametrize("controlled", [False, True])
def test_fast_mode_matches_the_linearized_eigenvalue(L, controlled):
    """omega and the modal growth rate -(d + control damping) / 2m of `fast_mode` equal the
    fastest eigenvalue of the frozen linearization (uncontrolled, and closed by the Fig. 2
    laws, whose C thruster sees the mode through s = phi1 + 1)."""
    gains = tj.fig2_gains() if controlled else None
    lin = linear.linearize(P, L, eta_p=-0.36, gains=gains)
    ev = np.linalg.eigvals(np.asarray(lin.A))
    lam = ev[np.argmax(ev.imag)]
    omega, s, m, d = model.fast_mode(_ctx(L, -0.36), 0.0)
    ctrl = (
        1.0 * np.sqrt(float(linear.circular_groups(P, L).omega_c2)) * s**2 / m
        if controlled
        else 0.0
    )
    assert float(omega) == pytest.approx(lam.imag, rel=5e-4)  # damped: omega_d < omega
    assert -0.5 * float(d / m + ctrl) == pytest.approx(lam.real, abs=0.01)


def test_frequency_ratio_and_option_validation():
    sc = tj.get_scenario("fig2")
    sys_ = model.System(P, sc.control, sc.schedule, sc.options)
    y = model.initial_state(sc.q0)
    r100 = float(model.frequency_ratio(sys_, 0.0, y))
    nf = linear.natural_frequencies(P, 100e3)
    assert r100 == pytest.approx(nf["longitudinal_2"] / nf["longitudinal_1"], rel=1e-2)
    with pytest.raises(ValueError, match="longitudinal"):
        tj.ModelOptions(longitudinal="averaged")
    with pytest.raises(ValueError, match="quasi_static_ratio"):
        tj.ModelOptions(longitudinal="quasi_static", quasi_static_ratio=-1.0)


# ---- the quasi-static model against the full one -----------------------------------------


@pytest.fixture(scope="module")
def fig4_qs():
    return tj.simulate(P, tj.scenarios.fig4(options=QS))


@pytest.mark.slow
def test_quasi_static_fig4_matches_full(fig4_qs, fig4_result):
    full, qs = fig4_result.summary, fig4_qs.summary
    assert int(fig4_qs.status) == tj.Status.REACHED_FINAL_LENGTH
    for k in ("impulse_total_Ns", "impulse_alpha_Ns", "impulse_gamma_Ns", "impulse_c_Ns"):
        assert float(qs[k]) == pytest.approx(float(full[k]), rel=0.01), k
    assert float(qs["retrieval_time_s"]) == pytest.approx(float(full["retrieval_time_s"]), rel=1e-3)
    assert float(qs["min_tension_below_3km_N"]) == pytest.approx(
        float(full["min_tension_below_3km_N"]), rel=0.05
    )
    assert int(fig4_qs.stats["num_steps"]) < 0.5 * int(fig4_result.stats["num_steps"])


@pytest.mark.slow
def test_quasi_static_fig2_matches_full_at_a_tenth_of_the_steps(fig2_result):
    """Fig. 2 (the initial C2 off equilibrium: the fast mode rides to the end): impulse and
    mean tension within 0.5 %, the tension envelope within 5 % of the mean tension (the
    averaged swing is ~4 % large, docs/performance.md), < 1/10 of the steps."""
    qs = tj.simulate(P, tj.scenarios.fig2(options=QS))
    full, s = fig2_result.summary, qs.summary
    assert int(qs.status) == tj.Status.REACHED_FINAL_LENGTH
    for k in ("impulse_total_Ns", "impulse_alpha_Ns", "impulse_c_Ns"):
        assert float(s[k]) == pytest.approx(float(full[k]), rel=0.005), k
    mean = float(full["mean_tension_below_3km_N"])
    assert float(s["mean_tension_below_3km_N"]) == pytest.approx(mean, rel=0.005)
    assert abs(float(s["min_tension_below_3km_N"]) - float(full["min_tension_below_3km_N"])) < (
        0.05 * mean
    )
    assert abs(float(s["max_tension_below_3km_N"]) - float(full["max_tension_below_3km_N"])) < (
        0.05 * mean
    )
    assert int(qs.stats["num_steps"]) < 0.1 * int(fig2_result.stats["num_steps"])
    assert 5e3 < float(s["handover_length_m"]) < 20e3
    h = qs.history
    swing = np.asarray(h["tension_swing_subsatellite"])
    L = np.asarray(h["L"])
    ok = np.isfinite(L)
    assert np.all(swing[ok & (L > float(s["handover_length_m"]) + 1.0)] == 0.0)  # full phase
    assert np.all(swing[ok & (L < 5e3)] > 0.1)  # the fast mode's swing, averaged


@pytest.mark.slow
def test_quasi_static_batch_equals_single_runs(fig4_qs):
    """vmap over a batch (two subsatellite masses) equals the runs one by one.

    As in test_simulation.test_vmap_batch_equals_python_loop: vmap compiles different
    fused kernels, rounding differs at 1e-16 and the adaptive step sequences drift apart,
    so agreement is to the solver tolerance (measured 3e-6 on the impulse); the two
    masses themselves differ by ~1e-2.  The minimum tension is looser: the quasi-static
    model's monitors sample step ends only, so a shifted step sequence moves the sampled
    minimum by more than the solver tolerance (measured 2.2e-5 on a CI machine, 1e-6 here).
    """
    sc = tj.scenarios.fig4(options=QS)
    ps = [P, tj.paper_params(m_s=180.0)]
    batch = tj.simulate_batch(tj.stack(ps), sc)
    single = tj.simulate(ps[1], sc)
    assert np.all(np.asarray(batch.status) == tj.Status.REACHED_FINAL_LENGTH)
    rtol = {"impulse_total_Ns": 2e-5, "min_tension_N": 2e-4, "retrieval_time_s": 2e-5}
    for k, tol in rtol.items():
        np.testing.assert_allclose(
            float(batch.summary[k][0]), float(fig4_qs.summary[k]), rtol=tol, err_msg=k
        )
        np.testing.assert_allclose(
            float(batch.summary[k][1]), float(single.summary[k]), rtol=tol, err_msg=k
        )
    a, b = (float(batch.summary["impulse_total_Ns"][i]) for i in (0, 1))
    assert abs(a - b) / a > 1e-3  # the members really differ
