"""Linearization of A1-A8 (tether_jax.linear): Eqs. (11a-c), (12), (14) from jax.jacfwd,
the fixed-length equilibrium, natural frequencies, the simplified closed loop and an
uncontrolled exponential retrieval.

Provenance of the reference numbers: the paper's Eqs. (11)-(16) (OCR copy in
shared/seed, with the 8/3 -> (8/3) eta' correction and the reconstructed row 3 of C~_b,
notes sec. 1/3), the closed forms of notes sec. 4 (equilibrium, frequency table with
E = 190 GPa, rho = 7900 kg/m^3) and the derivations quoted next to each assertion.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.signal import argrelextrema

import tether_jax as tj
from tether_jax import linear
from tether_jax.model import (
    A1,
    A2,
    ALPHA,
    B1,
    B2,
    C1,
    C2,
    GAMMA,
    K_CONST,
    QD,
    Control,
    Gain,
    NDGroups,
    System,
    fig2_gains,
    fig4_gains,
    initial_state,
    vector_field,
)
from tether_jax.model.scenarios import FIG2_Q0, Scenario
from tether_jax.model.schedules import Exponential

k = K_CONST
PI2 = math.pi**2
OOP = list(linear.OUT_OF_PLANE)  # gamma, A1, A2
INP = list(linear.IN_PLANE)  # alpha, B1, B2
LENGTHS = (100e3, 20e3, 3e3, 250.0)
C_TILDE = -0.36


def _blk(X, rows, cols=None):
    X = np.asarray(X)
    return X[np.ix_(rows, rows if cols is None else cols)]


# ---- Eqs. (11)-(14) from jax.jacfwd in the limit nu -> 0 ---------------------------
#
# nu -> 0 is realized *exactly* by evaluating A1-A8 with NDGroups(nu = 0, omega_c^2,
# Omega^2) chosen independently.  This is admissible because every equation is
# polynomial in nu and A8 is already the modified C2 equation divided by nu, and it is
# the paper's limit: omega_c^2 and omega_1^2 = pi^2 Omega^2 C1 stay finite while nu -> 0.
# A tiny physical nu (through Params) would instead force Omega^2 = omega_c^2 / nu -> oo
# (stiff C2 mode, C2-A couplings) and leave O(nu) residues needing a tolerance; the O(nu)
# approach to the limit is checked separately (test_physical_nu_approaches_the_limit).
# C1 is frozen at C1_ref = 3/omega_c^2 (the nu = 0 equilibrium) and C2 = 0 (assumption
# 3), so pi^2 Omega^2 C1 = omega_1^2 exactly.

ETA_P, ETA_PP = -0.7, 0.15  # any values: the entries are checked symbolically in eta'
OMEGA_C, OMEGA_1 = 61.9, 20.0  # the 20 km values of the notes' table


@pytest.fixture(scope="module")
def nu0():
    c1 = 3.0 / OMEGA_C**2
    W2 = OMEGA_1**2 / (PI2 * c1)
    nd = NDGroups(
        nu=jnp.asarray(0.0),
        omega_c2=jnp.asarray(OMEGA_C**2),
        Omega2=jnp.asarray(W2),
        F=jnp.asarray(0.0),
        G=jnp.asarray(1.0),
    )
    q_ref = linear.nominal_state(c1, 0.0)
    lin = linear.linearize(nd=nd, eta_p=ETA_P, eta_pp=ETA_PP, q_ref=q_ref)
    printed = linear.linearize(
        nd=nd,
        eta_p=ETA_P,
        eta_pp=ETA_PP,
        q_ref=q_ref,
        options=tj.ModelOptions(coupling_83_times_eta=False),
    )
    paper = linear.paper_matrices(ETA_P, OMEGA_1, OMEGA_C, eta_pp=ETA_PP)
    paper_printed = linear.paper_matrices(
        ETA_P, OMEGA_1, OMEGA_C, eta_pp=ETA_PP, coupling_83_times_eta=False
    )
    return dict(
        lin=lin,
        printed=printed,
        paper=paper,
        paper_printed=paper_printed,
        c1=c1,
        nd=nd,
        q_ref=q_ref,
    )


def _dropped(c1):
    """The terms the paper drops from the linearized A1-A6 (notes sec. 3): the 2 C_s eta'
    corrections of the rigid damping (A1/A2: 2 gamma'(C' + eta' C) -> 2 eta' C1 gamma') and
    the eta'', eta'^2 stiffness of A3-A6 (assumption 5, "[3/2 (eta'' - F eta') +
    (2 - pi^2/3) eta'^2] A1 is very small")."""
    e, epp = ETA_P, ETA_PP
    lin1 = 1.5 * epp + (2.0 - PI2 / 3.0) * e**2
    lin12 = 4.0 / 3.0 * epp + 76.0 / 9.0 * e**2
    lin21 = 4.0 / 3.0 * epp - 4.0 / 9.0 * e**2
    lin2 = 1.5 * epp + (2.0 - 4.0 * PI2 / 3.0) * e**2
    dC = np.diag([2.0 * e * c1, 0.0, 0.0])
    dK = np.array([[0.0, 0.0, 0.0], [0.0, lin1, -lin12], [0.0, lin21, lin2]])
    return dC, dK


@pytest.mark.parametrize("eq,rows,col", [("11a", OOP, 1), ("11b", INP, 0)])
def test_second_order_forms_11a_11b(nu0, eq, rows, col):
    lin, P, c1 = nu0["lin"], nu0["paper"][eq], nu0["c1"]
    dC, dK = _dropped(c1)
    scale = OMEGA_1**2
    # mass matrix: exact (structural zeros and the +-k, +-k/2 couplings)
    np.testing.assert_allclose(_blk(lin.M, rows), P["M"], rtol=0, atol=1e-14)
    # damping incl. the corrected -+(8/3) eta' skew entries and -+4k eta'
    np.testing.assert_allclose(_blk(lin.C, rows), P["C"] + dC, rtol=0, atol=1e-13)
    # stiffness 4 (3), -4k, 2k (3k, -3k/2), omega_1^2, 4 omega_1^2 -- plus the dropped terms
    np.testing.assert_allclose(_blk(lin.K, rows), P["K"] + dK, rtol=0, atol=1e-12 * scale)
    # the dropped terms are small against the transverse stiffness (< 2 % of 4 omega_1^2)
    assert np.abs(dK).max() < 0.02 * 4 * OMEGA_1**2
    # input: Eq. 8 carries (1 + C1 + C2), which Eq. 10 (and 11) set to 1
    np.testing.assert_allclose(np.asarray(lin.B)[rows, col], (1.0 + c1) * P["b"], atol=1e-15)
    other = [i for i in range(3) if i != col]
    assert np.abs(np.asarray(lin.B)[np.ix_(rows, other)]).max() == 0.0
    # constant RHS: (0, 0, 0) for 11a, -(2, 4k, 0) eta' for 11b (alpha measured from pi)
    f_abs = np.asarray(linear.absolute_forcing(lin))[rows]
    expected = P.get("f", np.zeros(3))
    np.testing.assert_allclose(f_abs, expected, rtol=0, atol=1e-14)


def test_block_structure_at_nominal_state(nu0):
    """(11a) is exactly decoupled from everything else; (11b)'s rows couple only to the
    longitudinal coordinates, through the terms that assumption 3 (C frozen) removes:
    A1's 2(1+alpha')c^2 gamma (C' + eta' C) and A5/A6's Coriolis 2k[C1' + ...]."""
    lin = nu0["lin"]
    rest = [i for i in range(8) if i not in OOP]
    for X in (lin.M, lin.C, lin.K):
        assert np.abs(_blk(X, OOP, rest)).max() == 0.0
        assert np.abs(_blk(X, rest, OOP)).max() == 0.0
    C, K = np.asarray(lin.C), np.asarray(lin.K)
    e = ETA_P
    np.testing.assert_allclose(C[ALPHA, [C1, C2]], [2.0, 2.0], atol=1e-14)
    np.testing.assert_allclose(K[ALPHA, [C1, C2]], [2 * e, 2 * e], atol=1e-14)
    np.testing.assert_allclose(C[B1, [C1, C2]], [2 * k, 2 * k * (1 - 6 / PI2)], atol=1e-14)
    np.testing.assert_allclose(C[B2, [C1, C2]], [-k, -k * (1 - 1.5 / PI2)], atol=1e-14)


def test_printed_constant_83(nu0):
    """ModelOptions(coupling_83_times_eta=False) gives the printed constant +-8/3."""
    lin, P = nu0["printed"], nu0["paper_printed"]
    dC, _ = _dropped(nu0["c1"])
    for eq, rows in (("11a", OOP), ("11b", INP)):
        np.testing.assert_allclose(_blk(lin.C, rows), P[eq]["C"] + dC, atol=1e-13)
        assert _blk(lin.C, rows)[1, 2] == pytest.approx(-8.0 / 3.0, abs=1e-14)
        assert _blk(lin.C, rows)[2, 1] == pytest.approx(8.0 / 3.0, abs=1e-14)


def test_longitudinal_11c(nu0):
    """(11c): C1'' + 2 eta' C1' + omega_c^2 C1 = T~_c + [3 - (eta'' + eta'^2)] is the C1 row
    (A7) at nu = 0 with C2 dropped; the exact row adds (eta'' + eta'^2) C1 to the stiffness
    (the (1 + nu/2 + C1 + C2)(eta'' + eta'^2) term) and -2 alpha' (centrifugal)."""
    lin, P = nu0["lin"], nu0["paper"]["11c"]
    M, C, K, B = (np.asarray(x) for x in (lin.M, lin.C, lin.K, lin.B))
    EL = ETA_PP + ETA_P**2
    assert M[C1, C1] == pytest.approx(P["M"], abs=1e-15)
    assert C[C1, C1] == pytest.approx(P["C"], abs=1e-14)
    assert K[C1, C1] == pytest.approx(P["K"] + EL, rel=1e-14)
    assert B[C1, 2] == pytest.approx(P["b"], abs=1e-15)
    f_abs = np.asarray(linear.absolute_forcing(lin))
    assert f_abs[C1] == pytest.approx(P["f"], rel=1e-13)  # 3 - (eta'' + eta'^2)
    # the C2 columns (neglected in 11c) and the alpha' coupling
    np.testing.assert_allclose(
        [M[C1, C2], C[C1, C2], C[C1, ALPHA]], [1.0, 2 * ETA_P, -2.0], atol=1e-14
    )


@pytest.mark.parametrize("eq,mass,rows,col", [("12", "11a", OOP, 1), ("14", "11b", INP, 0)])
def test_inverse_mass_forms_12_14(nu0, eq, mass, rows, col):
    """(12) = M_a^-1 (11a), (14) = M_b^-1 (11b): first from the printed matrices, then from
    the first-order form of the jacfwd linearization (x' = A x + G u + g)."""
    lin, P = nu0["lin"], nu0["paper"]
    Pm, Pi = P[mass], P[eq]
    Minv = np.linalg.inv(Pm["M"])
    e = ETA_P
    # algebraic consistency of the paper's matrices (incl. reconstructed row 3 of C~_b)
    np.testing.assert_allclose(Minv @ Pm["C"], Pi["C"], atol=1e-14)
    np.testing.assert_allclose(Minv @ Pm["K"], Pi["K"], atol=1e-12)
    np.testing.assert_allclose(Minv @ Pm["b"], Pi["b"], atol=1e-15)
    if eq == "14":
        np.testing.assert_allclose(Pi["C"][2], [k * e, 8 / 3 * e, 3 * e], atol=1e-15)
        np.testing.assert_allclose(Minv @ Pm["f"], -np.array([2, 2 * k, k]) * e, atol=1e-15)
        np.testing.assert_allclose(Pi["b"], [1.0, -k, k / 2], atol=1e-15)
    else:
        np.testing.assert_allclose(Pi["b"], [-1.0, -k, k / 2], atol=1e-15)
    # the jacfwd first-order form
    dC, dK = _dropped(nu0["c1"])
    A = np.asarray(lin.A)
    rows8 = [r + 8 for r in rows]
    np.testing.assert_allclose(-A[np.ix_(rows8, rows8)], Pi["C"] + Minv @ dC, atol=1e-13)
    np.testing.assert_allclose(
        -A[np.ix_(rows8, rows)], Pi["K"] + Minv @ dK, atol=1e-12 * OMEGA_1**2
    )
    G = np.asarray(lin.G)
    np.testing.assert_allclose(G[rows8, col], (1.0 + nu0["c1"]) * Pi["b"], atol=1e-15)
    f_abs = linear.absolute_forcing(lin)
    g_abs = np.linalg.solve(np.asarray(lin.M), np.asarray(f_abs))[rows]
    np.testing.assert_allclose(g_abs, Pi.get("f", np.zeros(3)), atol=1e-14)


def test_physical_nu_approaches_the_limit(paper):
    """With the physical groups of 250 m (nu = 9.6e-4) and its equilibrium as reference, the
    linearization differs from the same one evaluated at nu = 0 (omega_c^2, Omega^2 kept)
    by O(nu): relative Frobenius norms of M, C, K differences <= 3 nu."""
    nd = linear.circular_groups(paper, 250.0)
    nu = float(nd.nu)
    nd_lim = NDGroups(nu=jnp.asarray(0.0), omega_c2=nd.omega_c2, Omega2=nd.Omega2, F=nd.F, G=nd.G)
    q_ref = linear.equilibrium(paper, 250.0)["q"]
    a = linear.linearize(nd=nd, eta_p=ETA_P, q_ref=q_ref)
    b = linear.linearize(nd=nd_lim, eta_p=ETA_P, q_ref=q_ref)
    for X, Y in ((a.M, b.M), (a.C, b.C), (a.K, b.K)):
        d = np.linalg.norm(np.asarray(X) - np.asarray(Y)) / np.linalg.norm(np.asarray(Y))
        assert 0 < d <= 3 * nu


# ---- the linearization is the Jacobian of the full vector field --------------------


def _nodrag(**kw):
    return tj.paper_params(drag_coefficient=0.0, **kw)


def _arrays(tree):
    """Array leaves, so that one compilation of the jitted Jacobian serves every case."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.float64), tree)


def _system(p, gains, L_on, eta_p):
    """Every system here has the same pytree structure (Fig. 4-shaped gains, a constant-rate
    schedule), so `linear.linearize_vector_field` compiles once for the module."""
    return _arrays(System(p, Control(gains, L_on=L_on), linear.ConstantRate(eta_p)))


def test_linearize_matches_vector_field_jacobian():
    """jacfwd(system.vector_field) q''-rows equal [-M^-1 K, -M^-1 C] of `linearize`:
    (a) fixed length at the equilibrium (100 km), (b) retrieval at eta' = c~ at the Fig. 2
    initial state with non-zero rates, thrusters off, (c) (b) with the Fig. 4 thrust laws
    closed around the model (saturation lifted).  Tolerance 1e-9 relative to max |A|."""
    L = 100e3
    p = _nodrag(L_initial=L, L_final=L / 2, thrust_limit=1e9)
    rng = np.random.default_rng(1)
    qd0 = jnp.asarray(rng.normal(size=8) * np.array([0.05, 0.05] + [1e-4] * 6))
    q0 = jnp.asarray(FIG2_Q0)
    off = linear.zero_gains()
    cases = [
        (_system(p, off, 0.0, 0.0), linear.equilibrium(p, L)["q"], jnp.zeros(8), 0.0, None),
        (_system(p, off, 0.0, C_TILDE), q0, qd0, C_TILDE, None),
        (_system(p, fig4_gains(), 1e12, C_TILDE), q0, qd0, C_TILDE, fig4_gains()),
    ]
    for sys, q, qd, ep, gains in cases:
        J, f = linear.linearize_vector_field(sys, initial_state(q, qd), theta=0.4)
        J = np.asarray(J)
        lin = linear.linearize(p, L, eta_p=ep, q_ref=q, qd_ref=qd, gains=gains)
        A = np.asarray(lin.A)
        tol = 1e-9 * np.abs(A).max()
        np.testing.assert_allclose(J[8:16, :16], A[8:, :], rtol=0, atol=tol)
        np.testing.assert_allclose(J[:8, :16], A[:8, :], atol=0)
        # and the vector field's q'' at the reference is qdd_ref
        np.testing.assert_allclose(
            np.asarray(f[QD]), np.asarray(lin.qdd_ref), rtol=1e-9, atol=1e-12
        )


# ---- fixed-length equilibrium ------------------------------------------------------


@eqx.filter_jit
def _qdd(sys, q):
    """q'' of the full vector field at (q, q' = 0)."""
    return vector_field(0.0, initial_state(q), sys)[QD]


@pytest.mark.parametrize("L", LENGTHS)
def test_equilibrium_closed_form_is_root_of_vector_field(L):
    """Newton on q''(q) = vector_field(q, q' = 0)[q''] = 0 for all eight coordinates from a
    perturbed start.  Jacobian: d q''/d q = -M^-1 K from `linearize` at the iterate (equal
    to jacfwd of the vector field, test above; it only steers the iteration -- the root is
    the vector field's, checked by its residual)."""
    p = _nodrag(L_initial=L, L_final=L / 2)
    eq = linear.equilibrium(p, L)
    c1, c2 = float(eq["C1"]), float(eq["C2"])
    sys = _system(p, linear.zero_gains(), 0.0, 0.0)  # thrusters off, eta' = 0
    q = jnp.asarray([math.pi + 0.05, 0.02, 1e-4, -1e-4, 1e-4, -1e-4, 1.3 * c1, 0.7 * c2])
    for _ in range(10):
        J = linear.linearize(p, L, q_ref=q).A[QD, :8]
        q = q - jnp.linalg.solve(J, _qdd(sys, q))
    residual = np.asarray(_qdd(sys, q))
    q = np.asarray(q)
    assert np.abs(residual).max() < 1e-9
    assert q[ALPHA] == pytest.approx(math.pi, abs=1e-12)
    assert np.abs(q[[GAMMA, A1, A2, B1, B2]]).max() < 1e-12
    assert q[C1] == pytest.approx(c1, rel=1e-10)
    assert q[C2] == pytest.approx(c2, rel=1e-10)
    # closed forms (notes sec. 4): C2 = -1/(2 Omega^2), C1 = (3/omega_c^2)(1 + nu/2)
    # = 3 (1 + nu/3)/omega_c^2 - C2 (the two forms are the same number)
    nu, wc, W = (float(eq[n]) for n in ("nu", "omega_c", "Omega"))
    assert c2 == pytest.approx(-0.5 / W**2, rel=1e-13)
    assert c1 == pytest.approx(3 / wc**2 * (1 + nu / 2), rel=1e-13)
    assert c1 == pytest.approx(3 * (1 + nu / 3) / wc**2 - c2, rel=1e-13)
    # tensions: exact static solution T(y) = 3 m_s w^2 L + 3/2 rho_t w^2 (L^2 - y^2)
    w2 = p.orbit_rate**2
    T0 = 3 * p.m_s * w2 * L + 1.5 * float(p.rho_t) * w2 * L**2
    assert float(eq["tension_shuttle"]) == pytest.approx(T0, rel=1e-12)
    assert float(eq["tension_subsatellite"]) == pytest.approx(3 * p.m_s * w2 * L, rel=1e-12)
    assert float(eq["strain_subsatellite"]) == pytest.approx(3 / wc**2, rel=1e-12)


def test_equilibrium_paper_values(paper):
    """Notes sec. 4 (E = 190 GPa, rho = 7900): C1_eq(100 km) = 4.67e-3, C2_eq = -2.52e-4
    (the paper's 0.47e-2 and Fig. 4's -0.25e-3); rounding of the quoted digits."""
    eq = linear.equilibrium(paper, 100e3)
    assert float(eq["C1"]) == pytest.approx(4.67e-3, abs=0.005e-3)
    assert float(eq["C2"]) == pytest.approx(-2.52e-4, abs=0.005e-4)
    assert float(eq["tension_subsatellite"]) == pytest.approx(61.71, abs=0.01)  # 3 m_s L w^2
    assert float(eq["tension_shuttle"]) == pytest.approx(73.61, abs=0.01)  # EA C1


# ---- natural frequencies -----------------------------------------------------------

# notes sec. 4 table: omega_c, Omega, omega_1, stiff C2 mode (per rad of theta)
TABLE = {
    100e3: (27.7, 44.6, 9.57, 150.8),
    20e3: (61.9, 222.9, 20.0, 729.0),
    3e3: (159.8, 1486.0, 50.7, 4822.0),
    250.0: (553.6, 17833.0, 175.0, 57793.0),
}


@pytest.fixture(scope="module")
def freq_table(paper):
    out = {}
    for L in LENGTHS:
        eq = linear.equilibrium(paper, L)
        g = {n: float(eq[n]) for n in ("nu", "omega_c", "Omega", "omega_1", "C1", "C2")}
        out[L] = (linear.natural_frequencies(paper, L), g)
    return out


@pytest.mark.parametrize("L", LENGTHS)
def test_natural_frequencies(freq_table, L):
    f, g = freq_table[L]
    nu, wc, W, w1, c1, c2 = (g[n] for n in ("nu", "omega_c", "Omega", "omega_1", "C1", "C2"))
    # the groups against the notes' table (3-4 quoted digits)
    for got, want in zip((wc, W, w1), TABLE[L][:3], strict=True):
        assert got == pytest.approx(want, rel=3e-3)
    # pitch: rigid sqrt 3, lowered by the Coriolis coupling with C1 (alpha'' + 2 C1' + 3 alpha
    # = 0, C1'' + omega_c^2 C1 - 2 alpha' = 0 => w^2 = 3 / (1 + 4/(omega_c^2 - 3))); the rest
    # is O(nu C1) (A1's 2 nu (C1/3 + C2/5) alpha'' and the k nu B coupling)
    pitch_cor = math.sqrt(3 / (1 + 4 / (wc**2 - 3)))
    assert abs(f["pitch"] - pitch_cor) / math.sqrt(3) <= nu * c1
    assert abs(f["pitch"] / math.sqrt(3) - 1) <= 3 / wc**2 + nu * c1
    # roll: w^2 = (4(1 + nu/3) + 2 nu Cn) / ((1 + nu/3) + 2 nu Cn), Cn = C1/3 + C2/5 (A2 at
    # nominal); the k nu coupling to A1 adds < 1e-5 relative
    cn = c1 / 3 + c2 / 5
    roll = math.sqrt((4 * (1 + nu / 3) + 2 * nu * cn) / ((1 + nu / 3) + 2 * nu * cn))
    assert f["roll"] == pytest.approx(roll, rel=1e-5)
    assert abs(f["roll"] / 2 - 1) <= nu * c1
    # transverse: n pi Omega sqrt(C1) within |C2|/C1 (~ nu/6: the C2 part of the tension
    # and the k nu coupling to the rotation); in- and out-of-plane agree to nu/100
    for n in (1, 2):
        for plane in ("inplane", "outofplane"):
            assert abs(f[f"{plane}_{n}"] / (n * w1) - 1) <= abs(c2) / c1
        assert f[f"inplane_{n}"] == pytest.approx(f[f"outofplane_{n}"], rel=nu / 100)
    # longitudinal: the A7/A8 pencil, shifted by the alpha-C Coriolis coupling (+2/omega_c^2
    # on the slow mode, O(1/w^2) on the stiff one)
    pen = linear.longitudinal_pencil(nu, wc, W)
    assert 0 < f["longitudinal_1"] / pen[0] - 1 <= 3 / wc**2
    assert abs(f["longitudinal_1"] / (wc / math.sqrt(1 + nu / 3)) - 1) <= 3 / wc**2 + nu**2 / 50
    assert abs(f["longitudinal_2"] / pen[1] - 1) <= 10 / pen[1] ** 2
    assert abs(f["longitudinal_2"] / (math.sqrt(10.5) * W) - 1) <= nu / 6
    assert f["longitudinal_2"] == pytest.approx(TABLE[L][3], rel=1e-3)


# ---- simplified closed loop (12)/(14)/(11c) with (13)/(15)/(16) --------------------

THRESH = {
    "K_gamma": ("out_of_plane", 2.0),
    "K_A1": ("out_of_plane", 3 / k),
    "K_A2": ("out_of_plane", 6 / k),
    "K_alpha": ("in_plane", 2.0),
    "K_B1": ("in_plane", 3 / k),
    "K_B2": ("in_plane", 6 / k),
}


def _set_gain(gains, name, value):
    if name == "K_c":
        return eqx.tree_at(lambda g: g.K_c, gains, float(value))
    return eqx.tree_at(lambda g: getattr(g, name), gains, Gain(float(value)))


def _crossings(name, eta_p, w1, wc, lo, hi, n=160):
    block = THRESH[name][0] if name != "K_c" else "longitudinal"

    def f(K):
        return linear.closed_loop(_set_gain(fig4_gains(), name, K), eta_p, w1, wc)[block][
            "max_real"
        ]

    Ks = np.linspace(lo, hi, n)
    fs = np.array([f(K) for K in Ks])
    idx = np.where(np.diff(np.sign(fs)) != 0)[0]
    return [brentq(f, Ks[i], Ks[i + 1], xtol=1e-13) for i in idx], fs


def test_closed_loop_paper_gains_stable():
    """Fig. 2 / Fig. 4 gains satisfy every condition and give max Re(lambda) < 0."""
    for gains, nu in ((fig2_gains(), 0.3855), (fig4_gains(), 0.0)):
        cl = linear.closed_loop(gains, C_TILDE, 9.57, 27.7, nu=nu)
        assert cl["stable"] and all(cl["conditions"].values())
        for b in ("out_of_plane", "in_plane", "longitudinal"):
            assert cl[b]["max_real"] < 0
        # diagonal closed-loop damping (notes sec. 3)
        G = cl["gains"]
        np.testing.assert_allclose(
            np.diag(cl["out_of_plane"]["C"]),
            np.array([2 - G["K_gamma"], 3 - k * G["K_A1"], 3 - k / 2 * G["K_A2"]]) * C_TILDE,
            atol=1e-13,
        )
        # K_0 = 2 cancels alpha's 2 eta' forcing, leaves -4k eta' on B1 (Fig. 4: K_0 = 2)
    f = linear.closed_loop(fig4_gains(), C_TILDE, 9.57, 27.7)["in_plane"]["f"]
    np.testing.assert_allclose(f, [0.0, -4 * k * C_TILDE, 0.0], atol=1e-15)


def test_closed_loop_Kc_threshold_exact():
    """(11c) closed: C1'' + (2 eta' + K_c omega_c) C1' + omega_c^2 C1: the boundary is exactly
    K_c omega_c + 2 eta' = 0 (scalar oscillator)."""
    for eta_p, wc in ((-0.36, 27.7), (-14.4, 553.6)):
        thr = -2 * eta_p / wc
        roots, _ = _crossings("K_c", eta_p, 20.0, wc, 0.5 * thr, 1.5 * thr)
        assert len(roots) == 1 and roots[0] == pytest.approx(thr, rel=1e-10)
        below = linear.closed_loop(_set_gain(fig4_gains(), "K_c", 0.99 * thr), eta_p, 20.0, wc)
        assert not below["conditions"]["K_c omega_c + 2 eta' > 0"]
        assert below["longitudinal"]["max_real"] > 0


@pytest.mark.parametrize("name", list(THRESH))
@pytest.mark.parametrize("w1,wc,tol", [(175.0, 553.6, 2e-3), (50.7, 159.8, 1e-2)])
def test_closed_loop_threshold_separated_modes(name, w1, wc, tol):
    """Scanning one gain (others at the Fig. 4 values, eta' = c~ = -0.36 as in Fig. 2) at the
    3 km / 250 m frequencies: max Re(lambda) changes sign once, within `tol` of the paper's
    threshold, and the condition flag flips with it.  The conditions are the diagonal
    (first-order) damping; the A1<->A2 (B1<->B2) damping couplings move the true boundary
    by O((eta' K / omega_1)^2), 0.03 % (K_gamma) to 0.07 % (K_A2) at 250 m, 0.3-0.8 % at 3 km."""
    thr = THRESH[name][1]
    roots, fs = _crossings(name, C_TILDE, w1, wc, 0.5 * thr, 1.5 * thr)
    assert len(roots) == 1
    assert roots[0] == pytest.approx(thr, rel=tol)
    assert fs[0] > 0 > fs[-1]  # unstable below, stable above
    for K, ok in ((thr * (1 - 2 * tol), False), (thr * (1 + 2 * tol), True)):
        cl = linear.closed_loop(_set_gain(fig4_gains(), name, K), C_TILDE, w1, wc)
        cond = [v for c, v in cl["conditions"].items() if c.startswith(name + " ")]
        assert cond == [ok]
        assert (cl[THRESH[name][0]]["max_real"] < 0) == ok


def test_closed_loop_threshold_shift_at_100km():
    """At 100 km (omega_1 = 9.57) the modes are not well separated and the true boundary
    is displaced from the paper's conditions (K_gamma 2 -> 2.08, K_A1 6.66 -> 6.11,
    K_A2 13.33 -> 16.61); the displacement falls off as omega_1^-2 (x16 from 50 to 200)."""
    shifts = {}
    for name, expect in (("K_gamma", 2.0819), ("K_A1", 6.1115), ("K_A2", 16.6056)):
        roots, _ = _crossings(
            name, C_TILDE, 9.57, 27.7, 0.5 * THRESH[name][1], 1.5 * THRESH[name][1]
        )
        assert len(roots) == 1 and roots[0] == pytest.approx(expect, rel=1e-3)
        for w1 in (50.0, 200.0):
            r, _ = _crossings(
                name, C_TILDE, w1, 100.0, 0.8 * THRESH[name][1], 1.2 * THRESH[name][1], n=41
            )
            shifts[name, w1] = abs(r[0] / THRESH[name][1] - 1)
    for name in ("K_A1", "K_A2"):
        assert 10 < shifts[name, 50.0] / shifts[name, 200.0] < 24


# ---- uncontrolled exponential retrieval, 100 km -> 10 km ---------------------------


@pytest.fixture(scope="module")
def uncontrolled_run():
    """Thrusters never fire (zero gains, L_on = 0); eta' = c~ = -0.36; start at the frozen
    quasi-steady state of 100 km (pitch offset, B offsets, C1, C2) with gamma = 1 deg at
    rest.  Tether goes slack just below 10 km (about 9.1 km), so stop at 10 km (~8 s)."""
    p = tj.paper_params(L_final=10e3)
    n_save = 2001
    # one compilation of the vmapped quasi-steady solve: always called on n_save lengths
    qs_fn = jax.jit(jax.vmap(lambda L: linear.quasi_steady_state(p, L, C_TILDE)))
    q0 = qs_fn(jnp.full((n_save,), p.L_initial))[0].at[GAMMA].set(math.radians(1.0))
    sc = Scenario(
        name="uncontrolled",
        q0=q0,
        qd0=jnp.zeros(8),
        schedule=Exponential(C_TILDE),
        control=linear.uncontrolled(),
    )
    res = tj.simulate(p, sc, rtol=1e-8, atol=1e-10, n_save=n_save)
    h = {n: np.asarray(v) for n, v in res.history.items()}
    ok = np.isfinite(h["theta"])
    qs = qs_fn(jnp.asarray(np.where(ok, h["L"], p.L_initial)))[ok]
    h = {n: v[ok] for n, v in h.items()}
    return p, res, h, np.asarray(qs)


def test_uncontrolled_reaches_10km(uncontrolled_run):
    p, res, h, _ = uncontrolled_run
    assert int(res.status) == tj.Status.REACHED_FINAL_LENGTH
    assert h["L"][-1] == pytest.approx(10e3, rel=2e-3)
    assert np.nanmax(np.abs(np.asarray(res.history["T_alpha"]))) == 0.0


def test_uncontrolled_pitch_oscillates_about_coriolis_offset(uncontrolled_run):
    """A1 with all rates zero: (3/2) sin 2(alpha - pi) (1 + nu/3) = -2 eta'(1 + nu/2) + O(eta' C).
    (11b) linear, nu -> 0: alpha - pi = -2 c~/3 = 0.24 rad.  We fit
    alpha - pi = delta_qs(L(theta)) + c + (L_i/L)(a cos w theta + b sin w theta),
    w = sqrt(3 - c~^2) (the homogeneous solution of 11b's alpha row, amplitude ~ L_i/L),
    with delta_qs the frozen quasi-steady offset of the full A1-A8 at the current L."""
    p, _, h, qs = uncontrolled_run
    th, L, a = h["theta"], h["L"], h["alpha_minus_pi"]
    d_qs = qs[:, ALPHA] - math.pi
    nu = float(p.rho_t / p.m_s) * L
    d_formula = 0.5 * np.arcsin(-(4 * C_TILDE / 3) * (1 + nu / 2) / (1 + nu / 3))
    # the frozen offset vs the closed form (C and B terms: < 2e-3 rad) and vs (11b)
    assert np.abs(d_qs - d_formula).max() < 2e-3
    assert np.abs(d_qs - (-2 * C_TILDE / 3)).max() < 0.03  # 0.252-0.267 vs 0.24 (sin, nu)
    w = math.sqrt(3 - C_TILDE**2)
    env = p.L_initial / L
    X = np.stack([np.ones_like(th), env * np.cos(w * th), env * np.sin(w * th)], axis=1)
    coef, *_ = np.linalg.lstsq(X, a - d_qs, rcond=None)
    rms = np.sqrt(np.mean((a - d_qs - X @ coef) ** 2))
    assert abs(coef[0]) < 2e-3  # the oscillation centre is the frozen offset (0.8 %)
    assert rms < 4e-3
    # it is an oscillation (grows with negative damping 2 eta'), not a settling
    assert np.abs(a - d_qs).max() > 5 * np.abs(a - d_qs)[: len(a) // 8].max()


def test_uncontrolled_roll_grows_like_inverse_length(uncontrolled_run):
    """gamma'' + 2 eta'(1 + nu/2)/(1 + nu/3) gamma' + 4 gamma = 0 (A2 at nominal): the
    amplitude at successive extrema grows like (L_i/L) sqrt((1 + nu_i/3)/(1 + nu/3))
    (exp(-int beta dtheta) with nu = nu_i L/L_i); at nu -> 0 exactly L_i/L (11a)."""
    p, _, h, _ = uncontrolled_run
    L, g = h["L"], h["gamma"]
    ext = argrelextrema(np.abs(g), np.greater)[0]
    assert len(ext) >= 3
    # parabolic refinement of |gamma| at each sampled extremum
    y0, y1, y2 = np.abs(g[ext - 1]), np.abs(g[ext]), np.abs(g[ext + 1])
    peak = y1 + 0.125 * (y2 - y0) ** 2 / (2 * y1 - y0 - y2)
    growth = peak / math.radians(1.0)
    nu = float(p.rho_t / p.m_s) * L[ext]
    nu_i = float(p.rho_t / p.m_s) * p.L_initial
    pred = (p.L_initial / L[ext]) * np.sqrt((1 + nu_i / 3) / (1 + nu / 3))
    np.testing.assert_allclose(growth, pred, rtol=0.015)
    assert growth[-1] > 5.0  # 1 deg -> > 5 deg by 17 km
    np.testing.assert_allclose(growth * L[ext] / p.L_initial, 1.0, atol=0.07)
