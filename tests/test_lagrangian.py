"""Independent check of A1-A8 (tether_jax.dynamics) against a Lagrangian derivation.

The reference (`reference_lagrangian.py`) builds T, V_grav and V_el of the Galerkin
tether + subsatellite from kinematics and gets the equations of motion by autodiff;
it shares no code with `tether_jax`.  Scope: fixed length (eta' = eta'' = 0),
circular orbit (F = 0, G = 1), no drag, no thrust.

What is compared, and why it is failable:

* Taylor audit of the residual in the elastic coordinates e = (A, B, C), with the
  rigid state (alpha, gamma and their rates and accelerations) arbitrary and O(1):
  - order 0 (rigid body + rigid forcing of every row): exact, to round-off;
  - order 1: paper = exact - (documented omissions), to round-off, where the omission
    list below is written out term by term (notes sec. 1 and 2, plus terms of the same
    classes derived here); every velocity and acceleration coefficient is exact;
  - the remainder after adding the omissions is O(e^2): log-log slope 2, against
    slope 1 without them.
* Elastic (strain-energy) terms, cubic terms and C2*A couplings included: exact, for
  any amplitude.  The printed coefficients (ModelOptions.printed()) fail this.
* Mass matrix: exact at e = 0; first-order part = the documented omissions; remainder
  slope 2.
* Accelerations from `solve_accelerations` against the reference at realistic states
  near the equilibrium, with bounds set by the size of the dropped terms.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_lagrangian as ref

from tether_jax.model import (
    ModelOptions,
    NDGroups,
    nd_groups,
    paper_params,
    residual,
    solve_accelerations,
)

K = math.sqrt(2.0) / math.pi
PI2 = math.pi**2
ZERO8 = jnp.zeros(8)


def _groups(L):
    p = paper_params()
    g = nd_groups(p, L, p.orbit_rate)
    return float(g.nu), float(g.omega_c2)


GROUPS = {"100km": _groups(100e3), "3km": _groups(3e3)}


def _nd(nu, wc2):
    f = jnp.asarray
    return NDGroups(nu=f(nu), omega_c2=f(wc2), Omega2=f(wc2 / nu), F=f(0.0), G=f(1.0))


def test_groups_are_the_notes_values():
    # Notes sec. 4 table (3-4 significant figures quoted there).
    nu, wc2 = GROUPS["100km"]
    assert nu == pytest.approx(0.3855, rel=1e-3) and math.sqrt(wc2) == pytest.approx(27.68, 1e-3)
    nu, wc2 = GROUPS["3km"]
    assert nu == pytest.approx(0.0116, rel=5e-3) and math.sqrt(wc2) == pytest.approx(159.8, 1e-3)


# ---- the code under test, wrapped once ------------------------------------------------


def _paper_residual(opt):
    @jax.jit
    def f(qdd, q, qd, nu, wc2):
        return residual(qdd, 0.0, q, qd, 0.0, _nd(nu, wc2), ZERO8, opt)

    return f


OPTS = {
    "corrected": ModelOptions(),
    "corrected_dG1": ModelOptions(a2_gravity_elastic=True),
    "printed": ModelOptions.printed(),
}
PAPER = {name: _paper_residual(opt) for name, opt in OPTS.items()}


@jax.jit
def paper_accelerations(q, qd, nu, wc2):
    return solve_accelerations(q, qd, eta_p=0.0, nd=_nd(nu, wc2), forces=ZERO8, opt=ModelOptions())


# ---- documented omissions ---------------------------------------------------------------


@jax.jit
def documented_omissions(qdd, q, qd, nu, delta_g=0.0):
    """(exact - paper) at first order in the elastic coordinates, paper row scaling.

    Fixed length, e = 0, G = 1.  delta_g: ModelOptions.a2_gravity_elastic.
    """
    al, ga, dal, dga, ddal, ddga = q[0], q[1], qd[0], qd[1], qdd[0], qdd[1]
    a1, a2, b1, b2, c1, c2 = (q[i] for i in range(2, 8))
    sa, ca, sg, cg = jnp.sin(al), jnp.cos(al), jnp.sin(ga), jnp.cos(ga)
    tg, ap = sg / cg, 1.0 + dal
    Aa, Bb, Cs, Cn = a1 - a2 / 2, b1 - b2 / 2, c1 + c2, c1 / 3 + c2 / 5
    A8, B8 = a1 - a2 / 8, b1 - b2 / 8
    roll = (ap**2 + 3 * ca**2) * sg * cg  # [(1+a')^2 + 3 c^2 a] s g c g
    pitch = ddal - 2 * ap * dga * tg + 3 * sa * ca
    # i.(j'' + 2 w x j' + K j) and k.(...) and j.(...): rigid forcing per unit arm
    x_out, y_in = -(ddga + roll), cg * pitch
    cent = ap**2 * cg**2 + dga**2 + 3 * ca**2 * cg**2 - 1  # the A7 "centrifugal" bracket
    # tidal + centrifugal stiffness of the transverse modes (notes sec. 1, A3: [..] A1)
    s_out = 1 - 3 * ca**2 * sg**2 - ap**2 * sg**2 - dga**2
    s_in = 1 - ap**2 - 3 * sa**2  # in-plane analogue, derived here
    # (1+a') g' c g: centripetal cross term (notes A3); 3 s g s a c a: tidal cross term
    cross = ap * dga * cg + 3 * sg * sa * ca
    # int phi_n V dxi: C x (rigid forcing), with int phi1 xi^3 = k(1 - 6/pi^2), etc.
    pv1 = K * (c1 + (1 - 6 / PI2) * c2)
    pv2 = -K / 2 * (c1 + (1 - 1.5 / PI2) * c2)
    # (A1): notes sec. 1, items (i) and (ii)
    o_al = (
        3 * K * nu * sa * ca * (2 * sg * cg) * Aa
        + 3 * K * nu * cg * (ca**2 - sa**2) * Bb
        + 2 * nu * sa * ca * cg**2 * (c1 + 0.6 * c2)
        + 2 * cg**2 * pitch * Cs
    )
    # (A2): notes sec. 2, delta_G terms (items 2-4) and subsatellite C x rigid (item 5)
    o_ga = (1 - delta_g) * (
        -3 * K * nu * ca**2 * (cg**2 - sg**2) * Aa
        - 3 * K * nu * sg * sa * ca * Bb
        + 6 * nu * ca**2 * sg * cg * Cn
    ) + 2 * Cs * (ddga + roll)
    # (A3)-(A6): notes sec. 1 "intentionally dropped" classes
    o_a1 = s_out * a1 + cross * b1 + pv1 * x_out
    o_a2 = s_out * a2 + cross * b2 + pv2 * x_out
    o_b1 = s_in * b1 + cross * a1 + pv1 * y_in
    o_b2 = s_in * b2 + cross * a2 + pv2 * y_in
    # (A7), (A8): tidal/centrifugal load on the stretch (C x rigid forcing) and the
    # transverse couplings (first principles: k nu (g'' - roll) instead of 2 k nu g'', etc.)
    w_in = ddal + 3 * sa * ca - 2 * ap * dga * tg
    o_c1 = -cent * (Cs + nu * Cn) - K * nu * Aa * (ddga + roll) + K * nu * cg * Bb * w_in
    o_c2 = (
        -cent * (2 * c1 / 15 + 2 * c2 / 35)
        - 6 * K / PI2 * A8 * (ddga + roll)
        + 6 * K / PI2 * cg * B8 * w_in
    )
    return jnp.stack([o_al, o_ga, o_a1, o_a2, o_b1, o_b2, o_c1, o_c2])


# ---- helpers -------------------------------------------------------------------------


def _rigid_state(rng):
    """Arbitrary O(1) rigid state; |gamma| < 1 keeps tan(gamma) O(1)."""
    q = np.zeros(8)
    qd = np.zeros(8)
    qdd = np.zeros(8)
    q[0] = rng.uniform(0.0, 2 * math.pi)
    q[1] = rng.uniform(-1.0, 1.0)
    qd[:2] = rng.normal(size=2) * 0.7
    qdd[:2] = rng.normal(size=2)
    return jnp.asarray(qdd), jnp.asarray(q), jnp.asarray(qd)


def _with_elastic(state, el, eps):
    """Put eps * el (18 = displacement, rate, acceleration of the 6 elastic coords)."""
    qdd, q, qd = state
    return (
        qdd.at[2:].set(eps * el[12:]),
        q.at[2:].set(eps * el[:6]),
        qd.at[2:].set(eps * el[6:12]),
    )


def _diff(name, state, nu, wc2, corrected):
    qdd, q, qd = state
    d = PAPER[name](qdd, q, qd, nu, wc2) - ref.scaled_euler_lagrange(qdd, q, qd, nu, wc2)
    if corrected:
        dg = 1.0 if name == "corrected_dG1" else 0.0
        d = d + documented_omissions(qdd, q, qd, nu, dg)
    return d


def _slope(eps, err):
    return float(np.polyfit(np.log(eps), np.log(err), 1)[0])


def _static(q, nu, wc2):
    """Reference static generalized force (Euler-Lagrange at rest), paper row scaling."""
    return ref.scaled_euler_lagrange(ZERO8, q, ZERO8, nu, wc2)


def _exact_equilibrium(nu, wc2):
    """Equilibrium of the reference: at alpha = pi, gamma = A = B = 0 its static force is
    affine in (C1, C2), so unit finite differences give the exact 2x2 stiffness."""
    qe = ref.equilibrium(nu, wc2)
    f0 = _static(qe, nu, wc2)[6:]
    Kc = jnp.stack([_static(qe.at[6 + i].add(1.0), nu, wc2)[6:] - f0 for i in (0, 1)], 1)
    return qe.at[6:].add(jnp.linalg.solve(Kc, -f0))


# ---- 0. equilibrium -------------------------------------------------------------------


@pytest.mark.parametrize("group", GROUPS)
def test_fixed_length_equilibrium(group):
    nu, wc2 = GROUPS[group]
    W2 = wc2 / nu
    qe = ref.equilibrium(nu, wc2)
    c1, c2 = float(qe[6]), float(qe[7])
    # Closed form (notes sec. 4): C2 = -1/(2 Omega^2), C1 = (3/wc^2)(1 + nu/2) (NOT
    # "... - C2": the A7 balance is wc^2 (C1 + C2) = 3 (1 + nu/3)).
    assert c2 == pytest.approx(-1 / (2 * W2), rel=1e-15)  # same expression: ulp level
    assert c1 == pytest.approx(3 / wc2 * (1 + nu / 2), rel=1e-15)
    assert c1 + c2 == pytest.approx(3 * (1 + nu / 3) / wc2, rel=1e-14)
    # Subsatellite-end strain C1 + 3 C2 = 3 m_s w^2 L / EA; relative round-off only.
    assert c1 + 3 * c2 == pytest.approx(3 / wc2, rel=1e-12)
    # It is an equilibrium of A1-A8: residual is round-off of the O(1) terms (3 (1+nu/3)).
    r = PAPER["corrected"](ZERO8, qe, ZERO8, nu, wc2)
    assert float(jnp.max(jnp.abs(r))) < 1e-13
    # In the exact Lagrangian it is an equilibrium only up to the dropped load on the
    # stretch (-cent (C1 + C2 + nu(C1/3 + C2/5)), cent = 3), an O(1/wc^2) relative offset.
    om = documented_omissions(ZERO8, qe, ZERO8, nu)
    # round-off of terms of size 3 (1 + nu/3) in A7; A8 = (C1-row - C2-row)/nu adds a
    # cancellation of such terms and a 1/nu: 1e-13/nu
    np.testing.assert_allclose(_static(qe, nu, wc2), om, rtol=0, atol=1e-13 / nu)
    # The exact equilibrium differs from the closed form by ~ (3 + nu)/wc^2 relative.
    qx = _exact_equilibrium(nu, wc2)
    assert float(jnp.max(jnp.abs(_static(qx, nu, wc2)))) < 1e-13 / nu  # round-off, as above
    rel = np.abs(np.asarray(qx[6:]) / np.asarray(qe[6:]) - 1)
    assert np.all(rel < 1.5 * (3 + nu) / wc2) and np.all(rel > 0.5 * 3 / wc2), rel


# ---- 1. Taylor audit of the residual ---------------------------------------------------


@pytest.mark.parametrize("name", ["corrected", "corrected_dG1", "printed"])
@pytest.mark.parametrize("group", GROUPS)
def test_order_zero_rigid_body_exact(group, name):
    """e = 0: rigid pitch/roll dynamics and the rigid forcing of all eight rows."""
    nu, wc2 = GROUPS[group]
    rng = np.random.default_rng(10)
    for _ in range(4):
        d = _diff(name, _rigid_state(rng), nu, wc2, corrected=False)
        # terms are O(1) (3 s a c a, (1+a')^2, ...) divided at most by nu in A3-A6;
        # 1e-13 = a few hundred ulp of those.
        assert float(jnp.max(jnp.abs(d))) < 1e-13


H_STENCIL = 1e-3


def _linear_coefficient(f, h=H_STENCIL):
    """p1 of p(eps) = f(eps) from the 5-point stencil [8(p(h) - p(-h)) - (p(2h) - p(-2h))]/12h,
    which is EXACT for polynomials of degree <= 4.  Both residuals are polynomials of
    degree <= 3 in the elastic coordinates, rates and accelerations at a fixed rigid state
    (r is linear in them, so T and V_grav are quadratic; V_el is quartic; A1-A8 contain at
    most cubic monomials), so this is the exact first-order coefficient up to round-off,
    ~ ulp(p(h))/h ~ 1e-13 for |p0| = O(1).  It reuses the compiled residuals (a jacfwd
    through the reference would cost a long extra compile)."""
    return (8 * (f(h) - f(-h)) - (f(2 * h) - f(-2 * h))) / (12 * h)


def _first_order_jacobians(name, state, nu, wc2):
    """d/d(e, e', e'') at e = 0, each 8 x 18: (paper - exact, exact, documented omissions)."""
    cols_p, cols_x = [], []
    for n in range(18):
        unit = jnp.zeros(18).at[n].set(1.0)

        def p(eps, u=unit):
            return PAPER[name](*_with_elastic(state, u, eps), nu, wc2)

        def x(eps, u=unit):
            return ref.scaled_euler_lagrange(*_with_elastic(state, u, eps), nu, wc2)

        cols_p.append(_linear_coefficient(p))
        cols_x.append(_linear_coefficient(x))
    Jp, Jx = jnp.stack(cols_p, axis=1), jnp.stack(cols_x, axis=1)
    dg = 1.0 if name == "corrected_dG1" else 0.0
    # the omissions are linear in e by construction: their Jacobian is exact
    Jo = jax.jacfwd(lambda el: documented_omissions(*_with_elastic(state, el, 1.0), nu, dg))(
        jnp.zeros(18)
    )
    return Jp - Jx, Jx, Jo


@pytest.mark.parametrize("name", ["corrected", "corrected_dG1"])
@pytest.mark.parametrize("group", GROUPS)
def test_order_one_equals_exact_minus_documented_omissions(group, name):
    """d(residual)/d(e, e', e'') at e = 0 for random rigid states, all 8 x 18 entries."""
    nu, wc2 = GROUPS[group]
    rng = np.random.default_rng(11)
    for _ in range(2):
        state = _rigid_state(rng)
        Jd_raw, Jx, Jo = _first_order_jacobians(name, state, nu, wc2)
        Jd = Jd_raw + Jo
        # Round-off per row: stencil ~ ulp(p(h))/h ~ 1e-13 (x 1/nu in A3-A6, A8), plus
        # ~500 ulp of the row's largest exact coefficient (wc^2 in A7, 0.8 Omega^2 in A8;
        # four evaluations, each a sum of ~50 quadrature terms; measured <= 1e-14 of it).
        tol = 1e-11 / nu + 1e-13 * jnp.max(jnp.abs(Jx), axis=1, keepdims=True)
        assert bool(jnp.all(jnp.abs(Jd) < tol)), np.asarray(jnp.max(jnp.abs(Jd) / tol, axis=1))
        # Velocity and acceleration coefficients need no correction at all: the paper's
        # Coriolis and inertial coupling terms are first-order complete at fixed length.
        assert bool(jnp.all(jnp.abs(Jd_raw[:, 6:]) < tol))
        # ... while the displacement block does (the omissions are not empty): ensures
        # the check above is not vacuous.
        assert float(jnp.max(jnp.abs(Jd_raw[:, :6]))) > 1e-2


@pytest.mark.parametrize("group", GROUPS)
def test_order_one_printed_83_coupling_is_gyroscopic(group):
    """Printed A3-A6 couple A1'<->A2' (B1'<->B2') by a constant +-8/3; the Lagrangian
    of a fixed-length string has none: the errata 8/3 -> (8/3) eta' is right (notes 1)."""
    nu, wc2 = GROUPS[group]
    state = _rigid_state(np.random.default_rng(12))
    Jd_raw, Jx, Jo = _first_order_jacobians("printed", state, nu, wc2)
    Jd = Jd_raw + Jo
    rate = np.asarray(Jd[:, 6:12])  # columns dA1, dA2, dB1, dB2, dC1, dC2
    expect = np.zeros((8, 6))
    expect[2, 1], expect[3, 0], expect[4, 3], expect[5, 2] = -8 / 3, 8 / 3, -8 / 3, 8 / 3
    tol = 1e-11 / nu + 1e-13 * jnp.max(jnp.abs(Jx), axis=1, keepdims=True)  # as above
    np.testing.assert_allclose(rate, expect, rtol=0, atol=float(jnp.max(tol)))
    # displacement and acceleration blocks still agree (first order): the printed
    # errors are in the velocity block and in the elastic terms only.
    assert bool(jnp.all(jnp.abs(Jd[:, :6]) < tol)) and bool(jnp.all(jnp.abs(Jd[:, 12:]) < tol))


EPS = np.array([3e-2, 1e-2, 3e-3, 1e-3])


@pytest.mark.parametrize("group", GROUPS)
def test_remainder_is_second_order(group):
    """|paper - exact| ~ eps (slope 1); |paper + omissions - exact| ~ eps^2 (slope 2)."""
    nu, wc2 = GROUPS[group]
    rng = np.random.default_rng(13)
    for _ in range(2):
        state = _rigid_state(rng)
        el = jnp.asarray(rng.normal(size=18))
        raw, cor = [], []
        for eps in EPS:
            s = _with_elastic(state, el, eps)
            raw.append(float(jnp.max(jnp.abs(_diff("corrected", s, nu, wc2, False)))))
            cor.append(float(jnp.max(jnp.abs(_diff("corrected", s, nu, wc2, True)))))
        # A clean power law: the next Taylor term changes the local slope by ~eps times
        # a ratio of O(1) coefficients, i.e. < 0.1 over eps <= 3e-2; round-off
        # (~1e-13 * Omega^2 eps) is far below eps^2.
        assert abs(_slope(EPS, raw) - 1.0) < 0.1, raw
        assert abs(_slope(EPS, cor) - 2.0) < 0.1, cor
        assert cor[-1] < 1e-2 * raw[-1]  # the omissions account for the whole O(eps)


# ---- 2. elastic terms: exact, any amplitude ---------------------------------------------


def _paper_elastic(name, q, nu, wc2):
    """Purely elastic part of A1-A8: residual is affine in (omega_c^2, Omega^2) and no
    other term depends on them, so the difference isolates it exactly (qd = qdd = 0)."""
    f = PAPER[name]
    return f(ZERO8, q, ZERO8, nu, wc2) - f(ZERO8, q, ZERO8, nu, 0.0 * wc2)


def _random_config(rng, amp):
    rigid = [rng.uniform(0, 2 * math.pi), rng.uniform(-1, 1)]
    q = np.concatenate([rigid, amp * rng.normal(size=6)])
    return jnp.asarray(q)


@pytest.mark.parametrize("group", GROUPS)
def test_elastic_terms_exact(group):
    nu, wc2 = GROUPS[group]
    rng = np.random.default_rng(20)
    for amp in (1e-4, 1e-2, 0.3):  # realistic, large, and where the cubics dominate
        for _ in range(3):
            q = _random_config(rng, amp)
            got = _paper_elastic("corrected", q, nu, wc2)
            want = ref.scaled_stiffness_force(q, nu, wc2)
            # Relative to the largest elastic force: 48-node Gauss-Legendre is exact to
            # round-off (entire integrands), so 1e-12 leaves a safety factor of ~100.
            scale = float(jnp.max(jnp.abs(want)))
            assert float(jnp.max(jnp.abs(got - want))) < 1e-12 * scale


@pytest.mark.parametrize("group", GROUPS)
def test_elastic_coefficients_by_hessian(group):
    """Every elastic stiffness coefficient via the Jacobian of the elastic force at a
    generic point (C2 * A couplings appear in d f_A / dA, cubic ones in its A, B parts)."""
    nu, wc2 = GROUPS[group]
    q = _random_config(np.random.default_rng(21), 1e-2)
    Hp = jax.jacfwd(lambda x: _paper_elastic("corrected", x, nu, wc2))(q)
    Hx = jax.jacfwd(lambda x: ref.scaled_stiffness_force(x, nu, wc2))(q)
    np.testing.assert_allclose(Hp, Hx, rtol=0, atol=1e-12 * float(jnp.max(jnp.abs(Hx))))
    # the C2*A2 coefficient of A3 in closed form, pi^2 Omega^2 (-40/(3 pi^2)) = -40/3 Omega^2:
    # d f_A1 / d A2 is affine in C2, so a unit step in C2 isolates it exactly.
    W2 = wc2 / nu
    Hx1 = jax.jacfwd(lambda x: ref.scaled_stiffness_force(x, nu, wc2))(q.at[7].add(1.0))
    assert float(Hx1[2, 3] - Hx[2, 3]) == pytest.approx(-40 / 3 * W2, rel=1e-12)
    assert float(Hx1[3, 2] - Hx[3, 2]) == pytest.approx(4 * -10 / 3 * W2, rel=1e-12)  # A4


@pytest.mark.parametrize("group", GROUPS)
def test_printed_elastic_coefficients_fail(group):
    """-20/(9 pi^2) C2 A2 (A3/A5), -5/(9 pi^2) C2 A1 (A4/A6) and the missing 6 B1 B2^2 (A5)."""
    nu, wc2 = GROUPS[group]
    W2 = wc2 / nu
    q = _random_config(np.random.default_rng(22), 1e-2)
    err = np.asarray(_paper_elastic("printed", q, nu, wc2) - ref.scaled_stiffness_force(q, nu, wc2))
    a1, a2, b1, b2, c2 = (float(q[i]) for i in (2, 3, 4, 5, 7))
    # predicted printed - exact, from the coefficient differences alone
    d1 = W2 * (40 / 3 - 20 / 9)  # pi^2 Omega^2 (40/(3 pi^2) - 20/(9 pi^2))
    d2 = 4 * W2 * (10 / 3 - 5 / 9)
    pred = np.array(
        [
            0,
            0,
            d1 * c2 * a2,
            d2 * c2 * a1,
            d1 * c2 * b2 - PI2**2 * W2 * 6 * b1 * b2**2,
            d2 * c2 * b1,
            0,
            0,
        ]
    )
    scale = float(jnp.max(jnp.abs(ref.scaled_stiffness_force(q, nu, wc2))))
    # the prediction holds to round-off (so these are the only printed elastic errors) ...
    np.testing.assert_allclose(err, pred, rtol=0, atol=1e-12 * scale)
    # ... and they are far outside the 1e-12 tolerance of the exact check
    assert np.max(np.abs(err[2:6])) > 1e-6 * scale


def test_paper_stiffness_is_symmetric_only_when_corrected():
    """A potential force has a symmetric Jacobian once the rows are un-scaled (A3-A6 x nu,
    C2-row = C1-row - nu A8): an internal check of A3-A8 that needs no reference."""
    nu, wc2 = GROUPS["100km"]
    q = _random_config(np.random.default_rng(23), 1e-2)
    unscale = jnp.linalg.inv(ref.paper_row_scaling(nu))
    for name, symmetric in (("corrected", True), ("printed", False)):
        H = jax.jacfwd(lambda x, n=name: unscale @ _paper_elastic(n, x, nu, wc2))(q)
        asym = float(jnp.max(jnp.abs(H - H.T)) / jnp.max(jnp.abs(H)))
        assert (asym < 1e-13) == symmetric, (name, asym)  # 1e-13: round-off of O(1) entries


# ---- 3. mass matrix -------------------------------------------------------------------


def _paper_mass(q, nu, wc2):
    return jax.jacfwd(lambda a: PAPER["corrected"](a, q, ZERO8, nu, wc2))(ZERO8)


def _omission_mass(q, nu):
    return jax.jacfwd(lambda a: documented_omissions(a, q, ZERO8, nu))(ZERO8)


def elastic_column_mass_terms(q, nu):
    """(exact - paper) in the alpha and gamma rows, elastic-acceleration columns: the
    coefficients of A'', B'', C'' that are themselves first order in the elastic
    coordinates.  In the equations they are elastic x elastic products (e.g.
    -nu s g B1 A1'' in A1), second order, and the paper drops them by design; listed
    here so that the mass-matrix check is complete at first order.
    Exact: M_alpha,A_n = -nu s g B_n; M_alpha,B_n = nu (s g A_n + c g int phi_n (xi + V));
    M_alpha,C_n = -nu c g int xi^(2n-1) W; M_gamma,A_n = -nu int phi_n (xi + V);
    M_gamma,C_n = nu int xi^(2n-1) U.  The paper keeps only the zeroth-order parts
    (k nu c g (1, -1/2) for B_n in A1, -k nu (1, -1/2) for A_n in A2)."""
    sg, cg = jnp.sin(q[1]), jnp.cos(q[1])
    a1, a2, b1, b2, c1, c2 = (q[i] for i in range(2, 8))
    pv = jnp.stack([K * (c1 + (1 - 6 / PI2) * c2), -K / 2 * (c1 + (1 - 1.5 / PI2) * c2)])
    x3 = jnp.array([K * (1 - 6 / PI2), -K / 2 * (1 - 1.5 / PI2)])  # int phi_n xi^3
    x1 = jnp.array([K, -K / 2])  # int phi_n xi
    A, B = jnp.stack([a1, a2]), jnp.stack([b1, b2])
    D = jnp.zeros((8, 8))
    D = D.at[0, 2:4].set(-nu * sg * B).at[0, 4:6].set(nu * (sg * A + cg * pv))
    D = D.at[0, 6:8].set(-nu * cg * jnp.stack([x1 @ B, x3 @ B]))
    D = D.at[1, 2:4].set(-nu * pv).at[1, 6:8].set(nu * jnp.stack([x1 @ A, x3 @ A]))
    return D


# Mass-matrix round-off: O(1) entries, ~50 ulp = 1e-14; rows A3-A6 and A8 are divided by
# nu (A8 after the cancellation (1 + nu/3) - (1 + nu/5)), hence TOL_M / nu.
TOL_M = 1e-14


@pytest.mark.parametrize("group", GROUPS)
def test_mass_matrix(group):
    nu, wc2 = GROUPS[group]
    rng = np.random.default_rng(30)
    for _ in range(2):
        _, q0, _ = _rigid_state(rng)
        el = jnp.asarray(rng.normal(size=6))
        raw, cor = [], []
        for eps in EPS:
            q = q0.at[2:].set(eps * el)
            Mp, Mx = _paper_mass(q, nu, wc2), ref.scaled_mass_matrix(q, nu)
            raw.append(float(jnp.max(jnp.abs(Mp - Mx))))
            Mc = Mp + _omission_mass(q, nu) + elastic_column_mass_terms(q, nu)
            cor.append(float(jnp.max(jnp.abs(Mc - Mx))))
            # rows A3-A8 are exact at any amplitude in the elastic columns (unit / constant
            # C-block entries); tolerance: see TOL_M.
            assert float(jnp.max(jnp.abs((Mp - Mx)[2:, 2:]))) < TOL_M / nu
        # zeroth order: entries are 1, 1 + nu/3, k, k nu, 2/15, ...
        M0 = _paper_mass(q0, nu, wc2) - ref.scaled_mass_matrix(q0, nu)
        assert float(jnp.max(jnp.abs(M0))) < TOL_M / nu
        # first order: the rigid columns miss exactly the documented omissions (2 C c^2 g,
        # 2 C, int phi V, k nu (A, B)), the rigid rows the elastic x elastic products
        # above; nothing else (slope 2 after both; tolerances as in the residual test)
        assert abs(_slope(EPS, raw) - 1.0) < 0.1, raw
        assert abs(_slope(EPS, cor) - 2.0) < 0.1, cor


@pytest.mark.parametrize("group", GROUPS)
def test_mass_matrix_symmetric_at_order_zero(group):
    """Un-scaled paper mass matrix at e = 0 equals the exact, symmetric one (fixes the
    row scalings and the signs of the k-couplings: -k, +k/2 out of plane, +k, -k/2 in)."""
    nu, wc2 = GROUPS[group]
    _, q0, _ = _rigid_state(np.random.default_rng(31))
    unscale = jnp.linalg.inv(ref.paper_row_scaling(nu))
    M = unscale @ _paper_mass(q0, nu, wc2)
    assert float(jnp.max(jnp.abs(M - M.T))) < TOL_M  # un-scaled: O(1) entries
    np.testing.assert_allclose(M, unscale @ ref.scaled_mass_matrix(q0, nu), rtol=0, atol=TOL_M)


# ---- 4. accelerations (solve_accelerations) at realistic states -----------------------


def _realistic_perturbation(rng, nu, wc2):
    """Amplitudes of the paper's runs: pitch 15 deg, roll 1 deg, A, B 5e-5, C 10 % of the
    static strain; rates of the same amplitudes times the mode frequencies."""
    qe = ref.equilibrium(nu, wc2)
    wc, W = math.sqrt(wc2), math.sqrt(wc2 / nu)
    w1 = math.pi * math.sqrt(float(qe[6]) * wc2 / nu)
    amp = np.array([0.26, 0.0175, 5e-5, 5e-5, 5e-5, 5e-5, 0.1 * float(qe[6]), 0.1 * -float(qe[7])])
    freq = np.array([math.sqrt(3), 2, w1, 2 * w1, w1, 2 * w1, wc, 3.24 * W])
    return jnp.asarray(amp * rng.uniform(-1, 1, 8)), jnp.asarray(amp * freq * rng.uniform(-1, 1, 8))


BLOCKS = {"rigid": slice(0, 2), "transverse": slice(2, 6), "C1": slice(6, 7), "C2": slice(7, 8)}


def _corrected_accelerations(q, qd, nu, wc2):
    """q'' of A1-A8 plus the documented omissions (paper code + the list above)."""

    def r(a):
        return PAPER["corrected"](a, q, qd, nu, wc2) + documented_omissions(a, q, qd, nu)

    return jnp.linalg.solve(jax.jacfwd(r)(ZERO8), -r(ZERO8))


@pytest.mark.parametrize("group", GROUPS)
def test_accelerations_near_equilibrium(group):
    """Perturbation dynamics: both models about their own equilibria, same perturbation.

    Error of solve_accelerations relative to the block's largest exact acceleration,
    worst of 4 random realistic states.  Envelopes = size of the leading dropped term:
      rigid: 2 c^2 g (C1 + C2)(alpha'' + 3 s a c a) in A1 (and its A2 image), i.e.
          2 C_s relative (measured: 0.17 of it at 100 km, 0.01 at 3 km);
      transverse: the dropped tidal stiffness against the elastic one, 1/(pi^2 Omega^2
          C1), x5 because the transverse acceleration is a difference (k(gamma'' + roll
          drive) nearly cancels quasi-statically) (measured: 1.8x at 100 km, 0.55x at 3 km);
      C1, C2: the dropped load on the stretch, cent * C against wc^2 C, i.e. ~3/wc^2, x10
          because C'' is the difference of the centrifugal forcing change (pitch offset and
          rate: 3 (1 - c^2 a) + (1 + a')^2 - 1) and the elastic restoring force, which
          partly cancel (measured: C1 4.1x at both lengths, C2 0.2x / 0.02x).
    These envelopes are loose by design; the sharp part is the corrected model (paper +
    documented omissions): it must explain most of the error (transverse and C blocks:
    < 1/2 of the raw one) and make the C rows exact to second order (< 1e-5, measured
    2e-7).  (The rigid block is left out of the ratio test: at 3 km its raw error, 3e-6,
    is already at the level of the second-order terms that no first-order list removes.)
    """
    nu, wc2 = GROUPS[group]
    qe_p, qe_x = ref.equilibrium(nu, wc2), _exact_equilibrium(nu, wc2)
    cs = float(qe_p[6] + qe_p[7])
    tidal_over_elastic = 1 / (PI2 * wc2 / nu * float(qe_p[6]))
    bound = {
        "rigid": 2 * cs,
        "transverse": 5 * tidal_over_elastic,
        "C1": 10 * 3 / wc2,
        "C2": 10 * 3 / wc2,
    }
    rng = np.random.default_rng(40)
    raw, cor = dict.fromkeys(BLOCKS, 0.0), dict.fromkeys(BLOCKS, 0.0)
    for _ in range(4):
        dq, dqd = _realistic_perturbation(rng, nu, wc2)
        ap = paper_accelerations(qe_p + dq, dqd, nu, wc2)
        ax = ref.lagrangian_accelerations(qe_x + dq, dqd, nu, wc2)
        ac = _corrected_accelerations(qe_x + dq, dqd, nu, wc2)
        for b, sl in BLOCKS.items():
            scale = float(jnp.max(jnp.abs(ax[sl])))
            raw[b] = max(raw[b], float(jnp.max(jnp.abs(ap[sl] - ax[sl]))) / scale)
            cor[b] = max(cor[b], float(jnp.max(jnp.abs(ac[sl] - ax[sl]))) / scale)
    for b in BLOCKS:
        assert raw[b] < bound[b], (b, raw[b], bound[b])
    for b in ("transverse", "C1", "C2"):
        assert cor[b] < 0.5 * raw[b], (b, cor[b], raw[b])
    # with the load on the stretch restored the C rows are exact to second order
    # (C_eq x perturbation products; measured 2e-7 at 100 km, 2e-9 at 3 km)
    assert cor["C1"] < 1e-5 and cor["C2"] < 1e-5, cor


def test_reference_equilibrium_is_rest():
    """The reference's exact equilibrium has q'' = 0 (sanity of the reference itself)."""
    nu, wc2 = GROUPS["100km"]
    a = ref.lagrangian_accelerations(_exact_equilibrium(nu, wc2), ZERO8, nu, wc2)
    assert float(jnp.max(jnp.abs(a))) < 1e-12  # round-off of wc^2 C ~ 3


def test_reference_accelerations_satisfy_euler_lagrange():
    """Sanity of the reference alone: the Hessian mass matrix is the q''-part of the
    Euler-Lagrange residual, so q'' = lagrangian_accelerations(q, q') zeroes it."""
    nu, wc2 = GROUPS["100km"]
    rng = np.random.default_rng(50)
    for _ in range(3):
        q = _random_config(rng, 1e-2)
        qd = jnp.asarray(rng.normal(size=8) * np.array([0.5, 0.5] + [1e-2] * 6))
        qdd = ref.lagrangian_accelerations(q, qd, nu, wc2)
        r = ref.euler_lagrange(qdd, q, qd, nu, wc2)
        # terms up to wc^2 |C| ~ 10 (and M q'' of the same size): ~500 ulp
        assert float(jnp.max(jnp.abs(r))) < 1e-13 * (1.0 + float(jnp.max(jnp.abs(qdd))))
