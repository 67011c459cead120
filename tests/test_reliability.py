"""Issue 16: rare-failure probabilities by FORM, importance and subset simulation.

The transforms to standard-normal space against SciPy's laws, the spec's importance
table, FORM on analytic limit states with known design points, the estimators
(importance sampling, subset simulation) against exact probabilities, and the margin's
gradient through the solve against central differences."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import tether_jax.reliability as rel
import tether_jax.tuning as tu
from tether_jax.sweep import (
    LogNormal,
    Normal,
    SweepSpec,
    SweepSpecError,
    TruncNormal,
    Uniform,
    draw,
    load_spec,
    standard_normal_draws,
)
from tether_jax.sweep.report import wilson

U = np.array([-3.0, -1.0, -0.2, 0.0, 0.7, 1.5, 4.0])

LAWS = [
    (Normal(mean=1.0, std=2.0), stats.norm(1.0, 2.0)),
    (LogNormal(median=190e9, sigma=0.05), stats.lognorm(0.05, scale=190e9)),
    (Uniform(low=-1.0, high=3.0), stats.uniform(-1.0, 4.0)),
    (TruncNormal(mean=170.0, std=5.0, low=150.0, high=190.0), stats.truncnorm(-4, 4, 170, 5)),
    # an interval above the mean: the mirrored branch
    (TruncNormal(mean=0.0, std=1.0, low=1.0, high=3.0), stats.truncnorm(1, 3, 0, 1)),
    (TruncNormal(mean=2.2, std=0.2, low=1.8, high=2.6), stats.truncnorm(-2, 2, 2.2, 0.2)),
]


@pytest.mark.parametrize("law,ref", LAWS, ids=lambda v: getattr(v, "kind", ""))
def test_transform_to_standard_normal_and_back_matches_scipy(law, ref):
    """x = F^-1(Phi(u)) for each law, against SciPy's ppf (an independent
    implementation), and u = Phi^-1(F(x)) back to 1e-9."""
    x = np.asarray(law.from_standard_normal(U))
    np.testing.assert_allclose(x, ref.ppf(stats.norm.cdf(U)), rtol=1e-10, atol=1e-12)
    inner = np.abs(U) <= 3  # Phi(4) rounds too close to 1 for some laws' inverse
    back = np.asarray(law.to_standard_normal(x[inner]))
    np.testing.assert_allclose(back, U[inner], atol=1e-8)
    # the derivative dx/du = phi(u) / f(x) (JAX autodiff against the densities)
    d = np.asarray(jax.vmap(jax.grad(law.from_standard_normal))(jnp.asarray(U[inner])))
    np.testing.assert_allclose(d, stats.norm.pdf(U[inner]) / ref.pdf(x[inner]), rtol=1e-7)


def test_hand_values_of_the_transforms():
    """Values worked out by hand: a normal shifts and scales, a lognormal exponentiates, a
    uniform takes Phi(1) = 0.8413447460685429 of its width."""
    assert float(Normal(mean=1.0, std=2.0).from_standard_normal(1.5)) == pytest.approx(4.0)
    ln = LogNormal(median=2.0, sigma=0.5).from_standard_normal(-1.0)
    assert float(ln) == pytest.approx(2.0 * math.exp(-0.5), rel=1e-15)
    un = Uniform(low=-1.0, high=3.0).from_standard_normal(1.0)
    assert float(un) == pytest.approx(-1.0 + 4.0 * 0.8413447460685429, rel=1e-14)
    tn = TruncNormal(mean=170.0, std=5.0, low=150.0, high=190.0)
    assert float(tn.from_standard_normal(0.0)) == pytest.approx(170.0, abs=1e-9)


FIG4 = "examples/sweeps/fig4-dispersions.toml"


def test_standard_normal_draws_reproduce_the_sweep_draws():
    """Without importance, from_standard_normal(u) of the draws' u is the sweep's draw (to
    rounding): one sample space for sweeps, FORM and importance sampling."""
    spec = load_spec(FIG4)
    idx = np.arange(40)
    x = draw(spec, idx)
    names, u, comp = standard_normal_draws(spec, idx)
    assert names == tuple(spec.dispersions) and not comp.any()
    for i, k in enumerate(names):
        y = np.asarray(spec.dispersions[k].from_standard_normal(u[:, i]))
        np.testing.assert_allclose(y, x[k], rtol=1e-13, atol=1e-18)


def test_importance_table_shifts_the_draws_and_keeps_plain_specs_unchanged():
    spec = load_spec(FIG4)
    # a plain spec's identity is what it was before `importance` existed (stores resume)
    assert "importance" not in spec.to_dict()
    assert spec.spec_hash == "4861591f88efd5e18ddcc8ffa808f2969bc24cbc86b0f88bd0cd3e2a1f85440f"
    imp = {"centers": [{"q0.alpha": 2.0}, {"params.m_s": -1.5}], "weights": [3.0, 1.0]}
    s2 = SweepSpec.from_dict({**spec.to_dict(), "importance": imp})
    assert s2.importance.weights == (0.75, 0.25)
    assert s2.spec_hash != spec.spec_hash
    assert SweepSpec.from_dict(s2.to_dict()).spec_hash == s2.spec_hash  # round trip
    idx = np.arange(2000)
    _, u0, _ = standard_normal_draws(spec, idx)
    names, u, comp = standard_normal_draws(s2, idx)
    shift = np.zeros((2, len(names)))
    shift[0, names.index("q0.alpha")] = 2.0
    shift[1, names.index("params.m_s")] = -1.5
    np.testing.assert_allclose(u - u0, shift[comp], atol=1e-15)
    # component frequencies: binomial(2000, 0.75) within 4 standard deviations
    assert abs(np.mean(comp == 0) - 0.75) < 4 * math.sqrt(0.75 * 0.25 / 2000)
    x = draw(s2, idx[:5])
    a = s2.dispersions["q0.alpha"]
    np.testing.assert_allclose(x["q0.alpha"], np.asarray(a.from_standard_normal(u[:5, 0])))


@pytest.mark.parametrize(
    "bad,match",
    [
        ({"centers": [{"q0.nope": 1.0}]}, "not a random dispersion"),
        ({"centers": []}, "non-empty list"),
        ({"centers": [{"q0.alpha": 1.0}], "weights": [0.0]}, "weight must be > 0"),
        ({"centers": [{"q0.alpha": 1.0}], "weights": [1.0, 2.0]}, "one number per center"),
        ({"centers": [{"q0.alpha": float("nan")}]}, "finite"),
        ({"middle": 1}, "expected the keys"),
    ],
)
def test_invalid_importance_tables_are_refused(bad, match):
    spec = load_spec(FIG4)
    with pytest.raises(SweepSpecError, match=match):
        SweepSpec.from_dict({**spec.to_dict(), "importance": bad})


def test_standard_space_refuses_grid_dispersions():
    spec = load_spec(FIG4)
    d = spec.to_dict()
    d["dispersions"]["params.m_s"] = {"dist": "grid", "values": [160.0, 180.0]}
    with pytest.raises(SweepSpecError, match="is a grid"):
        rel.standard_space(SweepSpec.from_dict(d))


def test_standard_space_applies_modes_and_sets_the_inputs():
    """u = 0 is the median of every input (after its mode), and `apply` sets exactly the
    dispersed fields of (params, scenario)."""
    spec = load_spec(FIG4)
    sp = rel.standard_space(spec)
    v0 = np.asarray(sp.values(np.zeros(sp.dim)))
    med = dict(zip(sp.names, v0, strict=True))
    assert med["q0.alpha"] == pytest.approx(math.pi + math.radians(15.0))  # offset of 0
    assert med["params.youngs_modulus"] == pytest.approx(190e9)
    assert med["params.m_s"] == pytest.approx(170.0)
    u = np.linspace(-1, 1, sp.dim)
    v = np.asarray(sp.values(u))
    np.testing.assert_allclose(np.asarray(sp.coordinates(v)), u, atol=1e-9)
    params, scenario = sp.apply(jnp.asarray(v))
    assert float(params.m_s) == pytest.approx(v[sp.names.index("params.m_s")])
    assert float(scenario.q0[0]) == pytest.approx(v[0])
    assert float(scenario.q0[1]) == pytest.approx(v[1])


# ---- FORM on analytic limit states ---------------------------------------------------


def _batched(g):
    vg = jax.jit(jax.vmap(jax.value_and_grad(g)))
    return lambda u: tuple(np.asarray(a) for a in vg(jnp.asarray(u)))


def test_form_finds_the_design_point_of_a_linear_limit_state():
    """g(u) = beta - a.u/|a|: u* = beta a/|a|, P_FORM = Phi(-beta) exactly; HL-RF lands on
    it in one step from any start."""
    a = jnp.array([1.0, -2.0, 0.5, 3.0])
    beta = 3.2
    fn = _batched(lambda u: beta - jnp.dot(a, u) / jnp.linalg.norm(a))
    starts = np.array([[0.0, 0, 0, 0], [1.0, 1, -1, 0.5], [-2.0, 0, 1, 0]])
    pts = rel.form(fn, starts)
    for p in pts:
        assert p.converged and p.iterations <= 3
        np.testing.assert_allclose(p.u, beta * np.asarray(a) / np.linalg.norm(a), atol=1e-9)
        assert p.beta == pytest.approx(beta, abs=1e-9)
        assert p.p_form == pytest.approx(stats.norm.sf(beta), rel=1e-9)
        np.testing.assert_allclose(np.sum(p.alpha**2), 1.0)
    assert len(rel.distinct_points(pts)) == 1


def test_form_finds_both_design_points_of_a_parabolic_limit_state():
    """g(u) = b - u1 - k u2^2 with b = 3, k = 1/4: min |u| on g = 0 is at u2^2 =
    (b - 1/(2k))/k = 4, u1 = 2, beta = 2 sqrt 2 (by hand), twice (u2 = +-2): two failure
    regions, found from different starts."""
    fn = _batched(lambda u: 3.0 - u[0] - 0.25 * u[1] ** 2)
    starts = np.array([[0.0, 0.3], [0.0, -0.3], [1.0, 2.0], [1.0, -2.0]])
    tight = rel.FormSettings(max_iterations=100, tol_g=1e-12, tol_direction=1e-12)
    pts = rel.form(fn, starts, tight)
    assert all(p.converged for p in pts)
    for p in pts:
        assert p.beta == pytest.approx(2 * math.sqrt(2), abs=1e-6)
        assert abs(p.u[0]) == pytest.approx(2.0, abs=1e-5)
        assert abs(p.u[1]) == pytest.approx(2.0, abs=1e-5)
    groups = rel.distinct_points(pts)
    assert len(groups) == 2 and sorted(len(g) for g in groups) == [2, 2]


def test_form_on_a_smooth_margin_lands_on_the_exact_limit_state():
    """With an exact margin (the hard minimum, not differentiable) FORM works on the smooth
    margin shifted onto the exact one, and renews the shift wherever it converges.  Two
    hand cases: a linear exact margin whose smooth stand-in sits below it by an offset
    that grows along the failure direction (0.1 + 0.01 t^2, t = a.u/|a|: the gradients
    stay parallel, so u* = beta a/|a| exactly), and the parabola above with a constant
    offset (its two design points, (2, +-2), unchanged).  The converged exact margin is
    within tol_g of zero, and the offset renewals are counted."""
    a = jnp.array([1.0, -2.0, 0.5, 3.0])
    beta = 2.5

    def lin_exact(u):
        return beta - jnp.dot(a, u) / jnp.linalg.norm(a)

    def lin_soft(u):
        t = jnp.dot(a, u) / jnp.linalg.norm(a)
        return lin_exact(u) - 0.1 - 0.01 * t**2

    ev = jax.jit(jax.vmap(lin_exact))
    s = rel.FormSettings(max_iterations=40, tol_g=1e-9, tol_direction=1e-12, max_renewals=20)
    pts = rel.form(
        _batched(lin_soft),
        np.array([[0.0, 0, 0, 0], [1.0, 1, -1, 0.5]]),
        s,
        exact=lambda u: np.asarray(ev(jnp.asarray(u))),
    )
    for p in pts:
        assert p.converged and p.on_exact and not p.stop and abs(p.g_exact) <= 1e-9
        np.testing.assert_allclose(p.u, beta * np.asarray(a) / np.linalg.norm(a), atol=1e-8)
        # offset exact - soft at u*: 0.1 + 0.01 beta^2
        assert p.offset == pytest.approx(0.1 + 0.01 * beta**2, abs=1e-8)
        assert p.exact_evaluations >= 2 and p.history[0]["g_exact"] == pytest.approx(
            float(lin_exact(jnp.asarray(p.start))), abs=1e-12
        )

    def par_exact(u):
        return 3.0 - u[0] - 0.25 * u[1] ** 2

    ev2 = jax.jit(jax.vmap(par_exact))
    pts = rel.form(
        _batched(lambda u: par_exact(u) - 0.05),
        np.array([[0.0, 0.3], [0.0, -0.3]]),
        rel.FormSettings(max_iterations=100, tol_g=1e-10, tol_direction=1e-12),
        exact=lambda u: np.asarray(ev2(jnp.asarray(u))),
    )
    for p in pts:
        assert p.converged and p.on_exact and p.renewals == 0 and abs(p.g_exact) <= 1e-10
        assert p.beta == pytest.approx(2 * math.sqrt(2), abs=1e-6)
        np.testing.assert_allclose(np.abs(p.u), [2.0, 2.0], atol=1e-5)
    assert np.sign(pts[0].u[1]) != np.sign(pts[1].u[1])


def test_form_on_a_rough_exact_margin_stops_renewing_and_reports_the_exact_value():
    """A rough exact margin (beta - t + 0.05 sin(50 t), t = a.u/|a|: its limit state
    anywhere within 0.05 of t = beta) beside a smooth stand-in 0.1 below the straight
    line: the offset is renewed max_renewals = 2 times, then the start converges on the
    shifted smooth margin; u* lies along a, within the roughness band, and g_exact is
    the exact margin at u* itself."""
    a = jnp.array([2.0, 1.0, -1.0])
    beta = 1.5

    def t_of(u):
        return jnp.dot(a, u) / jnp.linalg.norm(a)

    ev = jax.jit(jax.vmap(lambda u: beta - t_of(u) + 0.05 * jnp.sin(50.0 * t_of(u))))
    (p,) = rel.form(
        _batched(lambda u: beta - t_of(u) - 0.1),
        np.array([[0.2, -0.1, 0.3]]),
        rel.FormSettings(max_iterations=40, max_renewals=2),
        exact=lambda u: np.asarray(ev(jnp.asarray(u))),
    )
    assert p.converged and not p.stop
    assert p.on_exact or p.renewals == 2
    assert abs(p.beta - beta) <= 0.05 + 1e-3
    np.testing.assert_allclose(p.u / p.beta, np.asarray(a) / np.linalg.norm(a), atol=1e-3)
    assert p.g_exact == pytest.approx(float(ev(jnp.asarray(p.u[None]))[0]), abs=1e-12)
    feet = [h for h in p.history[1:] if "g_exact" in h]
    assert len(feet) == p.renewals + 1 == p.exact_evaluations - 1


def test_form_stops_where_a_margin_levels_off_above_zero():
    """g = 0.2 + exp(-u1) never reaches zero: HL-RF walks outwards; the start stops when its
    accepted point leaves |u| <= max_radius while safe (stop "radius"), unconverged."""
    fn = _batched(lambda u: 0.2 + jnp.exp(-u[0]) + 0.0 * u[1])
    (p,) = rel.form(fn, np.zeros((1, 2)), rel.FormSettings(max_iterations=30, max_radius=2.0))
    assert not p.converged and p.stop == "radius" and p.beta > 2.0 and p.g > 0.2
    (q,) = rel.form(fn, np.zeros((1, 2)), rel.FormSettings(max_iterations=2))
    assert not q.converged and q.stop == "iterations" and q.iterations == 2


def test_form_settings_are_validated():
    with pytest.raises(ValueError, match="max_iterations"):
        rel.FormSettings(max_iterations=0)
    with pytest.raises(ValueError, match="tol_g"):
        rel.FormSettings(tol_g=-1.0)
    with pytest.raises(ValueError, match="max_renewals"):
        rel.FormSettings(max_renewals=-1)
    with pytest.raises(ValueError, match="max_radius"):
        rel.FormSettings(max_radius=0.0)
    with pytest.raises(ValueError, match="not finite at start"):
        rel.form(lambda u: (np.full(len(u), np.nan), np.zeros_like(u)), np.zeros((1, 2)))


# ---- estimators ---------------------------------------------------------------------


def test_monte_carlo_estimate_is_the_fraction_with_the_wilson_interval():
    f = np.zeros(1000, dtype=bool)
    f[:38] = True
    e = rel.monte_carlo(f)
    assert e.p == 0.038 and e.failures == 38 and e.samples == 1000
    assert (e.low, e.high) == pytest.approx(wilson(38, 1000))
    assert e.cov == pytest.approx(math.sqrt(0.962 / 38))


def test_mixture_density_of_one_component_is_the_shifted_normal():
    u = np.random.default_rng(1).standard_normal((20, 3))
    c = np.array([[1.0, -2.0, 0.5]])
    np.testing.assert_allclose(
        rel.log_mixture_pdf(u, c, [1.0]), stats.multivariate_normal(c[0]).logpdf(u), rtol=1e-12
    )
    two = rel.log_mixture_pdf(u, np.vstack([c, -c]), [0.3, 0.7])
    ref = np.log(
        0.3 * stats.multivariate_normal(c[0]).pdf(u) + 0.7 * stats.multivariate_normal(-c[0]).pdf(u)
    )
    np.testing.assert_allclose(two, ref, rtol=1e-12)


def _parabolic_exact(b, k):
    """P(u1 > b - k u2^2) = E[Phi(k u2^2 - b)] by Gauss-Hermite quadrature in u2."""
    x, w = np.polynomial.hermite_e.hermegauss(200)
    return float(np.sum(w * stats.norm.cdf(k * x**2 - b)) / math.sqrt(2 * math.pi))


@pytest.mark.parametrize("b,k", [(3.5, 0.0), (3.0, 0.25), (4.5, 0.1)])
def test_importance_sampling_around_the_design_points_is_unbiased(b, k):
    """Importance sampling centred at the FORM design point(s) of g = b - u1 - k u2^2 (in 4
    dimensions) against the exact probability: within the 95 % interval widened to 3
    standard errors (a fixed seed, so the check is deterministic), with a relative error
    far below what plain Monte Carlo gets from the same 4000 samples."""
    fn = _batched(lambda u: b - u[0] - k * u[1] ** 2)
    starts = np.array([[0.0, 0.5, 0, 0], [0.0, -0.5, 0, 0]])
    pts = rel.form(fn, starts, rel.FormSettings(max_iterations=40))
    groups = rel.distinct_points(pts)
    centers = np.array([pts[g[0]].u for g in groups])
    weights = np.array([pts[g[0]].p_form for g in groups])
    weights /= weights.sum()
    rng = np.random.default_rng(7)
    n = 4000
    comp = rng.choice(len(centers), size=n, p=weights)
    u = rng.standard_normal((n, 4)) + centers[comp]
    failed = fn(u)[0] <= 0
    lr = rel.log_std_normal_pdf(u) - rel.log_mixture_pdf(u, centers, weights)
    e = rel.importance(failed, lr)
    exact = _parabolic_exact(b, k)
    se = e.cov * e.p
    assert abs(e.p - exact) <= 3 * se
    assert e.low <= exact <= e.high or abs(e.p - exact) <= 3 * se
    assert e.cov < 0.1  # plain Monte Carlo: sqrt((1 - P) / (n P)) ~ 0.5 to 3 here
    assert rel.monte_carlo_equivalent(e.p, e.cov) > 10 * n


def test_importance_with_no_failure_gives_a_bound_not_a_zero_interval():
    e = rel.importance(np.zeros(100, dtype=bool), np.full(100, -2.0))
    assert e.p == 0.0 and e.high == pytest.approx(3 / 100 * math.exp(-2.0)) and e.failures == 0


def test_failure_indicator_counts_slack_and_below_floor_and_leaves_the_unknown_out():
    from tether_jax.solve import Status

    st = np.array(
        [
            Status.REACHED_FINAL_LENGTH,
            Status.SLACK,
            Status.REACHED_FINAL_LENGTH,
            Status.SOLVER_FAILURE,
            Status.INVALID_INPUT,
        ]
    )
    failed, definite = rel.failure_indicator(st, np.array([0.5, 0.0, 0.1, np.nan, np.nan]), 0.2)
    assert failed.tolist() == [False, True, True, False, False]
    assert definite.tolist() == [True, True, True, False, False]


# ---- subset simulation ---------------------------------------------------------------


def _linear(beta, dim):
    a = np.arange(1.0, dim + 1.0)
    a /= np.linalg.norm(a)
    return lambda u: beta - np.asarray(u) @ a


@pytest.mark.parametrize("beta", [2.5, 4.0, 5.5])
def test_subset_simulation_of_a_linear_limit_state_is_unbiased_and_its_cov_is_honest(beta):
    """g = beta - a.u (10 inputs): P = Phi(-beta) exactly (6.2e-3, 3.2e-5, 1.9e-8).  Over
    24 seeds the mean estimate lies within 3 standard errors of P (subset simulation's
    bias is O(1/N), far below that at N = 500), the observed spread lies between the
    reported uncorrelated CoV / 1.6 and the conservative one x 1.6, and the 95 % interval
    (from the conservative CoV) covers P in at least 21 of the 24 runs."""
    exact = stats.norm.sf(beta)
    runs = [
        rel.subset_simulation(_linear(beta, 10), 10, rel.SubsetSettings(samples=500, seed=s))
        for s in range(24)
    ]
    p = np.array([r.p for r in runs])
    assert not any(r.bound for r in runs) and all(r.stop == "failure level reached" for r in runs)
    spread = p.std(ddof=1) / exact
    assert abs(p.mean() - exact) <= 3 * spread * exact / math.sqrt(len(p))
    cov = np.mean([r.cov for r in runs])
    cov_c = np.mean([r.cov_conservative for r in runs])
    assert cov / 1.6 <= spread <= 1.6 * cov_c
    assert sum(r.low <= exact <= r.high for r in runs) >= 21
    levels = math.ceil(math.log(exact) / math.log(0.1))  # intermediate levels expected
    assert all(abs(len(r.levels) - (levels - 1)) <= 1 for r in runs)
    n = runs[0].evaluations
    assert n == 500 + len(runs[0].levels) * 450  # N, then N (1 - p0) new states per level
    if beta >= 4:  # rare enough for the levels to pay
        assert rel.monte_carlo_equivalent(exact, runs[0].cov_conservative) > 5 * n


def test_subset_simulation_finds_two_failure_regions():
    """g = min(3.5 - u1, 3.5 + u2): two half-spaces, P = 2 Phi(-3.5) - Phi(-3.5)^2."""
    exact = 2 * stats.norm.sf(3.5) - stats.norm.sf(3.5) ** 2
    r = rel.subset_simulation(
        lambda u: np.minimum(3.5 - u[:, 0], 3.5 + u[:, 1]),
        5,
        rel.SubsetSettings(samples=1000, seed=3),
    )
    assert r.low <= exact <= r.high and abs(r.p / exact - 1) < 3 * r.cov_conservative
    last = np.asarray(r.samples[-1]["u"])
    fail = last[np.asarray(r.samples[-1]["g"]) <= 0]
    assert np.any(fail[:, 0] > 3.5) and np.any(fail[:, 1] < -3.5)  # both regions sampled


def test_subset_simulation_without_failure_bounds_p_by_the_last_level():
    """g = 1 + 0.01 |u|^2 never fails: after max_levels the result is a bound, P(g <= b_K) =
    p0^K exactly by construction, with the chi-square probability of that level
    (P(|u|^2 <= 100 (b_K - 1)), 10 dof) inside its interval, and low = 0."""
    s = rel.SubsetSettings(samples=500, p0=0.1, max_levels=3, seed=1)
    r = rel.subset_simulation(lambda u: 1 + 0.01 * np.sum(u * u, axis=1), 10, s)
    assert r.bound and r.stop == "max_levels reached" and r.low == 0.0
    assert r.p == pytest.approx(1e-3, rel=1e-12)
    assert np.all(np.diff(r.thresholds) < 0) and r.thresholds[-1] > 1
    true_level = stats.chi2.cdf(100 * (r.thresholds[-1] - 1), 10)
    assert true_level <= r.high and r.p / 10 < true_level < 10 * r.p


def test_subset_simulation_resumes_from_a_checkpoint_to_the_same_numbers():
    """The state after level 1 (as `analyze` writes it) resumes to exactly the result of
    the uninterrupted run (each level and step has its own seed stream), without
    re-evaluating the levels already done."""
    g = _linear(3.5, 4)
    s = rel.SubsetSettings(samples=200, p0=0.2, seed=5)
    states = []
    full = rel.subset_simulation(g, 4, s, checkpoint=lambda st: states.append(st))
    calls = []

    def counted(u):
        calls.append(len(u))
        return g(u)

    import json

    state = json.loads(json.dumps(states[0]))  # through JSON, as on disk
    resumed = rel.subset_simulation(counted, 4, s, state=state)
    assert resumed.p == full.p and resumed.thresholds == full.thresholds
    assert sum(calls) == full.evaluations - 200 - 160  # level 0 and level 1 not re-run
    with pytest.raises(ValueError, match="other settings"):
        rel.subset_simulation(g, 4, dataclasses.replace(s, seed=6), state=state)


def test_chain_correlation_hand_values():
    """gamma = 2 sum (1 - tau/L) rho(tau): 0 for a constant indicator, L - 1 for chains that
    never change state, and for alternating chains (rho = (-1)^tau, L = 4) 2(-3/4 + 2/4 -
    1/4) = -1."""
    assert rel.chain_correlation(np.ones((5, 4))) == 0.0
    stuck = np.array([[1, 1, 1, 1], [0, 0, 0, 0]] * 3)
    assert rel.chain_correlation(stuck) == pytest.approx(3.0)
    alt = np.array([[1, 0, 1, 0], [0, 1, 0, 1]] * 3)
    assert rel.chain_correlation(alt) == pytest.approx(-1.0)
    lo, hi = rel.log_normal_interval(1e-4, 0.5)
    s = math.sqrt(math.log(1.25))
    assert lo == pytest.approx(1e-4 * math.exp(-1.959963984540054 * s))
    assert hi == pytest.approx(1e-4 * math.exp(1.959963984540054 * s))


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"samples": 1}, "samples"),
        ({"p0": 0.7}, "p0"),
        ({"samples": 25, "p0": 0.1}, "integers"),
        ({"p0": 0.3}, "integers"),
        ({"max_levels": 0}, "max_levels"),
        ({"target_acceptance": 1.0}, "target_acceptance"),
    ],
)
def test_subset_settings_are_validated(kw, match):
    with pytest.raises(ValueError, match=match):
        rel.SubsetSettings(**kw)


def test_analyze_runs_subset_simulation_on_the_exact_margin_and_reuses_it(tmp_path, monkeypatch):
    """`analyze` with `subset` runs subset simulation on `exact_margins` in batches of N p0
    rows (here replaced by an analytic margin of u, FORM by a stub), writes the result
    and the lowest level's summary, and reuses a finished stage for the same key."""
    from tether_jax.reliability import _analysis

    monkeypatch.setattr(
        _analysis,
        "run_form",
        lambda spec, settings, progress=True: {
            "design_points": [
                {
                    "ray": {"radii": [0.0], "margin": [1.0], "r_root": None, "direction": []},
                    "converged": False,
                    "g_N": 1.0,
                }
            ]
        },
    )
    batches = []

    def margins(space, u, floor, rows=None):
        batches.append((len(u), rows))
        return {"margin": 3.0 - np.asarray(u)[:, 0] - floor}

    monkeypatch.setattr(_analysis, "exact_margins", margins)
    settings = rel.ReliabilitySettings(
        samples=0, subset=rel.SubsetSettings(samples=100, p0=0.2, seed=2)
    )
    r = rel.analyze(load_spec(FIG4), tmp_path, settings=settings, progress=False)
    e = r["subset"]
    exact = stats.norm.sf(2.8)  # floor 0.2 N
    s_log = math.sqrt(math.log1p(e["cov_conservative"] ** 2))
    assert not e["bound"] and abs(math.log(e["p"] / exact)) <= 3 * s_log
    assert {rows for _, rows in batches} == {20} and all(n <= 20 for n, _ in batches)
    assert e["evaluations"] == sum(n for n, _ in batches)
    assert e["last_level"]["direction"]["q0.alpha"] > 0.9  # u1 is q0.alpha, the spec's first
    assert e["last_level"]["lowest_margin_N"] <= 0
    assert (tmp_path / "subset.json").exists() and r["settings"]["subset"]["samples"] == 100
    n = len(batches)
    again = rel.analyze(load_spec(FIG4), tmp_path, settings=settings, progress=False)
    assert len(batches) == n and again["subset"]["p"] == e["p"]  # reused


# ---- the margin of a retrieval ---------------------------------------------------------

# Fig. 4, 100 -> 15 km: the Eq. 17 phase and 5 km of thrusters (the soft minimum needs a
# tension within ~700 tau of the floor somewhere: exp(-z) underflows above ~14 N)
SHORT = {"params.L_final": 15e3}


@pytest.mark.slow
def test_soft_margin_gradient_matches_central_differences_and_the_exact_margin():
    """The gradient of g(u) through the differentiable solve (Fig. 4, 100 -> 15 km) against
    central differences of g along three inputs, and g against the exact margin of the
    forward simulation (min tension - floor; the soft minimum is below the hard one by
    about tau ln(duration near the minimum / W), a few tau)."""
    spec = load_spec(FIG4)
    spec = dataclasses.replace(spec, set={**spec.set, **SHORT})
    sp = rel.standard_space(spec)
    obj = tu.Objective()
    cfg = tu.GradConfig(rtol=1e-9, atol=1e-11, slack_event=False)
    u0 = np.zeros(sp.dim)
    u0[0], u0[6] = 0.5, -0.5

    def g(u):
        return rel.soft_margin(u, sp, obj, cfg)[0]

    gj = jax.jit(g)
    grad = np.asarray(jax.jit(jax.grad(g))(jnp.asarray(u0)))
    h = 1e-2  # g (~8 N) carries ~1e-8 of solver noise: a smaller h would amplify it
    for i in (
        sp.names.index("q0.alpha"),
        sp.names.index("params.m_s"),
        sp.names.index("params.youngs_modulus"),
    ):
        e = np.zeros(sp.dim)
        e[i] = h
        fd = (float(gj(u0 + e)) - float(gj(u0 - e))) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=2e-3, abs=1e-6)
    exact = rel.exact_margins(sp, np.stack([u0]), float(obj.tension_floor))
    assert exact["status"][0] == 0
    soft = float(gj(u0))
    assert 0 <= exact["margin"][0] - soft <= 10 * obj.tension_temperature


def _cli(args):
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, "-m", "tether_jax.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_reliability_cli_refuses_bad_input_in_one_line(tmp_path):
    """A missing spec, a spec with a grid dispersion, an unreadable --values file, and
    FORM or subset settings out of range: one line on stderr and exit code 2, before any
    compute."""
    grid = tmp_path / "grid.toml"
    grid.write_text(
        'scenario = "fig4"\nsamples = 4\nseed = 1\n[dispersions]\n'
        '"params.m_s" = { dist = "grid", values = [160.0, 180.0] }\n'
    )
    bad = tmp_path / "values.json"
    bad.write_text('{"gains.K_c": "high"}')
    cases = [
        (["reliability", str(tmp_path / "missing.toml")], "no such file"),
        (["reliability", str(grid), "--out", str(tmp_path / "o")], "is a grid"),
        (["reliability", FIG4, "--values", str(bad), "--out", str(tmp_path / "o")], "--values"),
        (["reliability", FIG4, "--starts", "0"], "must be"),
        (["reliability", FIG4, "--form-tol", "0"], "--form-tol"),
        (["reliability", FIG4, "--subset", "10", "--subset-p0", "0.7"], "p0 must be"),
    ]
    for args, needle in cases:
        r = _cli(args)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2 and len(lines) == 1 and needle in lines[0], (args, r.stderr)
        assert "Traceback" not in r.stderr


def test_reliability_cli_summary_gives_no_p_form_for_an_unconverged_end_point():
    """The printed summary: a converged design point with beta, its exact-margin root
    and P_FORM; on the smooth limit state with the exact margin there; an end point that
    did not converge with why it stopped and its margin, but no P_FORM (its |u| is not a
    reliability index), and for a failed line search the hint of a tighter gradient
    solve; the estimates and a subset-simulation upper bound as such."""
    from tether_jax.cli._reliability import summary_lines

    def d(converged, on_exact, beta, be, stop="", g=0.0, ge=None):
        return {
            "starts": [0],
            "converged": converged,
            "on_exact": on_exact,
            "beta": beta,
            "beta_exact": be,
            "p_form": float(stats.norm.sf(beta)),
            "stop": stop,
            "g_N": g,
            "g_exact_N": ge,
        }

    est = {"p": 0.0132, "low": 0.0108, "high": 0.0156, "failures": 154, "samples": 500}
    r = {
        "form": {
            "design_points": [
                d(True, True, 1.868, 1.862),
                d(True, False, 0.079, 0.092, ge=0.140),
                d(False, False, 0.145, None, stop="line search", g=0.5056, ge=None),
            ]
        },
        "importance": {"estimate": est},
        "monte_carlo": {"skipped": "not asked"},
        "subset": {
            "bound": True,
            "p": 2.56e-6,
            "low": 0.0,
            "high": 3.25e-5,
            "levels": [0] * 8,
            "evaluations": 1480,
        },
    }
    lines = summary_lines({**r, "settings": {"grad_rtol": 1e-5}}, "x", "out/x/result.json")
    assert lines[0] == "reliability x: results in out/x/result.json"
    assert lines[1] == (
        "  design point (starts [0], on the exact limit state): beta 1.868 "
        "(exact-margin root on its ray: 1.862), P_FORM 0.0309"
    )
    assert "on the smooth limit state, exact margin there +0.140 N" in lines[2]
    assert lines[3] == (
        "  FORM end point (starts [0]; not converged, g = +0.506 N, stopped: line search): "
        "|u| = 0.145 (exact-margin root on its ray: none)"
    )
    assert "P_FORM" not in lines[3]
    assert "--rtol 1e-7 --atol 1e-9" in lines[4]  # the hint of a failed line search
    assert lines[5] == "  importance: P = 0.0132 [0.0108, 0.0156] (154 failures in 500 samples)"
    assert lines[6] == "  monte carlo: skipped: not asked"
    assert lines[7].startswith(
        "  subset simulation: upper estimate, no failure reached: P <= 2.56e-06"
    )
    tight = summary_lines({**r, "settings": {"grad_rtol": 1e-7}}, "x", "p")
    assert "--rtol 1e-7" not in tight[4] and "needs no gradient" in tight[4]


def test_read_values_takes_a_flat_table_or_a_tuning_output(tmp_path):
    from tether_jax.cli._args import CLIError, read_values

    (tmp_path / "a.json").write_text('{"gains.K_c": 1.5}')
    (tmp_path / "b.json").write_text('{"tuned": {"gains.K_c": 2.5}, "paper": {"cases": 3}}')
    (tmp_path / "c.json").write_text('{"tuned": {"gains.K_c": "x"}}')
    assert read_values(tmp_path / "a.json", "--values") == {"gains.K_c": 1.5}
    assert read_values(tmp_path / "b.json", "--tuned") == {"gains.K_c": 2.5}
    with pytest.raises(CLIError, match="--tuned .*c.json: expected a table"):
        read_values(tmp_path / "c.json", "--tuned")


def _design(u, g, converged, beta, r_root=None, g_median=0.5):
    u = np.asarray(u, dtype=float)
    return {
        "u": list(u),
        "g_N": g,
        "converged": converged,
        "beta": beta,
        "beta_exact": r_root,
        "ray": {"r_root": r_root, "direction": list(u / np.linalg.norm(u)), "margin": [g_median]},
    }


def test_importance_spec_centres_on_the_design_points():
    """The points whose ray crosses the exact limit state, each at that root, weighted by
    Phi(-beta); a seed of its own; without a root, the converged points, then the end
    points that got within half the median's margin of the limit state (and none: a
    clear error)."""
    spec = load_spec(FIG4)
    names = list(spec.dispersions)
    e0 = np.eye(len(names))[0]
    e6 = np.eye(len(names))[6]
    designs = [
        _design(2.0 * e0, 0.0, True, 2.0, r_root=2.2),
        _design(-3.0 * e6, 0.0, False, 3.0, r_root=3.0),
        _design(1.0 * e0, 0.3, False, 1.0),
    ]
    s = rel.importance_spec(spec, designs, samples=64)
    assert s.samples == 64 and s.seed == spec.seed + 1
    c = s.importance.centers
    assert len(c) == 2
    assert c[0][names[0]] == pytest.approx(2.2) and c[1][names[6]] == pytest.approx(-3.0)
    w = np.array([stats.norm.sf(2.2), stats.norm.sf(3.0)])
    np.testing.assert_allclose(s.importance.weights, w / w.sum(), rtol=1e-12)
    # no root: the converged ones; none converged: those near the limit state
    conv = [_design(2 * e0, 0.0, True, 2.0), _design(e6, 0.1, False, 1.0)]
    assert [c[names[0]] for c in rel.importance_spec(spec, conv, 8).importance.centers] == [2.0]
    loose = [_design(e0, 0.1, False, 1.0), _design(e6, 0.4, False, 1.0)]
    assert len(rel.importance_spec(spec, loose, 8).importance.centers) == 1
    with pytest.raises(ValueError, match="nothing to centre"):
        rel.importance_spec(spec, [_design(e0, 0.4, False, 1.0)], 8)


def test_analyze_reuses_a_form_stage_only_for_the_same_inputs_settings_and_code(
    tmp_path, monkeypatch
):
    """out/form.json is reused for the same spec, settings and code fingerprint, and
    recomputed when any changes (a stale stage after a code change was a review
    finding).  FORM is replaced by a stub that counts its calls and finds no failure, so
    no importance sampling runs (samples=0)."""
    from tether_jax.reliability import _analysis

    calls = []

    def stub(spec, settings, progress=True):
        calls.append(spec.identity())
        ray = {"radii": [0.0, 8.0], "margin": [1.0, 0.5], "r_root": None, "direction": [1.0]}
        return {"design_points": [{"ray": ray, "converged": False, "g_N": 1.0}]}

    monkeypatch.setattr(_analysis, "run_form", stub)
    settings = rel.ReliabilitySettings(samples=0)
    spec = load_spec(FIG4)
    r = rel.analyze(spec, tmp_path, settings=settings, progress=False)
    assert "no failure found" in r["importance"]["skipped"] and len(calls) == 1
    rel.analyze(spec, tmp_path, settings=settings, progress=False)
    assert len(calls) == 1  # reused
    rel.analyze(spec, tmp_path, settings=dataclasses.replace(settings, seed=1), progress=False)
    assert len(calls) == 2  # other settings
    monkeypatch.setattr(_analysis, "code_fingerprint", lambda: "other code")
    rel.analyze(spec, tmp_path, settings=dataclasses.replace(settings, seed=1), progress=False)
    assert len(calls) == 3  # other code
    rel.analyze(spec, tmp_path, values={"gains.K_c": 0.5}, settings=settings, progress=False)
    assert len(calls) == 4  # other inputs


def test_committed_page_is_what_the_committed_summaries_render():
    """docs/reliability.md equals `reliability-report`'s rendering of
    docs/figures/reliability/*/summary.json (no stale page after an analysis or a code
    change), and every summary with a subset simulation is internally consistent: P is
    the product of its levels' p (times the last level's failure fraction when failures
    were reached), and a bound has low = 0."""
    import json
    from pathlib import Path

    from tether_jax.reports.reliability_doc import render

    root = Path(__file__).resolve().parents[1]
    figures = root / "docs" / "figures" / "reliability"
    summaries = [json.loads(p.read_text()) for p in sorted(figures.glob("*/summary.json"))]
    assert summaries, "no committed reliability summary"
    report = root / "docs" / "reliability.md"
    assert report.read_text() == render(summaries, report, figures), (
        "run `tether-jax reliability-report` and commit"
    )
    subsets = [s["subset"] for s in summaries if "subset" in s]
    assert subsets, "no committed subset simulation"
    for sub in subsets:
        levels = math.prod(lv["p"] for lv in sub["levels"])
        if sub["bound"]:
            assert sub["p"] == pytest.approx(levels, rel=1e-12) and sub["low"] == 0.0
        else:
            assert 0 < sub["p"] <= levels and sub["low"] < sub["p"] < sub["high"]
