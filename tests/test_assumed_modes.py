"""Checks of `tether_jax.model.assumed_modes` (any number of modes, equations by autodiff).

* ModeCounts validation and the coordinate layout.
* The quadrature rule integrates the energies to round-off (against twice the nodes).
* The kinetic energy in tether-frame components (the module's form) equals the
  orbital-frame form 1/2 int |r' + w x r|^2 built here from `positions` by jvp.
* M(q) symmetric positive definite at random states, several (n, p).
* n = p = 2: energies, M and q'' equal tests/reference_lagrangian.py's (same physics,
  code written separately) to round-off.
* n = p = 2 against the package's A1-A8 (fixed length): at e = 0 equal; at first order
  in the elastic coordinates equal after adding the omissions documented in
  tests/test_lagrangian.py (the remainder falls like amplitude^2, slope 2, while
  without the omissions it falls like amplitude, slope 1).
* Jacobi integral conserved over 10 orbits (diffrax, tight tolerances).
* Linearization: the closed form (M, G, K) equals the Jacobian of the vector field;
  natural frequencies and the equilibrium end tensions converge with (n, p) to an
  independent bead model (tests/reference_beads.py) at 100 km, 10 km and 250 m.
* jax.vmap and jax.grad.
* Retrievals (`assumed_modes_system`, `solve.simulate_assumed_modes`): at (2, 2) and
  zero elastic amplitude the field equals A1-A8's with thrusters, drag and closed-loop
  length laws; the subsatellite forces are Eq. 8's; the eta''(q'') coupling solves the
  residual; the paper view and end strains by hand; unsupported options refused; a
  retrieval window under vmap equals the loop, and its gradient central differences.
* The sweep and tuning machinery: a sweep spec's `modes`, validated; a sweep chunk on
  the assumed-modes tether equals single retrievals; its running monitors fold the
  saved steps; the tuning gradient on it against central differences.
"""

from __future__ import annotations

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_beads as beads
import reference_lagrangian as ref
from test_lagrangian import PAPER, documented_omissions

from tether_jax import get_scenario
from tether_jax.model import (
    ETA,
    ModelOptions,
    NDGroups,
    System,
    control_forces,
    force_scale,
    orbit_at,
    paper_params,
    residual,
)
from tether_jax.model import assumed_modes as am
from tether_jax.model import assumed_modes_system as ams
from tether_jax.model import initial_state as paper_state
from tether_jax.model import vector_field as paper_field

MC = am.ModeCounts


def _groups(L):
    nu, wc2 = am.groups(paper_params(), L)
    return float(nu), float(wc2)


LENGTHS = {"100km": 100e3, "10km": 10e3, "250m": 250.0}
NU, WC2 = _groups(100e3)

# jitted once per ModeCounts (a static argument)
accelerations = jax.jit(am.accelerations, static_argnums=4)
mass_matrix = jax.jit(am.mass_matrix, static_argnums=2)
el_residual = jax.jit(am.euler_lagrange_residual, static_argnums=5)
jacobi = jax.jit(am.jacobi_integral, static_argnums=4)


def _state(rng, modes, scale=0.3):
    """Random O(scale) state; |gamma| < 1 keeps the frame away from its singularity."""
    q = rng.normal(size=modes.size) * scale
    q[0] = rng.uniform(0.0, 2 * math.pi)
    q[1] = rng.uniform(-1.0, 1.0)
    qd = rng.normal(size=modes.size) * scale
    return jnp.asarray(q), jnp.asarray(qd)


# ---- layout and validation -------------------------------------------------------------


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2", None])
def test_mode_counts_are_validated(bad):
    with pytest.raises(ValueError, match="integer >= 1"):
        MC(n=bad, p=2)
    with pytest.raises(ValueError, match="integer >= 1"):
        MC(n=2, p=bad)


def test_layout():
    m = MC(3, 2)
    assert m.size == 10 and MC(np.int64(3), 2) == m and hash(m) == hash(MC(3, 2))
    names = am.coordinate_names(m)
    assert names == ("alpha", "gamma", "A1", "A2", "A3", "B1", "B2", "B3", "C1", "C2")
    c = am.split(jnp.arange(10.0), m)
    assert float(c.alpha) == 0 and float(c.gamma) == 1
    np.testing.assert_array_equal(c.A, [2, 3, 4])
    np.testing.assert_array_equal(c.B, [5, 6, 7])
    np.testing.assert_array_equal(c.C, [8, 9])
    with pytest.raises(ValueError, match="shape"):
        am.split(jnp.zeros(8), m)


# ---- quadrature and kinematics ---------------------------------------------------------


@pytest.mark.parametrize("modes", [MC(1, 1), MC(2, 2), MC(5, 4), MC(8, 6)])
def test_quadrature_rule_is_converged(modes):
    """The rule's N nodes against 2 N: energies equal to rounding (elastic amplitudes
    0.1, so that the quartic (U_xi^2 + W_xi^2)^2 part of eps^2 matters).  Measured:
    below 1e-14 relative with NumPy 2 / jax 0.10, 1.2e-14 to 1.4e-14 with NumPy 1.26.4 /
    jax 0.6.2 (the oldest supported then; jax 0.7.2 / NumPy 2.0.2 now, where the suite
    passes); an under-resolved rule errs by orders more."""
    rng = np.random.default_rng(1)
    N2 = 2 * modes.quadrature_nodes
    for _ in range(3):
        q, qd = _state(rng, modes, 0.1)
        for f, args in (
            (am.kinetic_energy, (q, qd, NU)),
            (am.gravity_potential, (q, NU)),
            (am.strain_energy, (q, WC2)),
        ):
            a, b = float(f(*args, modes)), float(f(*args, modes, N2))
            assert abs(a - b) <= 1e-13 * abs(b), (f.__name__, a, b)


def _kinetic_orbital_frame(q, qd, nu, modes):
    """1/2 int |r' + x0 x r|^2 dm from the orbital-frame positions, by jvp."""
    _, wq = am.quadrature(modes)
    (r, r_s), (rd, rd_s) = jax.jvp(lambda x: am.positions(x, modes), (q,), (qd,))
    w = jnp.array([1.0, 0.0, 0.0])
    v = rd + jnp.cross(w[None, :], r)
    v_s = rd_s + jnp.cross(w, r_s)
    return 0.5 * nu * jnp.sum(jnp.asarray(wq) * jnp.sum(v * v, axis=1)) + 0.5 * v_s @ v_s


def test_kinetic_energy_forms_agree():
    modes = MC(3, 2)
    rng = np.random.default_rng(2)
    for _ in range(4):
        q, qd = _state(rng, modes)
        a = float(am.kinetic_energy(q, qd, NU, modes))
        b = float(_kinetic_orbital_frame(q, qd, NU, modes))
        assert abs(a - b) <= 1e-14 * abs(b)


@pytest.mark.parametrize("modes", [MC(1, 1), MC(2, 2), MC(4, 3), MC(6, 5)])
def test_mass_matrix_symmetric_positive_definite(modes):
    rng = np.random.default_rng(3)
    for _ in range(4):
        q, _ = _state(rng, modes)
        M = np.asarray(mass_matrix(q, NU, modes))
        assert np.abs(M - M.T).max() <= 1e-15 * np.abs(M).max()
        w = np.linalg.eigvalsh(M)
        assert w.min() > 0, w
        # it is the Hessian of T in q': T(q, q') = 1/2 q'.M q' + linear + T0
        qd = jnp.asarray(rng.normal(size=modes.size))
        t2 = am.kinetic_energy(q, qd, NU, modes) + am.kinetic_energy(q, -qd, NU, modes)
        t2 = 0.5 * t2 - am.kinetic_energy(q, 0 * qd, NU, modes)
        assert float(t2) == pytest.approx(0.5 * float(qd @ M @ qd), rel=1e-12)


# ---- n = p = 2: the independent Lagrangian reference -----------------------------------


def test_equals_reference_lagrangian_at_2_2():
    """Same physics, separately written code: equal to round-off at random states."""
    modes = MC(2, 2)
    rng = np.random.default_rng(4)
    for _ in range(5):
        q, qd = _state(rng, modes)
        for a, b in (
            (am.kinetic_energy(q, qd, NU, modes), ref.kinetic_energy(q, qd, NU)),
            (am.gravity_potential(q, NU, modes), ref.gravity_potential(q, NU)),
            (am.strain_energy(q, WC2, modes), ref.strain_energy(q, WC2)),
        ):
            assert abs(float(a - b)) <= 1e-13 * max(1.0, abs(float(b)))
        M, Mr = mass_matrix(q, NU, modes), ref.mass_matrix(q, NU)
        np.testing.assert_allclose(M, Mr, rtol=0, atol=1e-14 * float(jnp.abs(Mr).max()))
        a, b = accelerations(q, qd, NU, WC2, modes), ref.lagrangian_accelerations(q, qd, NU, WC2)
        # q'' reaches 1e5 (elastic rows, omega_c^2 x strain / nu): relative round-off
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-13 * float(jnp.abs(b).max()))


# ---- n = p = 2: the package's A1-A8, first order ---------------------------------------


def _rigid(rng):
    q, qd, qdd = np.zeros(8), np.zeros(8), np.zeros(8)
    q[0] = rng.uniform(0.0, 2 * math.pi)
    q[1] = rng.uniform(-1.0, 1.0)
    qd[:2] = rng.normal(size=2) * 0.7
    qdd[:2] = rng.normal(size=2)
    return qdd, q, qd


def _audit(nu, wc2, rng, amplitudes):
    """max |A1-A8 residual + omissions - this model's residual| (paper row scaling) and
    the same without the omissions, for elastic coordinates scaled by each amplitude."""
    modes = MC(2, 2)
    qdd0, q0, qd0 = _rigid(rng)
    el = rng.normal(size=18)
    S = ref.paper_row_scaling(nu)
    with_om, without = [], []
    for e in amplitudes:
        qdd, q, qd = (jnp.asarray(x) for x in (qdd0.copy(), q0.copy(), qd0.copy()))
        q, qd, qdd = (
            q.at[2:].set(e * el[:6]),
            qd.at[2:].set(e * el[6:12]),
            qdd.at[2:].set(e * el[12:]),
        )
        mine = S @ el_residual(qdd, q, qd, nu, wc2, modes)
        d = PAPER["corrected"](qdd, q, qd, nu, wc2) - mine
        without.append(float(jnp.abs(d).max()))
        with_om.append(float(jnp.abs(d + documented_omissions(qdd, q, qd, nu)).max()))
    return np.array(with_om), np.array(without)


@pytest.mark.parametrize("group", ["100km", "10km"])
def test_first_order_agreement_with_a1_a8(group):
    """A1-A8 = this model + O(e^2) once the documented first-order omissions are added.

    The omitted classes (tests/test_lagrangian.py `documented_omissions`): tidal and
    centrifugal coupling of the transverse amplitudes into pitch and roll (A1, A2), the
    C x rigid-forcing terms (stretch times pitch/roll accelerations and gravity
    gradient) in every row, the tidal/centrifugal stiffness of the transverse modes and
    their centripetal/tidal cross coupling (A3-A6), and the load on the stretch plus
    the transverse couplings of A7, A8.
    """
    nu, wc2 = _groups(LENGTHS[group])
    rng = np.random.default_rng(5)
    amps = np.array([1e-2, 5e-3, 2.5e-3, 1.25e-3])
    for _ in range(3):
        # at e = 0 the two agree exactly (rigid body and rigid forcing)
        zero, _ = _audit(nu, wc2, np.random.default_rng(rng.integers(1 << 30)), [0.0])
        assert zero[0] < 1e-13, zero
        w, wo = _audit(nu, wc2, rng, amps)
        slope_w = np.polyfit(np.log(amps), np.log(w), 1)[0]
        slope_wo = np.polyfit(np.log(amps), np.log(wo), 1)[0]
        assert 1.99 < slope_w < 2.01, (w, slope_w)
        assert 0.98 < slope_wo < 1.02, (wo, slope_wo)
        assert w[-1] < 1e-2 * wo[-1]


# ---- conservation ----------------------------------------------------------------------


@pytest.mark.parametrize("modes, tol", [(MC(2, 2), 1e-10), (MC(4, 1), 1e-12)])
def test_jacobi_integral_conserved(modes, tol):
    """Free, undamped, fixed length, 100 km groups: 10 orbits (theta = 20 pi), Dopri8,
    rtol = atol = tol.  Perturbation about the exact equilibrium: 0.1 rad in pitch
    and roll, 1e-3 in A, B, 1e-5 in C (the static C1 is 4e-3), rates alike.  Drift of
    the Jacobi integral relative to the perturbation energy h(0) - h(eq): < 1e-9
    (measured 5.5e-13 at (2, 2); at (4, 1) the drift falls with tol, 1.5e-9 over two
    orbits at 1e-10, so it is integration error; (3, 3) gave 4e-11 at 1e-10 but needs
    35,000 steps, too slow for the suite)."""
    qe = am.equilibrium(NU, WC2, modes)
    rng = np.random.default_rng(6)
    n = modes.n
    scale = np.concatenate([[0.1, 0.1], np.full(2 * n, 1e-3), np.full(modes.p, 1e-5)])
    q0 = qe + jnp.asarray(scale * rng.normal(size=modes.size))
    qd0 = jnp.asarray(scale * rng.normal(size=modes.size))
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(am.vector_field),
        diffrax.Dopri8(),
        t0=0.0,
        t1=20 * math.pi,
        dt0=1e-3,
        y0=jnp.concatenate([q0, qd0]),
        args=(NU, WC2, modes),
        saveat=diffrax.SaveAt(ts=jnp.linspace(0.0, 20 * math.pi, 41)),
        stepsize_controller=diffrax.PIDController(rtol=tol, atol=tol),
        max_steps=200_000,
    )
    s = modes.size
    h = jax.vmap(lambda y: jacobi(y[:s], y[s:], NU, WC2, modes))(sol.ys)
    h_eq = float(jacobi(qe, jnp.zeros(s), NU, WC2, modes))
    de = float(h[0]) - h_eq
    assert de > 0  # a stable equilibrium: h is a minimum there
    drift = float(jnp.abs(h - h[0]).max()) / de
    print(f"{modes}: Jacobi drift {drift:.2e} of the perturbation energy {de:.3e}")
    assert drift < 1e-9
    # the motion left the equilibrium region: the pitch and roll amplitudes stay O(0.1)
    assert float(jnp.abs(sol.ys[:, 0] - math.pi).max()) > 0.05


# ---- linearization and natural frequencies ----------------------------------------------


def test_linearization_equals_jacobian_of_vector_field():
    """The closed form (M, G, K) against central differences of the vector field
    (step 1e-6: truncation ~ 1e-12, round-off ~ 1e-10 of max |A|)."""
    modes = MC(2, 2)
    lin = am.linearize(NU, WC2, modes)
    y = jnp.concatenate([lin.q_eq, jnp.zeros(modes.size)])
    f = jax.jit(lambda x: am.vector_field(0.0, x, (NU, WC2, modes)))
    h = 1e-6
    cols = [(f(y.at[k].add(h)) - f(y.at[k].add(-h))) / (2 * h) for k in range(2 * modes.size)]
    A = jnp.stack(cols, axis=1)
    np.testing.assert_allclose(lin.A, A, rtol=0, atol=1e-8 * float(jnp.abs(A).max()))
    np.testing.assert_allclose(lin.G, -lin.G.T, atol=0)
    np.testing.assert_allclose(lin.K, lin.K.T, rtol=0, atol=1e-12 * float(jnp.abs(lin.K).max()))
    # it is an equilibrium: zero static force, and q'' = 0 there
    force = jax.grad(am.effective_potential)(lin.q_eq, NU, WC2, modes)
    assert float(jnp.abs(force).max()) < 1e-13
    assert float(jnp.abs(f(y)).max()) < 1e-9


def _frequencies(f):
    """pitch, roll, 3 out-of-plane, 3 in-plane transverse, 2 longitudinal."""
    return np.array(
        [f["pitch"], f["roll"], *f["out_of_plane"][:3], *f["in_plane"][:3], *f["longitudinal"][:2]]
    )


def _bead_frequencies(nu, wc2):
    """Bead chain, N = 40 and 80, Richardson-extrapolated (error O(1/N^2))."""
    f1 = _frequencies(beads.natural_frequencies(nu, wc2, 40))
    f2 = _frequencies(beads.natural_frequencies(nu, wc2, 80))
    return f2 + (f2 - f1) / 3.0


@pytest.mark.parametrize("length", LENGTHS)
def test_natural_frequencies_converge_to_beads(length):
    """(n, p) = (3, 2) and (5, 4) against the bead chain; measured (5, 4) errors
    < 1e-5 at 100 km (transverse) and < 1e-6 at 10 km and 250 m, (3, 2) errors up to
    1.2e-3 (third transverse, 100 km) and 3-4 % (second longitudinal, p = 2)."""
    nu, wc2 = _groups(LENGTHS[length])
    b = _bead_frequencies(nu, wc2)
    coarse = _frequencies(am.natural_frequencies(nu, wc2, MC(3, 2)))
    fine = _frequencies(am.natural_frequencies(nu, wc2, MC(5, 4)))
    e_coarse, e_fine = np.abs(coarse / b - 1), np.abs(fine / b - 1)
    print(length, "beads", b, "\n(3,2)", e_coarse, "\n(5,4)", e_fine)
    assert np.all(e_fine < 1e-2)  # the bound
    assert np.all(e_fine < 1e-4)  # what it reaches
    # converges with (n, p), up to the bead reference's own error (~ 4e-7 at 250 m)
    assert np.all(e_fine <= e_coarse + 1e-6)
    assert e_coarse[-1] > 1e-2  # p = 2 misses the second longitudinal mode by > 1 %
    # rigid-body limits: roll 2, pitch sqrt(3), lowered by ~2/omega_c^2 (elastic stretch)
    assert fine[1] == pytest.approx(2.0, abs=1e-12)
    assert 0.99 * math.sqrt(3) < fine[0] < math.sqrt(3)
    # the SI form: the same in rad/s
    si = am.natural_frequencies_si(paper_params(), LENGTHS[length], MC(5, 4))
    np.testing.assert_allclose(_frequencies(si), fine * paper_params().orbit_rate, rtol=1e-14)


def _bead_end_strains(nu, wc2, N):
    """Strains at xi = 0 and 1 of the bead chain's radial equilibrium: its segment
    strains (at the segment midpoints) extrapolated linearly to the ends (O(1/N^2))."""
    x = beads.equilibrium(nu, wc2, N)
    e = np.asarray(beads.strains(jnp.asarray(x).reshape(N, 3)))
    return np.array([1.5 * e[0] - 0.5 * e[1], 1.5 * e[-1] - 0.5 * e[-2]])


@pytest.mark.parametrize("length", LENGTHS)
def test_end_tensions_converge_to_beads(length):
    """The end tensions (EA times the end strains, `assumed_modes_system.end_strains`)
    of the radial equilibrium at fixed length against the bead chain (N = 40 and 80,
    Richardson-extrapolated): p = 1 misses by up to 13 % at 100 km (its one shape
    xi cannot bend the strain along the tether); measured at p = 2: < 6e-6; at
    p >= 3: < 5e-10 (the bead reference's own error)."""
    nu, wc2 = _groups(LENGTHS[length])
    b1, b2 = _bead_end_strains(nu, wc2, 40), _bead_end_strains(nu, wc2, 80)
    b = b2 + (b2 - b1) / 3.0
    assert b[0] > b[1] > 0  # tension falls from the shuttle to the subsatellite

    def err(n, p):
        m = MC(n, p)
        e = np.array([float(v) for v in ams.end_strains(am.equilibrium(nu, wc2, m), m)])
        return np.abs(e / b - 1)

    coarse, two, fine = err(2, 1), err(2, 2), err(5, 4)
    print(length, "beads", b, "\np=1", coarse, "\np=2", two, "\n(5,4)", fine)
    assert np.all(fine < 1e-2)  # the bound
    assert np.all(fine < 1e-8) and np.all(two < 1e-5)  # what it reaches
    assert np.all(fine <= two + 1e-9) and np.all(two < coarse)  # converges with p
    assert coarse.max() > 1e-4


# ---- transformations -------------------------------------------------------------------


def test_vmap():
    modes = MC(3, 2)
    rng = np.random.default_rng(7)
    qs, qds = zip(*(_state(rng, modes) for _ in range(3)), strict=True)
    Q, QD = jnp.stack(qs), jnp.stack(qds)
    batched = jax.vmap(lambda q, qd: accelerations(q, qd, NU, WC2, modes))(Q, QD)
    for k in range(3):
        np.testing.assert_allclose(
            batched[k], accelerations(Q[k], QD[k], NU, WC2, modes), rtol=1e-13
        )


def test_grad():
    """d/dnu of the pitch acceleration at a fixed state, against central differences."""
    modes = MC(2, 1)
    q, qd = _state(np.random.default_rng(8), modes, 0.05)

    @jax.jit
    def f(nu):
        return am.accelerations(q, qd, nu, WC2, modes)[0]

    g = float(jax.jit(jax.grad(f))(NU))
    h = 1e-5
    fd = (float(f(NU + h)) - float(f(NU - h))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-6)
    assert abs(g) > 1e-3


# ---- variable length (reel-in) ---------------------------------------------------------

reel_residual = jax.jit(am.reel_in_residual, static_argnums=7)
reel_accelerations = jax.jit(am.reel_in_accelerations, static_argnums=6)


def test_reel_in_residual_is_euler_lagrange_at_fixed_length():
    """The Galerkin projection of Newton's law equals Euler-Lagrange at eta' = 0."""
    modes = MC(3, 2)
    rng = np.random.default_rng(9)
    for _ in range(3):
        q, qd = _state(rng, modes)
        qdd = jnp.asarray(rng.normal(size=modes.size))
        a = reel_residual(qdd, q, qd, 0.0, 0.0, NU, WC2, modes)
        b = el_residual(qdd, q, qd, NU, WC2, modes)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-14 * float(jnp.abs(b).max()))
    # and the accelerations solve it, at fixed and at variable length
    for ep, epp in ((0.0, 0.0), (-0.2, 0.05)):
        x = reel_accelerations(q, qd, ep, epp, NU, WC2, modes)
        r = reel_residual(x, q, qd, ep, epp, NU, WC2, modes)
        scale = float(jnp.abs(reel_residual(0 * x, q, qd, ep, epp, NU, WC2, modes)).max())
        assert float(jnp.abs(r).max()) < 1e-13 * scale
    np.testing.assert_allclose(
        reel_accelerations(q, qd, 0.0, 0.0, NU, WC2, modes),
        accelerations(q, qd, NU, WC2, modes),
        rtol=0,
        atol=1e-13 * float(jnp.abs(x).max()),
    )


def _paper_reel(qdd, eta_pp, q, qd, eta_p, nu, wc2):
    f = jnp.asarray
    nd = NDGroups(nu=f(nu), omega_c2=f(wc2), Omega2=f(wc2 / nu), F=f(0.0), G=f(1.0))
    return residual(qdd, eta_pp, q, qd, eta_p, nd, jnp.zeros(8), ModelOptions())


def _reel_omissions(q, qd, eta_p, eta_pp, nu):
    """(exact - A1-A8) at first order in e, the terms in eta' and eta'' (paper rows).

    Derived here (the first-order Jacobian of the difference identifies them; the
    coefficients are the integrals below) and, where noted, listed in the notes:

    * A1, A2: the subsatellite's 2 eta' C (notes sec. 1, A1 (ii) and A2 item 4: the
      printed (C' + eta' C) should be (C' + 2 eta' C)).
    * A3-A6: the convective part of the Coriolis forcing by the stretch (notes sec. 1,
      A3: printed -2k gamma'[C1' + (1 - 6/pi^2)(C2' - 2 eta' C2)] against the
      first-principles -2k gamma'[C1' + 2 eta' C1 + (1 - 6/pi^2) C2' + eta' C2]), and
      its analogues: eta' x_m with x_1 = 2 C1 + (3 - 12/pi^2) C2, x_2 = 3 C2.
    * A7, A8: the same terms, transposed (the C_l-rows get 2 k nu eta' times the
      coefficient of C_l in x_m, on (1 + alpha') c gamma B_m - gamma' A_m), and the
      tether's stretch carried by the reel:
      nu int psi_l [eta'' (V + (1 - xi) V_xi) + eta'^2 (V + (1 - xi) V_xi
      + (1 - xi)^2 V_xi_xi)] dxi (the paper keeps only the subsatellite's C (eta'' +
      eta'^2) of it).
    """
    k = math.sqrt(2.0) / math.pi
    a1, a2, b1, b2, c1, c2 = (q[i] for i in range(2, 8))
    cg = jnp.cos(q[1])
    ap, dga = 1.0 + qd[0], qd[1]
    cs = c1 + c2
    r3 = 3.0 - 12.0 / math.pi**2
    x1 = eta_p * (2.0 * c1 + r3 * c2)  # mode 1
    x2 = 3.0 * eta_p * c2  # mode 2
    w1 = ap * cg * b1 - dga * a1
    w2 = ap * cg * b2 - dga * a2
    e2 = eta_p**2
    row_c1 = nu * (
        0.5 * (eta_pp + e2) * c1
        + (7.0 / 20.0 * eta_pp + 11.0 / 20.0 * e2) * c2
        + 4.0 * k * eta_p * w1
    )
    row_c2 = nu * (
        0.25 * (eta_pp + e2) * c1
        + (3.0 / 14.0 * eta_pp + 19.0 / 70.0 * e2) * c2
        + 2.0 * k * r3 * eta_p * w1
        - 3.0 * k * eta_p * w2
    )
    return jnp.stack(
        [
            2.0 * eta_p * ap * cg**2 * cs,
            2.0 * eta_p * dga * cs,
            -2.0 * k * dga * x1,
            k * dga * x2,
            2.0 * k * ap * cg * x1,
            -k * ap * cg * x2,
            row_c1,
            (row_c1 - row_c2) / nu,
        ]
    )


@pytest.mark.parametrize("group", ["100km", "10km"])
def test_reel_in_terms_of_a1_a8(group):
    """n = p = 2 with eta' and eta'' against A1-A8 (circular orbit, no forces).

    * e = 0 (any rigid state, eta' in [-0.3, 0.3], eta'' in [-0.2, 0.2]): equal to
      round-off, the rigid reel-in terms (2 eta'(1 + nu/2)/(1 + nu/3), the Lambda and
      eta'' loads, A8's 1/4) included.
    * first order in e: equal once the fixed-length omissions (`documented_omissions`)
      and the reel-in omissions (`_reel_omissions`) are added, i.e. every transport
      coefficient the paper keeps (3 eta', 8/3 eta', the eta'^2 and eta'' coefficients
      of A3-A6, 6 eta' - F, 4 k nu (Lambda A1 + eta' A1'), (2 + nu) eta' C1',
      (2 + 7 nu/10) eta' C2', ...) is reproduced, and what it drops is listed.
    * remainder O(e^2): slope 2 in the amplitude.
    """
    nu, wc2 = _groups(LENGTHS[group])
    S = ref.paper_row_scaling(nu)
    modes = MC(2, 2)

    def diff(e, qdd0, q0, qd0, ep, epp):
        q, qd, qdd = q0.at[2:].set(e[:6]), qd0.at[2:].set(e[6:12]), qdd0.at[2:].set(e[12:])
        d = _paper_reel(qdd, epp, q, qd, ep, nu, wc2)
        d = d - S @ am.reel_in_residual(qdd, q, qd, ep, epp, nu, wc2, modes)
        return d + documented_omissions(qdd, q, qd, nu) + _reel_omissions(q, qd, ep, epp, nu)

    f = jax.jit(diff)
    jac = jax.jit(jax.jacfwd(diff))
    rng = np.random.default_rng(10)
    amps = np.array([1e-2, 5e-3, 2.5e-3, 1.25e-3])
    for _ in range(4):
        qdd0, q0, qd0 = (jnp.asarray(x) for x in _rigid(rng))
        ep, epp = rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2)
        d0 = f(jnp.zeros(18), qdd0, q0, qd0, ep, epp)
        assert float(jnp.abs(d0).max()) < 1e-13, d0
        J = np.asarray(jac(jnp.zeros(18), qdd0, q0, qd0, ep, epp))
        # rows A7, A8 carry the elastic C-stiffness (omega_c^2, and Omega^2 in A8):
        # their round-off scales with it
        np.testing.assert_allclose(J[:6], 0.0, atol=1e-12)
        np.testing.assert_allclose(J[6:], 0.0, atol=1e-12 * wc2 / nu)
        el = jnp.asarray(rng.normal(size=18))
        err = [float(jnp.abs(f(a * el, qdd0, q0, qd0, ep, epp)).max()) for a in amps]
        slope = np.polyfit(np.log(amps), np.log(err), 1)[0]
        assert 1.99 < slope < 2.01, (err, slope)


# ---- retrievals: thrusters, drag and length schedules (assumed_modes_system) ---------


def _system(name, **params):
    sc = get_scenario(name)
    return sc, System(paper_params(**params), sc.control, sc.schedule, sc.options)


@pytest.mark.parametrize(
    "name, L",
    [("fig4", 15e3), ("fig4", 50e3), ("fig2", 30e3), ("fig3", 5e3)],
    ids=["fig4-thrusters", "fig4-eq17", "fig2", "fig3-eq18"],
)
def test_retrieval_field_at_2_2_equals_a1_a8_without_elastic_amplitude(name, L):
    """n = p = 2, zero elastic amplitudes, pitch and roll off the vertical with rates:
    the thrusters (saturated Eqs. 13/15/16 below L_on), the subsatellite's drag and the
    closed-loop length laws (Eq. 17 at 50 km: eta' depends on the state, so eta''
    depends on q'') give the q'' of A1-A8 to round-off (measured < 1e-13)."""
    _, sys = _system(name)
    modes = MC(2, 2)
    eta = math.log(L / sys.params.L_initial)
    q8 = jnp.array([math.pi + 0.2, 0.05, 0, 0, 0, 0, 0, 0.0])
    qd8 = jnp.array([0.01, -0.02, 0, 0, 0, 0, 0, 0.0])
    y = paper_state(q8, qd8).at[ETA].set(eta)
    ref_f = np.asarray(paper_field(0.3, y, sys))
    qdd, eta_p, T = ams.accelerations_and_thrusts(0.3, q8, qd8, jnp.asarray(eta), sys, modes)
    np.testing.assert_allclose(np.asarray(qdd), ref_f[8:16], rtol=0, atol=1e-12)
    assert float(eta_p) == pytest.approx(float(ref_f[ETA]), rel=1e-14)
    if name != "fig4" or L < 20e3:
        assert np.all(np.abs(np.asarray(T)[:2]) > 0.05)  # the thrusters act here


@pytest.mark.parametrize("L", [40e3, 3e3])
def test_tether_drag_at_2_2_is_a1_a8s_without_elastic_amplitude(L):
    """`ModelOptions.tether_drag`: at (2, 2) and zero elastic amplitude the generalized
    forces of the tether's drag are A1-A8's P (`aerodynamic_forces` with minus without
    the option), the transverse rows times nu (the assumed-modes rows' units), and the
    field with it equals A1-A8's with it; the drag is not negligible there."""
    from tether_jax.model import aerodynamic_forces, context

    sc = get_scenario("fig2", options=ModelOptions(tether_drag=True))
    sys_ = System(paper_params(), sc.control, sc.schedule, sc.options)
    modes = MC(2, 2)
    eta = math.log(L / sys_.params.L_initial)
    q8 = jnp.array([math.pi + 0.2, 0.05, 0, 0, 0, 0, 0, 0.0])
    qd8 = jnp.array([0.01, -0.02, 0, 0, 0, 0, 0, 0.0])
    ctx = context(sys_, 0.3, q8, qd8, jnp.asarray(eta))
    Q = np.asarray(ams._tether_drag_forces(0.3, q8, q8, qd8, ctx, sys_, modes))
    args = (sys_.params, ctx.orbit, 0.3, q8, qd8, ctx.eta_p, ctx.L)
    P = np.asarray(aerodynamic_forces(*args, sc.options)) - np.asarray(
        aerodynamic_forces(*args, ModelOptions())
    )
    nu = float(ctx.nd.nu)
    expected = P * np.array([1, 1, nu, nu, nu, nu, 1, 1])
    np.testing.assert_allclose(Q, expected, rtol=1e-12, atol=1e-14 * np.abs(expected).max())
    assert np.abs(P[2:6]).max() > 0 and np.abs(P[:2]).max() > 0
    y = paper_state(q8, qd8).at[ETA].set(eta)
    ref_f = np.asarray(paper_field(0.3, y, sys_))
    qdd, _, _ = ams.accelerations_and_thrusts(0.3, q8, qd8, jnp.asarray(eta), sys_, modes)
    np.testing.assert_allclose(np.asarray(qdd), ref_f[8:16], rtol=0, atol=1e-12)


def test_subsatellite_forces_are_eq8_at_2_2():
    """Q = J_s^T F / (m_s L thetadot^2) of a thrust vector at a state with elastic
    amplitudes equals Eq. 8's S (`control_forces`) in the alpha and gamma rows and
    T_c in both C rows (A8 is the C1 row minus the C2 row: S_c2 = 0 there); the
    transverse rows get nothing (the shapes vanish at the subsatellite)."""
    _, sys = _system("fig2")
    modes = MC(2, 2)
    q = jnp.array([math.pi + 0.3, -0.1, 2e-3, -1e-3, 3e-3, 1e-3, 4e-3, -1e-3])
    L = 12e3
    Tn = jnp.array([1.3, -0.7, 0.4])
    scale = force_scale(sys.params, L, orbit_at(sys.params, 0.0).thetadot)
    i, j, k = am.frame(q[0], q[1])
    F = Tn[0] * k + Tn[1] * i + Tn[2] * j
    Q = np.asarray(ams._subsatellite_jacobian(q, modes).T @ (F / scale))
    S = np.asarray(control_forces(Tn, q, scale))
    np.testing.assert_allclose(Q[:2], S[:2], rtol=1e-14)
    np.testing.assert_allclose(Q[2:6], 0.0, atol=1e-18)
    np.testing.assert_allclose(Q[6:], [S[6], S[6]], rtol=1e-14)


@pytest.mark.parametrize("modes", [MC(2, 2), MC(3, 4)])
def test_retrieval_accelerations_solve_the_residual(modes):
    """The rank-one update for eta''(q'') (Eq. 17's closed loop at 50 km) gives the q''
    at which `retrieval_residual` vanishes, and equals the solve with the residual's
    Jacobian built by forward mode."""
    _, sys = _system("fig4")
    rng = np.random.default_rng(3)
    q = jnp.asarray(np.concatenate([[math.pi + 0.2, 0.05], rng.normal(size=modes.size - 2) * 1e-3]))
    qd = jnp.asarray(rng.normal(size=modes.size) * 1e-3)
    eta = jnp.asarray(math.log(0.5))
    qdd, _, _ = ams.accelerations_and_thrusts(0.2, q, qd, eta, sys, modes)
    r = ams.retrieval_residual(0.2, q, qd, eta, sys, modes)
    zero = jnp.zeros_like(q)
    direct = jnp.linalg.solve(jax.jacfwd(r)(zero), -r(zero))
    np.testing.assert_allclose(np.asarray(qdd), np.asarray(direct), rtol=1e-10, atol=1e-14)
    assert float(jnp.max(jnp.abs(r(qdd)))) < 1e-10 * float(jnp.max(jnp.abs(r(zero))))


def test_paper_view_and_end_strains():
    """The view keeps alpha, gamma, the first two modes per plane and C1, and sums the
    higher longitudinal modes into C2 (C1 + C2 = the subsatellite's stretch); the end
    strains at (2, 2) are `model.end_strains`; at (3, 3), eps(1) = C1 + 3 C2 + 5 C3 plus
    the bowing term."""
    from tether_jax.model import end_strains as paper_strains

    q = jnp.array([3.0, 0.1, 1e-3, 2e-3, 3e-3, -1e-3, 4e-3, 5e-4])
    np.testing.assert_allclose(
        np.asarray(ams.end_strains(q, MC(2, 2))), np.asarray(paper_strains(q)), rtol=1e-14
    )
    m = MC(3, 3)
    q3 = jnp.array([3.0, 0.1, 1e-3, 2e-3, 5e-4, 3e-3, -1e-3, 2e-4, 4e-3, 5e-4, -2e-4])
    v = np.asarray(ams.paper_view(q3, m))
    np.testing.assert_allclose(v, [3.0, 0.1, 1e-3, 2e-3, 3e-3, -1e-3, 4e-3, 3e-4], rtol=1e-14)
    e0, e1 = (float(e) for e in ams.end_strains(q3, m))
    s0 = math.sqrt(2) * math.pi * np.array([1, 2, 3])  # dphi_m(0)
    s1 = s0 * np.array([-1, 1, -1])  # dphi_m(1)
    A, B = np.array([1e-3, 2e-3, 5e-4]), np.array([3e-3, -1e-3, 2e-4])
    assert e0 == pytest.approx(4e-3 + 0.5 * ((s0 @ A) ** 2 + (s0 @ B) ** 2), rel=1e-13)
    bow1 = 0.5 * ((s1 @ A) ** 2 + (s1 @ B) ** 2)
    assert e1 == pytest.approx(4e-3 + 3 * 5e-4 + 5 * -2e-4 + bow1, rel=1e-13)
    y0 = ams.initial_state(jnp.arange(8.0), -jnp.arange(8.0), m)
    np.testing.assert_allclose(np.asarray(ams.paper_view(y0[: m.size], m)), np.arange(8.0))
    assert y0.shape == (ams.state_size(m),) and float(y0[m.size + 9]) == -7.0


def test_unsupported_options_are_refused():
    """An eccentric orbit, Kelvin-Voigt and the quasi-static model: a ValueError naming
    what is not modelled, before any compute."""
    from tether_jax.solve import simulate_assumed_modes

    sc = get_scenario("fig4")
    cases = [
        (paper_params(eccentricity=0.01), sc, "circular"),
        (paper_params(), get_scenario("fig4", options=ModelOptions(kelvin_voigt=True)), "Kelvin"),
        (
            paper_params(),
            get_scenario("fig4", options=ModelOptions(longitudinal="quasi_static")),
            "quasi_static",
        ),
    ]
    for params, scenario, needle in cases:
        with pytest.raises(ValueError, match=needle):
            simulate_assumed_modes(params, scenario, MC(2, 2))
    with pytest.raises(ValueError, match="ModeCounts"):
        simulate_assumed_modes(paper_params(), sc, (2, 2))


# a short window of Fig. 2 (thrusters on from the start), tight tolerances
_WINDOW = 0.05


def _window_cfg():
    from tether_jax.solve import SolverConfig

    return SolverConfig(rtol=1e-10, atol=1e-12, max_steps=4000)


def _tight_cfg():
    from tether_jax.solve import SolverConfig

    return SolverConfig(rtol=1e-12, atol=1e-14, max_steps=20000)


def test_retrieval_window_under_vmap_equals_the_loop():
    """`assumed_modes_state_at` of three initial pitch angles, vmapped, equals three
    separate calls to 1e-7 relative (measured 3e-9: not bit for bit, as rounding in the
    vectorized error norm moves the adaptive steps; rtol is 1e-10 here)."""
    import equinox as eqx

    from tether_jax.solve import assumed_modes_state_at

    sc = get_scenario("fig2")
    modes = MC(3, 2)
    alphas = jnp.array([3.3, 3.4, 3.5])
    f = jax.jit(
        lambda a: assumed_modes_state_at(
            paper_params(),
            eqx.tree_at(lambda s: s.q0, sc, sc.q0.at[0].set(a)),
            modes,
            _WINDOW,
            _window_cfg(),
        )
    )
    batch = np.asarray(jax.vmap(f)(alphas))
    loop = np.stack([np.asarray(f(a)) for a in alphas])
    np.testing.assert_allclose(batch, loop, rtol=1e-7, atol=1e-12)
    assert np.all(batch[:, -3:].sum(axis=1) > 0)  # impulse accumulated in the window


def test_retrieval_window_gradient_matches_central_differences():
    """d(total impulse at theta = 0.05)/d m_s through the diffrax solve of the
    assumed-modes retrieval ((3, 2) modes, Fig. 2) against central differences
    (h = 1e-4 m_s).  Measured: 1.0e-5 relative at rtol = 1e-12 (1.2e-4 at 1e-10: the
    gradient is that of the discrete solve, and the gap falls with the tolerance)."""
    from tether_jax.solve import assumed_modes_state_at

    sc = get_scenario("fig2")
    modes = MC(3, 2)

    @jax.jit
    def impulse(m_s):
        y = assumed_modes_state_at(paper_params(m_s=m_s), sc, modes, _WINDOW, _tight_cfg())
        return jnp.sum(y[-3:])

    m0 = 170.0
    g = float(jax.grad(impulse)(m0))
    h = 1e-4 * m0
    fd = (float(impulse(m0 + h)) - float(impulse(m0 - h))) / (2 * h)
    assert g == pytest.approx(fd, rel=3e-5) and abs(g) > 1.0


# ---- the sweep and tuning machinery (issue 17, item 4) ----------------------------------

# Fig. 4's dispersions, 100 km -> 15 km (the Eq. 17 phase, the switch-on at 20 km and 5 km
# of thruster control; a 2 N limit makes the alpha thruster saturate), (2, 2) modes
_SHORT = {"params.L_final": 15e3, "params.thrust_limit": 2.0}


def _short_spec(modes="2x2", samples=2):
    import dataclasses

    from tether_jax import sweep

    spec = sweep.load_spec("examples/sweeps/fig4-dispersions.toml")
    return dataclasses.replace(
        spec, samples=samples, chunk=samples, set={**spec.set, **_SHORT}, modes=modes
    )


def test_sweep_spec_modes_is_validated_and_kept():
    import dataclasses

    from tether_jax import sweep

    spec = _short_spec(" 2X2 ")
    assert spec.modes == "2x2" and spec.mode_counts == MC(2, 2)
    assert sweep.SweepSpec.from_dict(spec.to_dict()) == spec  # the TOML/JSON round trip
    plain = dataclasses.replace(spec, modes=None)
    assert "modes" not in plain.to_dict()  # A1-A8 specs (and their store hashes) unchanged
    assert plain.spec_hash != spec.spec_hash and plain.mode_counts is None
    # the sweep report says which model ran
    from tether_jax.sweep.report import _model_line

    assert "assumed-modes tether, 2 transverse modes per plane" in _model_line(spec.to_dict())
    assert _model_line(plain.to_dict()).startswith("Model: the paper's A1-A8")
    for bad, needle in (("2y2", "NxP"), ("0x2", ">= 1"), (3, "string")):
        with pytest.raises(sweep.SweepSpecError, match=needle):
            _short_spec(bad)
    with pytest.raises(sweep.SweepSpecError, match="Kelvin-Voigt"):
        dataclasses.replace(spec, options={"kelvin_voigt": True})
    with pytest.raises(sweep.SweepSpecError, match="eccentricity"):
        dataclasses.replace(spec, set={**spec.set, "params.eccentricity": 0.01})


# the summary of the short sweep: set by the final-length event (to 1e-9), not sampled
# (NaN: nothing below 3 km, no slack), and the rest, compared at 5e-5 relative (a few
# solver tolerances: the steps differ)
_AT_THE_EVENT = ("retrieval_time_s", "retrieval_angle_rad", "orbits", "final_length_m")
_NOT_SAMPLED = (
    "slack_length_m",
    "min_tension_below_3km_N",
    "mean_tension_below_3km_N",
    "max_tension_below_3km_N",
)


@pytest.fixture(scope="module")
def short_sweep():
    """Two samples of the short spec as a sweep chunk and as single retrievals."""
    from tether_jax import sweep
    from tether_jax.solve import simulate_assumed_modes
    from tether_jax.solve._simulate import float_leaves_as_arrays

    spec = _short_spec()
    cols = sweep.run_samples(spec)
    cfg = spec.solver.config()
    singles = [
        simulate_assumed_modes(
            *float_leaves_as_arrays(*sweep.sample_inputs(spec, i)), MC(2, 2), cfg
        )
        for i in range(2)
    ]
    return spec, cols, singles


def test_sweep_with_assumed_modes_equals_single_retrievals(short_sweep):
    """A sweep chunk with `modes = "2x2"` (`simulate_assumed_modes_batch` under vmap, the
    summary from running monitors) gives each sample the summary of its own
    `simulate_assumed_modes` run (every step saved): the same retrieval up to how the
    rounding of the vectorized solve moves the adaptive steps (measured: 1359 against
    1376 steps, impulses within 1.2e-5 relative at rtol 1e-6, the event's time and
    length to 5e-13), and close to A1-A8 (the (2, 2) tether is A1-A8 plus the terms
    the paper drops)."""
    from tether_jax import simulate, sweep
    from tether_jax.solve import ASSUMED_MODES_SUMMARY_NAMES

    spec, cols, singles = short_sweep
    assert set(ASSUMED_MODES_SUMMARY_NAMES) <= set(cols)  # every summary name is a column
    assert list(cols["status_name"]) == ["reached_final_length"] * 2
    for i, r in enumerate(singles):
        assert r.status == int(cols["status"][i])
        assert abs(cols["num_steps"][i] - r.steps) < 0.05 * r.steps
        for k in _AT_THE_EVENT:
            assert cols[k][i] == pytest.approx(r.summary[k], rel=1e-9), k
        for k in sorted(set(ASSUMED_MODES_SUMMARY_NAMES) - set(_AT_THE_EVENT + _NOT_SAMPLED)):
            assert cols[k][i] == pytest.approx(r.summary[k], rel=5e-5), k
        for k in _NOT_SAMPLED:
            assert np.isnan(cols[k][i]) and np.isnan(r.summary[k])  # 15 km: none below 3 km
        assert cols["impulse_total_Ns"][i] > 1000.0  # the thrusters worked
        # measured: 3.1 % and 1.6 % below A1-A8 (the alpha thruster saturates at 2 N here)
        a = simulate(*sweep.sample_inputs(spec, i)).summary
        assert cols["impulse_total_Ns"][i] == pytest.approx(float(a["impulse_total_Ns"]), rel=5e-2)
        assert cols["retrieval_time_s"][i] == pytest.approx(float(a["retrieval_time_s"]), rel=1e-3)


def test_batch_monitors_fold_the_saved_steps(short_sweep):
    """The running monitors of the batched retrieval, replayed over the saved steps of a
    single run with the "below" region moved to 30 km (so the run crosses it), give the
    extrema and the trapezoid mean of the steps, computed here with NumPy."""
    from tether_jax import sweep
    from tether_jax.solve._assumed_modes import (
        AM_MONITOR_NAMES,
        _initial_monitors,
        _monitor_update,
        _system,
    )

    spec, _, singles = short_sweep
    r, modes, region = singles[0], MC(2, 2), 30e3
    h = r.history
    ys = np.concatenate([np.stack([h[k] for k in am.coordinate_names(modes)[2:]], axis=1)], axis=1)
    q = np.concatenate([np.stack([h["alpha_minus_pi"] + math.pi, h["gamma"]], axis=1), ys], axis=1)
    eta = np.log(h["L"] / float(paper_params().L_initial))
    y = np.zeros((q.shape[0], ams.state_size(modes)))
    y[:, : modes.size], y[:, 2 * modes.size] = q, eta
    p, sc = sweep.sample_inputs(spec, 0)
    sys_ = _system(p, sc)
    fold = jax.jit(_monitor_update(modes, region))
    m = _initial_monitors()
    for th, yi in zip(h["theta"], y, strict=True):
        m = fold(sys_, m, th, jnp.asarray(yi))
    m = dict(zip(AM_MONITOR_NAMES, np.asarray(m), strict=True))
    t0, t1 = h["tension_shuttle"], h["tension_subsatellite"]
    tmin, tmean = np.minimum(t0, t1), 0.5 * (t0 + t1)
    below = h["L"] < region
    assert 10 < below.sum() < len(below)
    th = h["theta"][below]
    np.testing.assert_allclose(
        m["mean_tension_integral_below_3km"] / m["theta_span_below_3km"],
        np.trapezoid(tmean[below], th) / (th[-1] - th[0]),
        rtol=1e-12,
    )
    assert m["min_tension"] == pytest.approx(tmin.min(), rel=1e-12)
    assert m["min_tension_length"] == pytest.approx(h["L"][np.argmin(tmin)], rel=1e-12)
    assert m["min_tension_below_3km"] == pytest.approx(tmin[below].min(), rel=1e-12)
    assert m["max_tension_below_3km"] == pytest.approx(np.maximum(t0, t1)[below].max(), rel=1e-12)
    assert m["max_abs_alpha_minus_pi"] == pytest.approx(
        np.abs(h["alpha_minus_pi"]).max(), rel=1e-12
    )
    assert m["min_tension"] == pytest.approx(r.summary["min_tension_N"], rel=1e-12)


def test_tuning_gradient_with_assumed_modes_matches_central_differences():
    """The tuning loss of a spec with `modes` runs the differentiable solve on the
    assumed-modes tether (`CaseBatch.modes`); its gradient with respect to two gains,
    along a direction that mixes both, against a central difference (h = 1e-4 in the
    normalized coordinates; measured 2.2e-5 relative; the difference is taken with the
    same compiled program).  Forward mode (`adjoint="forward"`, two tangents): its
    program compiles in about half the time of the checkpointed reverse mode's, which
    gives the same gradient (2.0e-5 from the same difference, measured once).  The
    same case on A1-A8 is `tests/test_tuning.py`'s."""
    from tether_jax import sweep
    from tether_jax import tuning as tu

    spec = _short_spec()
    fields = ("gains.K_alpha.per_inv_eta", "gains.K_c")
    tset = tu.tunables(sweep.base_inputs(spec), fields)
    batch = tu.case_batch(spec, [0], tset)
    assert batch.modes == MC(2, 2)
    cfg = tu.GradConfig(
        rtol=jnp.asarray(1e-9), atol=jnp.asarray(1e-11), max_steps=50_000, adjoint="forward"
    )
    obj = tu.Objective()
    x = jnp.zeros(tset.size)
    (J, aux), g = tu.value_and_grad(x, tset, batch, obj, cfg)
    g = np.asarray(g)
    assert np.isfinite(float(J)) and np.all(np.isfinite(g)) and np.all(g != 0.0)
    m = aux[2]
    assert not bool(m["slack"][0]) and bool(m["ok"][0])
    assert float(m["impulse_Ns"][0]) > 1000.0
    f = lambda z: float(tu.value_and_grad(z, tset, batch, obj, cfg)[0][0])  # noqa: E731
    h, v = 1e-4, np.array([0.6, 0.8])
    fd = (f(x + h * v) - f(x - h * v)) / (2 * h)
    assert float(g @ v) == pytest.approx(fd, rel=2e-4)


def test_single_retrievals_of_different_values_share_one_program(monkeypatch):
    """`simulate_assumed_modes` turns Python floats into arrays before its compiled solve
    (as `simulate` does): two samples of different mass, modulus and initial angles, given
    as plain Python floats, trace the solve once (they traced it once each, every value a
    static argument).  The thrusts at the saved steps, whose count differs from run to
    run, are evaluated on a power-of-two number of rows (one program for runs of similar
    length, not one per run) and equal the unpadded evaluation.  Traced with the exported
    programs off (a warm process would load them)."""
    import equinox as eqx

    from tether_jax import sweep
    from tether_jax.solve import Status, _assumed_modes, _exported, simulate_assumed_modes

    rows = _assumed_modes._padded_rows
    assert [rows(n) for n in (0, 1, 2, 3, 1024, 1025)] == [1, 1, 2, 4, 1024, 2048]
    spec = _short_spec()
    cfg = spec.solver.config()

    def python_floats(tree):
        return jax.tree.map(lambda x: float(x) if np.ndim(x) == 0 else x, tree)

    inputs = [python_floats(sweep.sample_inputs(spec, i)) for i in range(2)]
    assert type(inputs[0][0].m_s) is float and inputs[0][0].m_s != inputs[1][0].m_s
    traces = {"solve": 0, "thrusts": 0}
    real_retrieval = _assumed_modes._retrieval
    real_thrusts = _assumed_modes.ams.vector_field_and_thrusts

    def retrieval(*args, **kwargs):
        traces["solve"] += 1
        return real_retrieval(*args, **kwargs)

    def thrusts(*args, **kwargs):
        traces["thrusts"] += 1
        return real_thrusts(*args, **kwargs)

    jax.clear_caches()
    monkeypatch.setenv(_exported.EXPORTS_ENV, "off")
    monkeypatch.setattr(_assumed_modes, "_retrieval", retrieval)
    runs = [simulate_assumed_modes(p, s, MC(2, 2), cfg) for p, s in inputs]
    assert [r.status for r in runs] == [Status.REACHED_FINAL_LENGTH] * 2
    assert traces["solve"] == 1
    # the thrusts of two runs of different lengths in one padded size: one trace
    p, s = _assumed_modes.float_leaves_as_arrays(*inputs[1])
    _, ts, ys, _ = _assumed_modes._solve_steps(p, s, cfg, MC(2, 2))
    keep = np.isfinite(np.asarray(ts))
    ts, ys = np.asarray(ts)[keep], np.asarray(ys)[keep]
    n1 = len(ts)
    n2 = rows(n1) // 2 + 1  # the shortest run padded to the same size
    assert n1 == len(runs[1].history["theta"]) and n2 < n1 and rows(n2) == rows(n1)
    jax.clear_caches()
    monkeypatch.setattr(_assumed_modes.ams, "vector_field_and_thrusts", thrusts)
    padded = [_assumed_modes._step_thrusts(p, s, MC(2, 2), ts[:n], ys[:n]) for n in (n1, n2)]
    assert traces["thrusts"] == 1
    monkeypatch.undo()
    # the padded evaluation: the run's history, and the unpadded evaluation on its rows
    direct = eqx.filter_jit(_assumed_modes._thrusts.__wrapped__)(
        p, s, MC(2, 2), jnp.asarray(ts), jnp.asarray(ys)
    )
    np.testing.assert_allclose(padded[0], np.asarray(direct), rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(padded[1], padded[0][:n2])
    for k, name in enumerate(("T_alpha", "T_gamma", "T_c")):
        np.testing.assert_array_equal(runs[1].history[name], padded[0][:, k])
